# Deploy value iteration on the learned reward (greedy) or the MaxEnt policy (soft).
# A cell the learner's demonstrations visit fewer than thin_visits times is thin: the run
# logs the deployed policy's share of visits there; pessimistic=true deploys on r̂ with
# each thin cell's reward lowered to the smallest r̂ (advirl.evaluation).
defaults:
  - /schema/evaluator/default@_here_

deploy: greedy
n_eval: 1000
thin_visits: 5
pessimistic: false
