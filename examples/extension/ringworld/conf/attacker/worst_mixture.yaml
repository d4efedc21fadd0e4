# The expert's occupancy mixed with the worst policy's, as far as epsilon allows.
_target_: ringworld.WorstMixtureAttacker
norm: "2"
steps: 60
