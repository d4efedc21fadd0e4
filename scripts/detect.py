"""Detection study across ε (thesis 6.3): one β-VAE on all the data, every detector measured.

    python scripts/detect.py --env fourrooms --attacker qclp --epsilon 1 2.5 5 10 20 30 --out docs/detect

For each ε it mixes ``(1−δ)N`` expert with ``δN`` adversarial demonstrations, relearns
MaxEnt IRL from the mix, and scores every trajectory with each detector (the VAE is
trained once on the union of the mixes, as in the thesis's figures). It writes the
AUROC / TPR@5%FPR table (CSV and markdown), the AUROC-vs-ε figure, the loss curves
with PCA and t-SNE of the embeddings, and logs all of it to MLflow (experiment
``detect``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import matplotlib.pyplot as plt
import mlflow
import numpy as np
import pandas as pd
import seaborn as sns

from advirl.attackers import QCLPAttacker, RandomAttacker
from advirl.data import Trajectories, mean_feature_counts, mix, sample_trajectories
from advirl.detection.run import DETECTORS, embedding_figure, metrics, scores
from advirl.detection.settings import VAEConfig
from advirl.detection.vae import fit_vae
from advirl.envs import cliffworld, fourrooms
from advirl.experiment import streams
from advirl.learners import MaxEntIRL
from advirl.planning import soft_value_iteration
from advirl.tracking import experiment_id, log_batch, resolve_uri

WORLDS = {"cliffworld": cliffworld, "fourrooms": fourrooms}
ATTACKERS = {"qclp": QCLPAttacker, "random": RandomAttacker}


def study(env: str, attacker: str, epsilons: list[float], delta: float, n_demos: int, seed: int, epochs: int | None):
    mdp = WORLDS[env]()
    rngs = streams(seed)
    expert = soft_value_iteration(mdp).policy
    demos = sample_trajectories(mdp, expert, n_demos, rngs["expert"])
    mu_expert = mean_feature_counts(mdp, demos)
    parts = []
    for eps in epsilons:
        attack = ATTACKERS[attacker]().attack(mdp, mu_expert, eps, expert_policy=expert, rng=rngs["adversary"])
        adversary = attack.sample(mdp, n_demos, rngs["adversary"])
        mixed, is_adv = mix(demos, adversary, delta, rngs["mixing"])
        relearned = MaxEntIRL().fit(mdp, mean_feature_counts(mdp, mixed)).policy
        parts.append((eps, mixed, is_adv, relearned))
    union = Trajectories.concatenate(*(p[1] for p in parts))
    vae = fit_vae(union, mdp.n_states, mdp.n_actions, VAEConfig(epochs=epochs, seed=seed).for_world(env))
    rows = []
    for eps, mixed, is_adv, relearned in parts:
        found = metrics(
            is_adv, scores(mdp, mixed, DETECTORS, expert_policy=expert, relearned_policy=relearned, vae=vae)
        )
        for name in DETECTORS:
            rows.append(
                dict(
                    env=env,
                    attacker=attacker,
                    epsilon=eps,
                    delta=delta,
                    detector=name,
                    auroc=found[f"auroc_{name}"],
                    tpr5=found[f"tpr5_{name}"],
                )
            )
    groups = np.concatenate([np.where(is_adv, f"{eps:g}", "expert") for eps, _, is_adv, _ in parts])
    figure = embedding_figure(vae.history, vae.embed(union), groups, seed=seed)
    return pd.DataFrame(rows), figure, vae


def markdown_table(wide: pd.DataFrame) -> str:
    lines = ["| ε | " + " | ".join(wide.columns) + " |", "|---" * (len(wide.columns) + 1) + "|"]
    lines += [f"| {eps:g} | " + " | ".join(f"{v:.3f}" for v in row) + " |" for eps, row in wide.iterrows()]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", choices=sorted(WORLDS), required=True)
    parser.add_argument("--attacker", choices=sorted(ATTACKERS), default="qclp")
    parser.add_argument("--epsilon", type=float, nargs="+", required=True)
    parser.add_argument("--delta", type=float, default=0.25)
    parser.add_argument("--n-demos", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--epochs", type=int, default=None, help="VAE epochs (default: thesis, 1000 / 100)")
    parser.add_argument("--out", type=Path, default=Path("detect"))
    parser.add_argument("--tracking-uri", default="sqlite:///mlruns/mlflow.db")
    args = parser.parse_args()

    table, figure, vae = study(args.env, args.attacker, args.epsilon, args.delta, args.n_demos, args.seed, args.epochs)
    args.out.mkdir(parents=True, exist_ok=True)
    stem = f"{args.env}_{args.attacker}"
    table.to_csv(args.out / f"auroc_{stem}.csv", index=False)
    wide = table.pivot(index="epsilon", columns="detector", values="auroc")
    (args.out / f"auroc_{stem}.md").write_text(
        f"AUROC, {args.env}, {args.attacker}, δ={args.delta}, N={args.n_demos}, VAE epochs={vae.cfg.epochs}\n\n"
        + markdown_table(wide)
        + "\n"
    )
    figure.savefig(args.out / f"embeddings_{stem}.png", dpi=100)
    plt.close(figure)
    grid = sns.relplot(
        data=table, x="epsilon", y="auroc", hue="detector", kind="line", marker="o", height=3.2, aspect=1.5
    )
    grid.set(xscale="log", ylim=(0, 1.02), title=f"{args.env}, {args.attacker}: AUROC vs ε (δ={args.delta})")
    grid.savefig(args.out / f"auroc_vs_epsilon_{stem}.png", dpi=100)
    plt.close(grid.figure)

    uri = resolve_uri(args.tracking_uri, Path.cwd())
    client = mlflow.MlflowClient(uri)
    run = client.create_run(
        experiment_id(client, "detect", uri), run_name=stem, tags={"env": args.env, "attacker": args.attacker}
    )
    log_batch(
        client,
        run.info.run_id,
        metrics={
            f"{m}_{r.detector}_eps{r.epsilon:g}": getattr(r, m) for r in table.itertuples() for m in ("auroc", "tpr5")
        },
        params={
            "delta": str(args.delta),
            "n_demos": str(args.n_demos),
            "epochs": str(vae.cfg.epochs),
            "epsilons": " ".join(f"{e:g}" for e in args.epsilon),
        },
    )
    client.log_artifacts(run.info.run_id, str(args.out))
    client.set_terminated(run.info.run_id)
    print(wide.to_string(float_format=lambda v: f"{v:.3f}"))


if __name__ == "__main__":
    main()
