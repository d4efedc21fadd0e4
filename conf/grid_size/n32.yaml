# @package _global_
# An open 32 x 32 grid (T = 96) at the scale study's budget epsilon = 5 * N / 16: the
# expert's ||mu_E||_2 grows as N (mostly its time at the goal: 17.7, 33.4 and 64.7 for
# N = 16, 32, 64), so epsilon keeps the share (~0.3) that epsilon = 5 has in Four Rooms (17.6).
env:
  size: 32
epsilon: 10.0
