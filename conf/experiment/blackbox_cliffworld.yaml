# @package _global_
# The black-box adversary (advirl.attackers.knowledge): python -m advirl --multirun +experiment=blackbox_cliffworld
# knowledge × n_observed × δ × ε × seeds with qclp; δ = 0 is each seed's clean reference.
defaults:
  - override /env: cliffworld

attacker:
  prior_support: all  # diagonal moves and a two-row wind: most successors lie outside the four neighbours

tracking:
  experiment: blackbox_cliffworld

hydra:
  sweeper:
    params:
      attacker: qclp
      attacker.knowledge: white,dynamics,reward,black
      attacker.n_observed: 10,100,1000
      delta: 0,0.1,0.25,0.4
      epsilon: 1,5
      seed: range(10)
