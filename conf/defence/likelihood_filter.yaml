# Drop the trajectories whose likelihood under the relearned policy is most extreme (both sides).
defaults:
  - /schema/defence/likelihood_filter@_here_

fraction: 0.2      # f in [0, 1)
rounds: 1          # learn, filter, relearn; more rounds rescore under the refit policy
