# Geometric median of the means of k seeded random blocks.
defaults:
  - /schema/defence/median_of_means@_here_

blocks: 10         # k >= 1
