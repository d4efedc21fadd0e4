# @package _global_
# Thesis Ch. 5, Four Rooms: python -m advirl --multirun +experiment=thesis_fourrooms
defaults:
  - override /env: fourrooms

tracking:
  experiment: thesis_fourrooms

hydra:
  sweeper:
    params:
      delta: 0,0.1,0.15,0.25,0.3,0.4,0.5
      epsilon: 1,2.5,5,10,20,30
      attacker: qclp,random
      seed: range(24)
