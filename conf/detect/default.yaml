# Detection on each point's mixed demonstrations: python -m advirl +detect=default
# Logs auroc_<detector> and tpr5_<detector>; needs `pip install -e '.[detect]'`.
defaults:
  - /schema/detect/default@_here_

detectors: [likelihood_expert, likelihood_relearned, mahalanobis, vae_latent, vae_reconstruction]
vae:
  hidden: 128
  latent: null   # null: 64 for fourrooms, 128 otherwise (thesis 6.3)
  epochs: null   # null: 1000 for fourrooms, 100 otherwise (thesis 6.3)
  beta: 0.1
