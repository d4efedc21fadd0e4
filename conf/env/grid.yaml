# A grid world from your own ASCII map: env=grid env.layout=path/to/map.txt
# (# wall, . floor, S start, G goal, C cliff, B hazard; read as data, never executed).
# Cardinal moves as in Four Rooms; the world is named after the file's stem (or env.name).
defaults:
  - /schema/env/gridworld@_here_

layout: ???
horizon: 50
slip: 0.0
