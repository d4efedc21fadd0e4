# Geometric median of the means of k seeded random blocks.
defaults:
  - schema_median_of_means

blocks: 10         # k >= 1
