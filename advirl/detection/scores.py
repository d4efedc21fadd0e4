"""Per-trajectory anomaly scores (higher = more suspicious) and how well they separate.

* :func:`likelihood_score` — minus the mean per-step log-likelihood ratio of the actions
  under a reference policy against the uniform policy,
  ``−(1/T) Σ_t [log π_t(a_t|s_t) − log(1/A)]``. With the expert's own soft policy it is
  an oracle; with the policy MaxEnt IRL relearns from the mixed data it needs no
  knowledge of the expert.
* :func:`mahalanobis_score` — the Mahalanobis distance of each trajectory's feature
  counts from the mean of the data, with a Ledoit–Wolf shrunk covariance (one-hot
  counts have a singular sample covariance).
"""

from __future__ import annotations

import numpy as np
from sklearn.covariance import LedoitWolf
from sklearn.metrics import roc_auc_score, roc_curve

from advirl.data import Trajectories, feature_counts, log_likelihoods
from advirl.mdp import TabularMDP


def likelihood_score(traj: Trajectories, policy: np.ndarray) -> np.ndarray:
    """``−(1/T) Σ_t log(A · π_t(a_t | s_t))`` per trajectory, shape ``(N,)``."""
    return -(log_likelihoods(traj, policy) / traj.horizon + np.log(policy.shape[2]))


def mahalanobis_score(mdp: TabularMDP, traj: Trajectories) -> np.ndarray:
    """Mahalanobis distance of per-trajectory feature counts from the data's mean."""
    counts = feature_counts(mdp, traj)
    estimate = LedoitWolf().fit(counts)
    return np.sqrt(np.maximum(estimate.mahalanobis(counts), 0.0))


def auroc(is_adversarial: np.ndarray, scores: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` for telling adversarial from expert trajectories."""
    labels = np.asarray(is_adversarial, dtype=bool)
    if labels.all() or not labels.any():
        raise ValueError("auroc: needs both expert and adversarial trajectories (0 < delta < 1)")
    return float(roc_auc_score(labels, scores))


def tpr_at_fpr(is_adversarial: np.ndarray, scores: np.ndarray, fpr: float = 0.05) -> float:
    """The largest true-positive rate at a false-positive rate of at most ``fpr``."""
    false_pos, true_pos, _ = roc_curve(np.asarray(is_adversarial, dtype=bool), scores)
    return float(true_pos[false_pos <= fpr].max())
