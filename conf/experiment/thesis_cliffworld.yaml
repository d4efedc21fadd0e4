# @package _global_
# Thesis Ch. 5, CliffWorld: python -m advirl --multirun +experiment=thesis_cliffworld
# delta is listed first so it varies slowest: every attack is solved at delta=0 and
# the later deltas find it in the cache.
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
