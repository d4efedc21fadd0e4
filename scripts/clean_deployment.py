"""How often the policy deployed on clean data fails, per world, learner setting and n_demos.

    python scripts/clean_deployment.py [--seeds 10] [--n-demos 100 1000 10000] [--out FILE.md]

At δ = 0 (the expert's demonstrations only), for each world (CliffWorld, Four Rooms), each
remedy (:mod:`advirl.evaluation`: the unregularised fit, ``learner.l2`` ∈ {0.01, 0.1}, the
pessimistic deployment) and each ``n_demos``, it runs the seeds through the same pipeline as
``python -m advirl attacker=none delta=0`` and prints a Markdown table: in how many seeds the
greedy deployment fails (its return short of the expert's by more than 5% of the span
between the optimal and the uniform policy, as the reports' check), the mean deployed and
relearned returns, and the mean share of the deployed policy's visits on thin cells.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from advirl.attackers import NoAttacker
from advirl.envs import cliffworld
from advirl.envs.gridworld import gridworld
from advirl.evaluation import Evaluator
from advirl.experiment import run_point
from advirl.learners import MaxEntIRL
from advirl.report.clean import FAIL_SHARE

REMEDIES = {
    "none (l2=0)": (MaxEntIRL(), Evaluator()),
    "learner.l2=0.01": (MaxEntIRL(l2=0.01), Evaluator()),
    "learner.l2=0.1": (MaxEntIRL(l2=0.1), Evaluator()),
    "evaluator.pessimistic=true": (MaxEntIRL(), Evaluator(pessimistic=True)),
}


def row(world: str, mdp, remedy: str, n_demos: int, seeds: int) -> str:
    learner, evaluator = REMEDIES[remedy]
    found = []
    for seed in range(seeds):
        m = run_point(mdp, NoAttacker(), learner, evaluator, delta=0.0, epsilon=1.0, n_demos=n_demos, seed=seed).metrics
        short = (m["return_expert"] - m["return_deployed"]) / (m["return_optimal"] - m["return_uniform"])
        found.append((short > FAIL_SHARE, m["return_deployed"], m["return_relearned"], m["deployed_thin_share"]))
    fails, deployed, relearned, thin = np.array(found, dtype=float).T
    expert = m["return_expert"]
    return (
        f"| {world} | {n_demos} | {remedy} | {int(fails.sum())} of {seeds} | {deployed.mean():.2f} | "
        f"{relearned.mean():.2f} | {expert:.2f} | {thin.mean():.3f} |"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--n-demos", type=int, nargs="+", default=[100, 1000, 10000])
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    worlds = {"cliffworld": cliffworld(), "fourrooms": gridworld("fourrooms", horizon=50)}
    lines = [
        "| world | n_demos | remedy | clean greedy fails | deployed | relearned | expert | thin share |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for world, mdp in worlds.items():
        for n_demos in args.n_demos:
            for remedy in REMEDIES:
                lines.append(row(world, mdp, remedy, n_demos, args.seeds))
                print(lines[-1], flush=True)
    if args.out:
        args.out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
