# MiniGrid Four Rooms (19x19, 260 free cells), absorbing goal, T=50.
# For a map of your own, use env=grid env.layout=path/to/map.txt.
defaults:
  - /schema/env/gridworld@_here_

layout: fourrooms
horizon: 50
slip: 0.0
