# @package _global_
# Does the attack's damage carry over to other IRL paradigms? python -m advirl --multirun +experiment=transfer_fourrooms
# 2 attackers x 5 learners x 5 deltas x 2 epsilons x 10 seeds = 1000 points. delta = 0.5 is
# there for the headline (10% malicious against 50% random); delta = 0 is each learner's
# clean reference. The attack is solved once per (epsilon, attacker, seed) and shared by the
# learners through the on-disk cache.
defaults:
  - override /env: fourrooms

tracking:
  experiment: transfer_fourrooms

hydra:
  sweeper:
    params:
      attacker: qclp,random
      learner: maxent,robust_maxent_r0.5,robust_maxent_r2,bayesian,projection
      delta: 0,0.1,0.25,0.4,0.5
      epsilon: 1,5
      seed: range(10)
