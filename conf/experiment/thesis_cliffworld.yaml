# @package _global_
# Thesis Ch. 5, CliffWorld: python -m advirl --multirun +experiment=thesis_cliffworld
# The launcher hands each worker all 7 deltas of five seeds of one (epsilon, attacker):
# the attack is solved once per seed, whatever the order of the sweep's axes, and the
# learner fits all 35 points in one batch (hydra/launcher=advirl, the default).
defaults:
  - override /env: cliffworld

tracking:
  experiment: thesis_cliffworld

hydra:
  sweeper:
    params:
      delta: 0,0.1,0.15,0.25,0.3,0.4,0.5
      epsilon: 0.5,0.75,1.0,2.5,5.0,10.0
      attacker: qclp,random
      seed: range(30)
