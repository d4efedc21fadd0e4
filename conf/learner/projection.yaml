# Apprenticeship learning by projection (Abbeel & Ng 2004): deploys the mixture of the visited
# greedy policies once its features are within tol of the data's (L2).
defaults:
  - /schema/learner/projection@_here_

tol: 0.1
max_iter: 500
