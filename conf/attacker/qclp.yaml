# Value-minimising attack over occupancy measures (thesis eq. 4.4); entropy > 0 adapts it.
defaults:
  - /schema/attacker/qclp@_here_

norm: "2"          # 1, 2 or inf
solver: CLARABEL
entropy: 0.0       # tau: minimise return - tau * causal entropy (0: the thesis' QCLP)
method: auto       # entropy > 0, norm 2: the L-BFGS dual; entropy 0, norm 2, large world: conic on a certified support; else conic
knowledge: white   # white (knows P, w*, the victim's data) | dynamics | reward | black: estimates them
n_observed: null   # expert demonstrations the adversary observes (null: n_demos)
observed: same     # same: the victim's first n_observed; fresh: an independent sample of the expert
prior: 1.0         # Dirichlet concentration on each successor of a row's support (P-hat)
prior_support: local  # local: the cell and its grid neighbours; all: every state
margin: 0.0        # plan with the radius (1 - margin) * epsilon
