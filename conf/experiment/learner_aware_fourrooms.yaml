# @package _global_
# The learner-aware attack against the thesis's QCLP and the random baseline, Four Rooms:
#   python -m advirl --multirun +experiment=learner_aware_fourrooms
# 3 attackers x 6 deltas x 3 epsilons x 2 deployments x 10 seeds = 1080 points. delta = 0 is the
# clean reference and delta = 0.5 the headline's random data. The learner-aware attack depends
# on delta and on the deployment it aims at, so its points are blocks of one delta (the others
# keep their delta-free blocks). Report: python -m advirl.report --experiment learner_aware_fourrooms
defaults:
  - override /env: fourrooms

tracking:
  experiment: learner_aware_fourrooms

hydra:
  sweeper:
    params:
      attacker: qclp,learner_aware,random
      evaluator.deploy: greedy,soft
      delta: 0,0.05,0.1,0.25,0.4,0.5
      epsilon: 1,5,20
      seed: range(10)
