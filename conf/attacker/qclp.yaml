# Value-minimising attack over occupancy measures (thesis eq. 4.4); entropy > 0 adapts it.
defaults:
  - schema_qclp

norm: "2"          # 1, 2 or inf
solver: CLARABEL
entropy: 0.0       # tau: minimise return - tau * causal entropy (0: the thesis' QCLP)
method: auto       # entropy > 0, norm 2: the L-BFGS dual; entropy 0, norm 2, large world: conic on a certified support; else conic
