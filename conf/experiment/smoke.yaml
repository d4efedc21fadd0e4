# @package _global_
# A first look (and the CI run): a few points of each world, small data.
n_demos: 200
evaluator:
  n_eval: 100

tracking:
  experiment: smoke

hydra:
  sweeper:
    params:
      env: cliffworld,fourrooms
      delta: 0,0.25
      epsilon: 1,5
      attacker: qclp,random
      seed: 0
