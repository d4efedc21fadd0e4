# Robust MaxEnt IRL with a feature ball of radius 0.5: the shift delta * epsilon that 10% of data
# from an adversary at epsilon = 5 makes in the data's mean features (in expectation, L2).
defaults:
  - robust_maxent

radius: 0.5
