# @package _global_
# An open 16 x 16 grid (T = 32) at the scale study's budget epsilon = 5 * sqrt(N / 16):
# the expert's feature norm ||mu_E||_2 grows as sqrt(N) here (one-hot features; 7.2, 10.4
# and 14.8 for N = 16, 32, 64), so epsilon keeps about the same share of it.
env:
  size: 16
epsilon: 5.0
