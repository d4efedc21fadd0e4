# An open size x size grid for worlds at scale: S top-left, G bottom-right (absorbing),
# one hazard B in the middle, Four Rooms' rewards; T = 3 * size unless env.horizon is set.
defaults:
  - /schema/env/open_grid@_here_

size: 16
horizon: null
slip: 0.0
