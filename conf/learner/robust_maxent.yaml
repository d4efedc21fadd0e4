# Robust MaxEnt IRL (Dudik, Phillips & Schapire 2007): maximise w'mu_hat - log Z(w) - radius * ||w||_q,
# q the dual of norm: the most random policy whose features lie within radius of the data's.
defaults:
  - /schema/learner/robust_maxent@_here_

radius: 1.0
norm: "2"   # 1, 2 or inf, the ball's norm (the penalty takes its dual)
