# Geometric median of the per-trajectory feature counts (Weiszfeld).
defaults:
  - /schema/defence/geometric_median@_here_

tol: 1.0e-8        # stop when a step is below tol times the data's scale
max_iter: 1000
