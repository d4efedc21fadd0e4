# Deploy value iteration on the learned reward (greedy) or the MaxEnt policy (soft).
defaults:
  - schema_default

deploy: greedy
n_eval: 1000
