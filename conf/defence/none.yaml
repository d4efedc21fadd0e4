# No defence: the learner gets the mixed data's mean feature counts.
defaults:
  - /schema/defence/none@_here_
