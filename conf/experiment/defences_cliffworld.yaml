# @package _global_
# Defences against adaptive attackers, CliffWorld:
#   python -m advirl --multirun +experiment=defences_cliffworld
# 4 deltas x 2 epsilons x 5 attackers x 7 defences x 10 seeds = 2800 points; the launcher
# hands each worker the 4 deltas of one (epsilon, attacker, defence, seed), and the attack
# is shared by the 7 defences through the on-disk cache.
defaults:
  - override /env: cliffworld

tracking:
  experiment: defences_cliffworld

hydra:
  sweeper:
    params:
      delta: 0,0.1,0.25,0.4
      epsilon: 1.0,5.0
      attacker: qclp,qclp_tau0.1,qclp_tau1,random,split
      defence: none,trimmed_mean,median_of_means,geometric_median,spectral_filter,likelihood_filter,partition
      seed: range(10)
