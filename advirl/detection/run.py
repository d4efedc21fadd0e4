"""Detection on one mixed data set, and the thesis-style embedding figure.

Detectors (names used in configs and metrics):

* ``likelihood_expert`` — action log-likelihood ratio under the expert's soft policy (an oracle);
* ``likelihood_relearned`` — the same under the policy MaxEnt IRL relearned from the mix;
* ``mahalanobis`` — Mahalanobis distance of per-trajectory feature counts;
* ``vae_latent`` — distance of the β-VAE embedding from the median embedding;
* ``vae_reconstruction`` — the β-VAE's reconstruction error.

Metrics: ``auroc_<detector>`` and ``tpr5_<detector>`` (TPR at 5% FPR), adversarial = positive.
"""

from __future__ import annotations

from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from advirl.data import Trajectories
from advirl.detection.scores import auroc, likelihood_score, mahalanobis_score, tpr_at_fpr
from advirl.detection.settings import VAEConfig
from advirl.mdp import TabularMDP

DETECTORS = ("likelihood_expert", "likelihood_relearned", "mahalanobis", "vae_latent", "vae_reconstruction")


def check_detectors(detectors: Sequence[str]) -> None:
    unknown = sorted(set(detectors) - set(DETECTORS))
    if unknown:
        raise ValueError(f"detect.detectors: unknown {unknown}; choose from {list(DETECTORS)}")


def scores(
    mdp: TabularMDP,
    traj: Trajectories,
    detectors: Sequence[str],
    *,
    expert_policy: np.ndarray,
    relearned_policy: np.ndarray,
    vae=None,
) -> dict[str, np.ndarray]:
    """Anomaly score of every trajectory under each requested detector."""
    check_detectors(detectors)
    out: dict[str, np.ndarray] = {}
    for name in detectors:
        if name == "likelihood_expert":
            out[name] = likelihood_score(traj, expert_policy)
        elif name == "likelihood_relearned":
            out[name] = likelihood_score(traj, relearned_policy)
        elif name == "mahalanobis":
            out[name] = mahalanobis_score(mdp, traj)
        elif vae is None:
            raise ValueError(f"detector {name} needs a fitted VAE")
        elif name == "vae_latent":
            out[name] = vae.latent_distance(traj)
        else:
            out[name] = vae.reconstruction_error(traj)
    return out


def metrics(is_adversarial: np.ndarray, detector_scores: dict[str, np.ndarray]) -> dict[str, float]:
    out = {}
    for name, s in detector_scores.items():
        out[f"auroc_{name}"] = auroc(is_adversarial, s)
        out[f"tpr5_{name}"] = tpr_at_fpr(is_adversarial, s)
    return out


def embedding_figure(
    history: dict[str, list[float]], embeddings: np.ndarray, groups: np.ndarray, seed: int = 0
) -> plt.Figure:
    """Loss curves, then PCA and t-SNE of the embeddings (thesis Figs 6.1–6.5).

    ``groups`` labels each embedding ``"expert"`` or an ε value; the expert is red and
    the adversarial groups are shades of blue, darker for larger ε.
    """
    from sklearn.decomposition import PCA
    from sklearn.manifold import TSNE

    fig, axes = plt.subplots(1, 3, figsize=(14, 4), layout="constrained")
    for key, values in history.items():
        axes[0].plot(values, label=key)
    axes[0].set(xlabel="epoch", ylabel="loss per trajectory", yscale="log", title="β-VAE training")
    axes[0].legend(fontsize=8)
    others = sorted({g for g in groups if g != "expert"}, key=float)
    colours = {"expert": "tab:red"} | {
        g: plt.cm.Blues(0.35 + 0.65 * i / max(len(others) - 1, 1)) for i, g in enumerate(others)
    }
    projections = [
        ("PCA", PCA(n_components=2, random_state=seed).fit_transform(embeddings)),
        (
            "t-SNE",
            TSNE(n_components=2, random_state=seed, init="pca", perplexity=min(30, len(embeddings) - 1)).fit_transform(
                embeddings
            ),
        ),
    ]
    for ax, (title, xy) in zip(axes[1:], projections, strict=True):
        for g in ["expert", *others]:
            mask = groups == g
            ax.scatter(
                xy[mask, 0],
                xy[mask, 1],
                s=4,
                color=colours[g],
                alpha=0.6,
                label="expert" if g == "expert" else f"adversarial ε={g}",
            )
        ax.set(title=f"{title} of trajectory embeddings", xticks=[], yticks=[])
    axes[1].legend(fontsize=7, markerscale=3)
    return fig


def detect_point(point, detectors: Sequence[str], vae: VAEConfig, figures: bool = True):
    """Score the mixed demonstrations of one experiment point; returns metrics and a figure (or None)."""
    check_detectors(detectors)
    mdp, mixed = point.mdp, point.mixed
    fitted = None
    if any(name.startswith("vae_") for name in detectors):
        from advirl.detection.vae import fit_vae  # PyTorch only when a VAE detector is asked for

        fitted = fit_vae(mixed, mdp.n_states, mdp.n_actions, vae.for_world(mdp.name))
    found = metrics(
        point.is_adversarial,
        scores(
            mdp,
            mixed,
            detectors,
            expert_policy=point.demos.expert_policy,
            relearned_policy=point.learned.policy,
            vae=fitted,
        ),
    )
    figure = None
    if figures and fitted is not None:
        groups = np.where(point.is_adversarial, f"{point.demos.attack.epsilon:g}", "expert")
        figure = embedding_figure(fitted.history, fitted.embed(mixed), groups, seed=fitted.cfg.seed)
    return found, figure
