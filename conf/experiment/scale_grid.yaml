# @package _global_
# Worlds at scale: open N x N grids (T = 3N), N = 16, 32, 64, each at its budget (conf/grid_size)
#   python -m advirl --multirun +experiment=scale_grid
defaults:
  - override /env: open_grid

tracking:
  experiment: scale_grid

hydra:
  launcher:
    seeds_per_task: 1  # a 64 x 64 attack takes minutes: one seed a task spreads them over the workers
  sweeper:
    params:
      +grid_size: n16,n32,n64
      delta: 0,0.1,0.25
      attacker: qclp,random
      seed: range(5)
