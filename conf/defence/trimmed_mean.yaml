# Coordinate-wise trimmed mean of the per-trajectory feature counts.
defaults:
  - schema_trimmed_mean

beta: 0.2          # trim fraction from each side, in [0, 0.5)
