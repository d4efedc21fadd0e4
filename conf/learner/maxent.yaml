# Finite-horizon maximum causal entropy IRL (thesis Algorithm 1).
defaults:
  - /schema/learner/maxent@_here_

optimizer: lbfgs   # or gradient (Algorithm 1; step adam|plain with lr)
tol: 1.0e-3
l2: 0.0
