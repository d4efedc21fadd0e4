# Deploy value iteration on the learned reward (greedy) or the MaxEnt policy (soft).
defaults:
  - /schema/evaluator/default@_here_

deploy: greedy
n_eval: 1000
