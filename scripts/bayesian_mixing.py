"""Do Bayesian IRL's chains mix? Split-R̂ and bulk ESS of the weights and of the deployed return.

    python scripts/bayesian_mixing.py [--seeds 3] [--n-demos 1000] [--out FILE.md]

For each world (CliffWorld, Four Rooms), each member (``learner=bayesian``: Boltzmann in
``Q*``; ``learner=bayesian_maxent``: in the soft ``Q``) with its config's settings and each
seed, it samples the posterior from ``--n-demos`` soft-expert demonstrations, and prints a
Markdown row: the
fit's CPU seconds, the largest split-R̂ and the smallest ESS over the weights
(:mod:`advirl.learners.mcmc`), and the same two for the true return of the greedy policy
each draw deploys (constant over every draw: "—", nothing to mix), against the issue's
targets (split-R̂ ≤ 1.05, ESS ≥ 200, ≤ 60 s a fit).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate

from advirl.app import CONF_DIR
from advirl.data import sample_trajectories
from advirl.envs import cliffworld
from advirl.envs.gridworld import gridworld
from advirl.evaluation import deploy
from advirl.learners import BayesianIRL
from advirl.learners.mcmc import effective_sample_size, mixed, split_rhat
from advirl.planning import policy_return, soft_value_iteration


def member(name: str, seed: int) -> BayesianIRL:
    """``learner=<name>`` as the app builds it, with ``learner.seed=<seed>``."""
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return instantiate(compose("config", overrides=[f"learner={name}", f"learner.seed={seed}"]).learner)


def row(world: str, mdp, name: str, seed: int, n_demos: int) -> str:
    demos = sample_trajectories(mdp, soft_value_iteration(mdp).policy, n_demos, np.random.default_rng(seed))
    learner = member(name, seed)
    start = time.process_time()  # CPU seconds (every thread's): with one BLAS thread, a core's wall time
    draws = learner.sample(mdp, demos).draws  # (chains, samples, d)
    seconds = time.process_time() - start
    returns = np.array([policy_return(mdp, deploy(mdp, mdp.features @ w)) for w in draws.reshape(-1, mdp.n_features)])
    returns = returns.reshape((*draws.shape[:2], 1))
    if np.ptp(returns) == 0:
        deployed = f"— (every draw {returns.flat[0]:.2f})"
    else:
        deployed = f"{split_rhat(returns)[0]:.3f} / {effective_sample_size(returns)[0]:.0f}"
    return (
        f"| {world} | {name} | {seed} | {seconds:.1f} | {split_rhat(draws).max():.3f} | "
        f"{effective_sample_size(draws).min():.0f} | {deployed} | {'yes' if mixed(draws) else 'no'} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--n-demos", type=int, default=1000)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    worlds = {"cliffworld": cliffworld(), "fourrooms": gridworld("fourrooms", horizon=50)}
    lines = [
        "| world | learner | seed | CPU seconds | max split-R̂ (weights) | min ESS (weights) "
        "| deployed return: split-R̂ / ESS | mixed |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    print("\n".join(lines), flush=True)
    for world, mdp in worlds.items():
        for name in ("bayesian", "bayesian_maxent"):
            for seed in range(args.seeds):
                lines.append(row(world, mdp, name, seed, args.n_demos))
                print(lines[-1], flush=True)
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
