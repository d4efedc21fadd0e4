# One reward per hashed group of demonstrations; deploy their majority vote (COPA-style).
defaults:
  - /schema/defence/partition@_here_

groups: 25         # k >= 1; certifies only where k > 2 * delta * N
