# Budget splitting: a share harm_share of QCLP trajectories (budget epsilon / harm_share
# around a shifted centre), the rest the expert's own; the mixture stays within epsilon.
defaults:
  - /schema/attacker/split@_here_

harm_share: 0.5    # lambda in (0, 1]; 1 is the QCLP
norm: "2"
solver: CLARABEL
entropy: 0.0
method: auto
