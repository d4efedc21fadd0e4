# Value-minimising attack over occupancy measures (thesis eq. 4.4).
defaults:
  - schema_qclp

norm: "2"          # 1, 2 or inf
solver: CLARABEL
solver_options: {}
