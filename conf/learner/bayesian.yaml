# Bayesian IRL (Ramachandran & Amir 2007): a Boltzmann likelihood of the demonstrated actions
# under Q* of the reward, sampled by adaptive random-walk Metropolis-Hastings; deploys the posterior mean.
defaults:
  - schema_bayesian

beta: 1.0            # the demonstrator's rationality
prior: gaussian      # or box (uniform on [-prior_scale, prior_scale]^d)
prior_scale: 1.0
chains: 2
samples: 2000        # kept per chain, after warmup
warmup: 2000
