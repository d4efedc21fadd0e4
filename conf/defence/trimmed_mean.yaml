# Coordinate-wise trimmed mean of the per-trajectory feature counts.
defaults:
  - /schema/defence/trimmed_mean@_here_

beta: 0.2          # trim fraction from each side, in [0, 0.5)
