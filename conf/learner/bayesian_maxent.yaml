# Bayesian IRL with MaxEnt's likelihood: the demonstrated actions Boltzmann in the *soft* Q
# (soft value iteration's policy at temperature 1/beta), smooth and, on deterministic worlds,
# log-concave in w; the sampler and its sizes are learner=bayesian's. Where its chains mix and
# where they do not: docs/guide/learners.md.
defaults:
  - bayesian

likelihood: soft
