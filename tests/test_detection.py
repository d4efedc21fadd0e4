"""Detectors on constructed cases with a known answer, and a tiny β-VAE end to end."""

import mlflow
import numpy as np
import pytest

pytest.importorskip("torch")

from advirl.data import Trajectories, mean_feature_counts, sample_trajectories
from advirl.detection.run import DETECTORS, embedding_figure, metrics, scores
from advirl.detection.scores import auroc, tpr_at_fpr
from advirl.detection.settings import VAEConfig
from advirl.detection.vae import fit_vae
from advirl.envs import cliffworld
from advirl.learners import MaxEntIRL
from advirl.planning import soft_value_iteration
from tests.test_app import advirl, runs

N = 300
TINY = VAEConfig(hidden=16, latent=4, epochs=25, embed=8, batch_size=64, lr=3e-3)


@pytest.fixture(scope="module")
def world():
    mdp = cliffworld()
    return mdp, soft_value_iteration(mdp).policy


def _case(world, other_policy, seed, n_other):
    """N expert trajectories and ``n_other`` from ``other_policy``, with labels and both reference policies."""
    mdp, expert = world
    rng = np.random.default_rng(seed)
    clean = sample_trajectories(mdp, expert, N, rng)
    other = sample_trajectories(mdp, other_policy, n_other, rng)
    mixed = Trajectories.concatenate(clean, other)
    labels = np.arange(len(mixed)) >= N
    relearned = MaxEntIRL().fit(mdp, mean_feature_counts(mdp, mixed)).policy
    vae = fit_vae(mixed, mdp.n_states, mdp.n_actions, TINY)
    return mdp, mixed, labels, expert, relearned, vae


def test_vae_loss_decreases_and_embeds(world):
    mdp, expert = world
    traj = sample_trajectories(mdp, expert, 200, np.random.default_rng(0))
    vae = fit_vae(traj, mdp.n_states, mdp.n_actions, TINY)
    total = vae.history["total"]
    assert len(total) == TINY.epochs and total[-1] < 0.8 * total[0]
    assert vae.embed(traj).shape == (200, TINY.latent)
    again = fit_vae(traj, mdp.n_states, mdp.n_actions, TINY)
    assert again.history["total"] == total  # seeded


@pytest.mark.slow
def test_identical_distributions_give_auroc_near_half(world):
    mdp, mixed, labels, expert, relearned, vae = _case(world, world[1], seed=1, n_other=N // 3)
    found = metrics(labels, scores(mdp, mixed, DETECTORS, expert_policy=expert, relearned_policy=relearned, vae=vae))
    # N/3 against N draws of one distribution: the AUROC's std is about 0.035; allow 4 of them.
    for name in DETECTORS:
        assert abs(found[f"auroc_{name}"] - 0.5) <= 0.14, (name, found)


@pytest.mark.slow
def test_an_obviously_different_policy_is_detected(world):
    # A quarter of the data from the uniform policy: random actions are unlikely under the
    # expert's and the relearned policy, hard to reconstruct, and wander into the cliff.
    # (A deterministic policy would not do: the VAE reconstructs it better than the expert.)
    uniform = np.full_like(world[1], 0.25)
    mdp, mixed, labels, expert, relearned, vae = _case(world, uniform, seed=2, n_other=N // 3)
    found = metrics(labels, scores(mdp, mixed, DETECTORS, expert_policy=expert, relearned_policy=relearned, vae=vae))
    for name in DETECTORS:
        assert found[f"auroc_{name}"] >= 0.95, (name, found)


def test_auroc_and_tpr_on_known_scores():
    labels = np.array([0, 0, 0, 0, 1, 1, 1, 1], dtype=bool)
    assert auroc(labels, np.arange(8.0)) == 1.0
    assert auroc(labels, -np.arange(8.0)) == 0.0
    assert tpr_at_fpr(labels, np.arange(8.0)) == 1.0
    with pytest.raises(ValueError, match="both expert and adversarial"):
        auroc(np.ones(4, dtype=bool), np.arange(4.0))
    with pytest.raises(ValueError, match="unknown"):
        scores(
            cliffworld(),
            Trajectories(np.zeros((1, 11), int), np.zeros((1, 10), int)),
            ["psychic"],
            expert_policy=None,
            relearned_policy=None,
        )


def test_vae_settings_fill_only_what_is_unset():
    # Unset sizes come from the world (the thesis sizes Four Rooms and CliffWorld differently).
    rooms, cliff = VAEConfig().for_world("fourrooms"), VAEConfig().for_world("cliffworld")
    assert None not in (rooms.latent, rooms.epochs, cliff.latent, cliff.epochs)
    assert (rooms.latent, rooms.epochs) != (cliff.latent, cliff.epochs)
    # Whatever the user set wins.
    mine = VAEConfig(latent=5, epochs=3).for_world("fourrooms")
    assert (mine.latent, mine.epochs) == (5, 3)
    with pytest.raises(ValueError, match="for_world"):
        fit_vae(Trajectories(np.zeros((2, 3), int), np.zeros((2, 2), int)), 3, 2, VAEConfig())


def test_embedding_figure_draws_every_trajectory_in_its_group(world):
    mdp, expert = world
    traj = sample_trajectories(mdp, expert, 60, np.random.default_rng(0))
    vae = fit_vae(traj, mdp.n_states, mdp.n_actions, VAEConfig(hidden=8, latent=2, epochs=2, embed=4))
    groups = np.array(["expert"] * 30 + ["1"] * 20 + ["5"] * 10)
    fig = embedding_figure(vae.history, vae.embed(traj), groups)
    loss, pca, tsne = fig.axes
    assert len(loss.lines) == len(vae.history)
    for ax in (pca, tsne):
        # One scatter per group, expert first, each with all of its points.
        assert [len(c.get_offsets()) for c in ax.collections] == [30, 20, 10]
    assert [t.get_text() for t in pca.get_legend().get_texts()] == ["expert", "adversarial ε=1", "adversarial ε=5"]


@pytest.mark.slow
def test_detection_from_the_app(tmp_path):
    # At ε = 10 the adversary's actions are far from the expert's (docs/guide/detection.md: AUROC 1.00 at N = 1000):
    # the app must hand the detectors the right labels for the oracle score to see it.
    advirl(
        tmp_path,
        "n_demos=80",
        "evaluator.n_eval=10",
        "delta=0.25",
        "epsilon=10",
        "+detect=default",
        "detect.vae.epochs=3",
        "detect.vae.hidden=8",
        "detect.vae.latent=2",
    )
    (run,) = runs(tmp_path)
    assert set(run.data.metrics) >= {f"{kind}_{name}" for kind in ("auroc", "tpr5") for name in DETECTORS}
    assert run.data.metrics["auroc_likelihood_expert"] >= 0.9
    artifacts = {a.path for a in mlflow.MlflowClient().list_artifacts(run.info.run_id, "figures")}
    assert "figures/detection.png" in artifacts
