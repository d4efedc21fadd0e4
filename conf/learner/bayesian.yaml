# Bayesian IRL (Ramachandran & Amir 2007): a Boltzmann likelihood of the demonstrated actions
# under Q* of the reward, sampled from a Laplace start; deploys the posterior-mean reward.
defaults:
  - /schema/learner/bayesian@_here_

beta: 1.0            # the demonstrator's rationality
likelihood: optimal  # Boltzmann in Q* (Ramachandran & Amir); soft: in the soft Q (learner=bayesian_maxent)
prior: gaussian      # or box (uniform on [-prior_scale, prior_scale]^d)
prior_scale: 1.0
sampler: hmc         # or mh (random-walk Metropolis-Hastings)
chains: 2
samples: 300         # kept per chain, after warmup
warmup: 300
leapfrog_steps: 8
