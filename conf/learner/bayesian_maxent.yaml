# Bayesian IRL with MaxEnt's likelihood: the demonstrated actions Boltzmann in the *soft* Q
# (soft value iteration's policy at temperature 1/beta), smooth and, on deterministic worlds,
# log-concave in w. Its Four Rooms chains need longer HMC trajectories than Q*'s CliffWorld
# ones: 8 leapfrog steps left their ESS at 5-50 (docs/guide/learners.md).
defaults:
  - bayesian

likelihood: soft
leapfrog_steps: 24
