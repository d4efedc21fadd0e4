"""Detecting adversarial demonstrations: per-trajectory anomaly scores and their AUROC.

The score-based detectors are numpy and scikit-learn; the LSTM β-VAE (thesis 6.3) lives
in :mod:`advirl.detection.vae` and needs the ``advirl[detect]`` extra (PyTorch).
"""

from advirl.detection.run import DETECTORS, metrics, scores
from advirl.detection.scores import auroc, likelihood_score, mahalanobis_score, tpr_at_fpr

__all__ = ["DETECTORS", "auroc", "likelihood_score", "mahalanobis_score", "metrics", "scores", "tpr_at_fpr"]
