# Constrained random baseline (thesis 4.3.5): same feasible set, no harmful objective.
defaults:
  - /schema/attacker/random@_here_

mode: max_entropy  # or random_objective
method: auto       # max_entropy with norm 2: the L-BFGS dual; else the conic program
norm: "2"
solver: CLARABEL
