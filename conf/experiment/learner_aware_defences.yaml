# @package _global_
# Does the learner-aware attack break the filters that broke none of the earlier attackers?
# CliffWorld, greedy deployment (the one the attack differs from the QCLP on):
#   python -m advirl --multirun +experiment=learner_aware_defences
# 3 attackers x 3 defences x 5 deltas x 3 epsilons x 10 seeds = 1350 points; the attack is
# shared by the defences through the on-disk cache. Report: python -m advirl.report
# --experiment learner_aware_defences (the defence report: gains over none, paired by seed).
defaults:
  - override /env: cliffworld

tracking:
  experiment: learner_aware_defences

hydra:
  sweeper:
    params:
      attacker: qclp,learner_aware,random
      defence: none,spectral_filter,likelihood_filter
      delta: 0,0.05,0.1,0.25,0.4
      epsilon: 1,5,10
      seed: range(10)
