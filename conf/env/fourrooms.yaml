# MiniGrid Four Rooms (19x19, 260 free cells), absorbing goal, T=50.
# Any ASCII map works here: `env.layout=path/to/map.txt` (or inline text).
defaults:
  - schema_gridworld

layout: fourrooms
horizon: 50
slip: 0.0
name: fourrooms
