# seals CliffWorld: diagonal moves, upward wind, T=10.
defaults:
  - /schema/env/cliffworld@_here_

width: 7
height: 4
horizon: 10
fail_p: 0.3
