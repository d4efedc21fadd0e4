# Drop points along the top principal direction while its variance is inflated.
defaults:
  - /schema/defence/spectral_filter@_here_

threshold: 2.0     # stop when top eigenvalue <= threshold * (robust scale along it)^2
step: 0.01         # fraction of N dropped per round
max_removed: 0.5   # never drop more than this fraction, in [0, 1)
