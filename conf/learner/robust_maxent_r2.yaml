# Robust MaxEnt IRL with a feature ball of radius 2: the shift delta * epsilon that 40% of data
# from an adversary at epsilon = 5 makes in the data's mean features (in expectation, L2).
defaults:
  - robust_maxent

radius: 2
