# No attack: the "adversary" is the expert itself.
defaults:
  - /schema/attacker/none@_here_
