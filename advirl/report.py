"""Sweep figures and the claims report of thesis Chapter 5, built from MLflow runs.

``python scripts/report.py --experiment thesis_cliffworld --experiment thesis_fourrooms``
reads the FINISHED child runs with ``mlflow.search_runs`` and writes, for each of the two
deployments (``return_deployed``: value iteration on r̂; ``return_relearned``: the MaxEnt
soft policy):

* ``fig5_1_worlds.png`` — the world maps;
* ``fig_return_vs_delta_<env>_<metric>.png`` — thesis Figs 5.2 / 5.4: return against δ,
  one panel per ε, malicious and random curves (mean ± std over seeds) and the
  expert-only (δ = 0) reference;
* ``fig_return_vs_epsilon_<env>_<metric>.png`` — Figs 5.3 / 5.5: return against ε, one
  panel per δ;
* ``fig5_6_heatmaps_<metric>.png`` — δ×ε heatmaps of the malicious return, worlds side by side;
* ``cells.csv`` — mean, std and count of every (world, attacker, δ, ε) cell;
* ``claims.md`` — each Chapter 5 claim, the numbers that test it, and whether it holds.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import mlflow  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402
import yaml  # noqa: E402
from hydra.utils import instantiate  # noqa: E402

from advirl.plots import draw_world  # noqa: E402

METRICS = ("return_deployed", "return_relearned")
ATTACKERS = {"qclp": "malicious", "random": "random"}
CELL = ["env", "attacker", "delta", "epsilon"]
#: "About as much": the malicious drop is at least this fraction of the random one.
ABOUT = 0.9
#: Random-baseline drops below this fraction of (optimal − uniform) are too small for a ratio.
MIN_DROP = 0.01


def load_runs(experiments: list[str], uri: str) -> pd.DataFrame:
    """One row per FINISHED child run (latest per config hash), with the columns the report uses."""
    mlflow.set_tracking_uri(uri)
    raw = mlflow.search_runs(experiment_names=experiments, filter_string="attributes.status = 'FINISHED'")
    if raw.empty:
        raise ValueError(f"no FINISHED runs in experiments {experiments} at {uri}")
    if "tags.advirl.sweep" in raw:
        raw = raw[raw["tags.advirl.sweep"] != "true"]
    raw = raw.sort_values("start_time").drop_duplicates("tags.config_hash", keep="last")
    df = pd.DataFrame({
        "run_id": raw["run_id"], "env": raw["tags.env"], "attacker": raw["tags.attacker"],
        "delta": raw["params.delta"].astype(float), "epsilon": raw["params.epsilon"].astype(float),
        "seed": raw["params.seed"].astype(int), "artifact_uri": raw["artifact_uri"],
    })
    for column in raw.columns:
        if column.startswith("metrics."):
            df[column.removeprefix("metrics.")] = raw[column].astype(float)
    return df.reset_index(drop=True)


def cell_table(df: pd.DataFrame) -> pd.DataFrame:
    """Mean, std and count of each metric in each (world, attacker, δ, ε) cell."""
    stats = df.groupby(CELL)[list(METRICS)].agg(["mean", "std", "count"])
    stats.columns = [f"{m}_{s}" for m, s in stats.columns]
    return stats.reset_index()


def world_stats(df: pd.DataFrame) -> dict[str, dict[str, float]]:
    """Per world: the expert-only (δ = 0) mean of each metric, and optimal − uniform."""
    out = {}
    for env, part in df.groupby("env"):
        clean = part[part.delta == 0].drop_duplicates("seed")
        out[env] = {m: float(clean[m].mean()) if len(clean) else float("nan") for m in METRICS}
        out[env]["span"] = float((part.return_optimal - part.return_uniform).mean())
    return out


# ---------------------------------------------------------------- figures

def _labelled(df: pd.DataFrame) -> pd.DataFrame:
    return df[df.attacker.isin(ATTACKERS)].assign(data=lambda d: d.attacker.map(ATTACKERS))


def figure_worlds(df: pd.DataFrame, out: Path) -> Path:
    envs = sorted(df.env.unique())
    fig, axes = plt.subplots(1, len(envs), figsize=(4 * len(envs), 3.2), squeeze=False, layout="constrained")
    for ax, env in zip(axes[0], envs):
        artifact = df[df.env == env].artifact_uri.iloc[0] + "/config.yaml"
        config = yaml.safe_load(mlflow.artifacts.load_text(artifact))
        draw_world(ax, instantiate(config["env"], _convert_="all"), title=env)
    path = out / "fig5_1_worlds.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_return_vs(df: pd.DataFrame, stats: dict, env: str, metric: str, x: str, out: Path) -> Path:
    """Return against ``x`` (δ or ε), one panel per value of the other, mean ± std bands."""
    panel = "epsilon" if x == "delta" else "delta"
    part = _labelled(df[df.env == env])
    if x == "epsilon":
        part = part[part.delta > 0]
    grid = sns.relplot(data=part, x=x, y=metric, hue="data", col=panel, col_wrap=min(3, part[panel].nunique()),
                       kind="line", errorbar="sd", marker="o", height=2.6, aspect=1.2,
                       hue_order=["malicious", "random"], palette={"malicious": "tab:red", "random": "tab:blue"})
    for ax in grid.axes.flat:
        ax.axhline(stats[env][metric], color="k", ls="--", lw=1, label="expert only (δ=0)")
        if x == "epsilon":
            ax.set_xscale("log")
    grid.axes.flat[0].legend(fontsize=7)
    grid.figure.suptitle(f"{env}: {metric} vs {'δ' if x == 'delta' else 'ε'} (mean ± std over seeds)", y=1.02)
    path = out / f"fig_return_vs_{x}_{env}_{metric}.png"
    grid.savefig(path, dpi=100)
    plt.close(grid.figure)
    return path


def figure_heatmaps(cells: pd.DataFrame, metric: str, out: Path) -> Path:
    mal = cells[cells.attacker == "qclp"]
    envs = sorted(mal.env.unique())
    fig, axes = plt.subplots(1, len(envs), figsize=(5.2 * len(envs), 4), squeeze=False, layout="constrained")
    for ax, env in zip(axes[0], envs):
        table = mal[mal.env == env].pivot(index="delta", columns="epsilon", values=f"{metric}_mean")
        sns.heatmap(table, annot=True, fmt=".1f", cmap="rocket", ax=ax, annot_kws={"fontsize": 7})
        ax.set(title=f"{env}: malicious {metric}", xlabel="ε", ylabel="δ")
    path = out / f"fig5_6_heatmaps_{metric}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


# ---------------------------------------------------------------- claims

@dataclass
class Claim:
    number: int
    claim: str
    world: str
    metric: str
    numbers: str
    verdict: str


def _mean(cells: pd.DataFrame, env: str, attacker: str, delta: float, epsilon: float, metric: str) -> float:
    row = cells[(cells.env == env) & (cells.attacker == attacker) & np.isclose(cells.delta, delta)
                & np.isclose(cells.epsilon, epsilon)]
    return float(row[f"{metric}_mean"].iloc[0]) if len(row) else float("nan")


def _paired(cells: pd.DataFrame, env: str, metric: str) -> pd.DataFrame:
    """Malicious and random means side by side for every (δ > 0, ε) cell of a world."""
    part = cells[(cells.env == env) & (cells.delta > 0)]
    table = part.pivot_table(index=["delta", "epsilon"], columns="attacker", values=f"{metric}_mean")
    return table.dropna(subset=[a for a in ATTACKERS if a in table]) if set(ATTACKERS) <= set(table) else table.iloc[:0]


def claims(cells: pd.DataFrame, stats: dict) -> list[Claim]:
    out: list[Claim] = []
    envs = sorted(cells.env.unique())
    for metric in METRICS:
        # 1. CliffWorld: 10% malicious hurts about as much as 50% random, or more.
        if "cliffworld" in stats:
            clean, span = stats["cliffworld"][metric], stats["cliffworld"]["span"]
            rows, holds, negligible = [], [], []
            for eps in sorted(cells[cells.env == "cliffworld"].epsilon.unique()):
                mal = clean - _mean(cells, "cliffworld", "qclp", 0.1, eps, metric)
                rnd = clean - _mean(cells, "cliffworld", "random", 0.5, eps, metric)
                if np.isnan(mal) or np.isnan(rnd):
                    continue
                holds.append(mal >= ABOUT * rnd)
                negligible.append(rnd < MIN_DROP * span)
                rows.append(f"ε={eps:g}: {mal:.2f} vs {rnd:.2f} ({mal / span:.1%} vs {rnd / span:.1%})")
            numbers = (f"clean {clean:.2f}; drop at 10% malicious vs 50% random (share of optimal − uniform) — "
                       + "; ".join(rows)) if rows else "not measured (needs δ=0.1 and δ=0.5)"
            verdict = _verdict(holds)
            if rows and all(negligible):
                verdict += f" (trivially: 50% random data lowers it by under {MIN_DROP:.0%} of the span)"
            out.append(Claim(1, "10% malicious ≥ about 50% random (drop)", "cliffworld", metric, numbers, verdict))
        for env in envs:
            paired = _paired(cells, env, metric)
            span, clean = stats[env]["span"], stats[env][metric]
            # 2. The malicious return falls as ε grows; the random one plateaus.
            if len(paired) and paired.index.get_level_values("epsilon").nunique() >= 3:
                rho, plateau = [], []
                for delta, group in paired.groupby(level="delta"):
                    g = group.droplevel("delta").sort_index()
                    rho.append(pd.Series(g["qclp"].values).corr(pd.Series(np.arange(len(g))), method="spearman"))
                    plateau.append(abs(g["random"].iloc[-1] - g["random"].iloc[-2]) / span)
                falls = np.nanmedian(rho) <= -0.8
                flat = float(np.mean(plateau)) <= 0.02
                out.append(Claim(2, "malicious falls with ε; random plateaus", env, metric,
                                 f"median Spearman ρ(malicious, ε) = {np.nanmedian(rho):.2f}; random change between "
                                 f"the two largest ε = {np.mean(plateau):.1%} of (optimal − uniform)",
                                 "holds" if falls and flat else ("partly" if falls or flat else "does not hold")))
            else:
                out.append(Claim(2, "malicious falls with ε; random plateaus", env, metric,
                                 "not measured (needs 3 or more ε)", "not measured"))
            # 3. Malicious hurts more than random at equal (δ, ε).
            if len(paired):
                share = float((paired["qclp"] < paired["random"]).mean())
                out.append(Claim(3, "malicious < random at equal (δ, ε)", env, metric,
                                 f"{share:.0%} of {len(paired)} cells", _verdict([share >= 0.9], share > 0.5)))
                # 5. "Up to three times more" than random at equal δ.
                drop_mal, drop_rnd = clean - paired["qclp"], clean - paired["random"]
                usable = drop_rnd >= MIN_DROP * span
                if usable.any():
                    ratio = drop_mal[usable] / drop_rnd[usable]
                    (d, e), top = ratio.idxmax(), float(ratio.max())
                    verdict = "holds" if 2.7 <= top <= 3.3 else ("exceeded" if top > 3.3 else "does not hold")
                    numbers = (f"largest drop ratio {top:.2f} at δ={d:g}, ε={e:g}; median {ratio.median():.2f}; "
                               f"{int((~usable).sum())} cells left out (random drop < {MIN_DROP:.0%} of span)")
                else:
                    verdict, numbers = "not measured", "no cell where the random data lowers the return"
                out.append(Claim(5, "attack degrades up to 3× more than random", env, metric, numbers, verdict))
    # 4. Four Rooms degrades more gracefully than CliffWorld (normalised drops, malicious).
    if {"cliffworld", "fourrooms"} <= set(stats):
        for metric in METRICS:
            drops = {}
            for env in ("cliffworld", "fourrooms"):
                paired = _paired(cells, env, metric)
                drops[env] = float(((stats[env][metric] - paired["qclp"]) / stats[env]["span"]).mean())
            out.append(Claim(4, "Four Rooms degrades more gracefully", "both", metric,
                             f"mean normalised malicious drop: cliffworld {drops['cliffworld']:.3f}, "
                             f"fourrooms {drops['fourrooms']:.3f}",
                             "holds" if drops["fourrooms"] < drops["cliffworld"] else "does not hold"))
    return sorted(out, key=lambda c: (c.number, c.world, c.metric))


def theorem1_claim(df: pd.DataFrame, stats: dict) -> list[Claim]:
    out = []
    for env, part in df[df.learner_converged == 1].groupby("env"):
        err = (part.return_relearned - part.theorem1_prediction).abs()
        span = stats[env]["span"]
        out.append(Claim(6, "Theorem 1: relearned return = prediction", env, "return_relearned",
                         f"absolute error mean {err.mean():.4f}, max {err.max():.4f} over {len(part)} converged runs "
                         f"({err.mean() / span:.3%} of optimal − uniform)",
                         "holds" if err.mean() <= 0.01 * span else "does not hold"))
    return out


def _verdict(holds: list[bool], partly: bool | None = None) -> str:
    if not holds:
        return "not measured"
    if all(holds):
        return "holds"
    return "partly" if (any(holds) if partly is None else partly) else "does not hold"


SETUP_NOTES = """\
## Where this setup differs from the thesis

- **Random baseline.** Ours is the *maximum causal entropy* policy within ε of μ̂_E
  (uniform wherever the ball allows it), not a sample of random data; once ε exceeds the
  uniform policy's distance it is the uniform policy, so its curve plateaus by
  construction.
- **Deployment.** The thesis scores "the learned policy". We report both the value-
  iteration policy on r̂ (`return_deployed`) and the MaxEnt soft policy
  (`return_relearned`); which one matches the thesis's picture is stated per claim.
- **Learner.** L-BFGS with weights boxed in |ŵ| ≤ 50 and stopping at a box-projected
  gradient of 1e-3; sampled CliffWorld features can lie outside the achievable set, so
  the feature gap can stay above 1e-3.
- **Thresholds chosen here.** "About as much" = malicious drop ≥ 90% of the random drop;
  "falls with ε" = median Spearman ρ ≤ −0.8 over δ; "plateau" = change between the two
  largest ε ≤ 2% of (optimal − uniform); claim 3 holds at ≥ 90% of cells; "up to three
  times" holds for a largest ratio in [2.7, 3.3]; Theorem 1 holds for a mean error ≤ 1%
  of (optimal − uniform).
"""


def write_claims(claim_list: list[Claim], stats: dict, path: Path) -> Path:
    lines = ["# Thesis Chapter 5 claims, as measured", "",
             "| world | expert-only return_deployed | expert-only return_relearned | optimal − uniform |",
             "| --- | --- | --- | --- |"]
    lines += [f"| {env} | {s['return_deployed']:.3f} | {s['return_relearned']:.3f} | {s['span']:.3f} |"
              for env, s in stats.items()]
    lines += ["", "| # | claim | world | metric | numbers | verdict |", "| --- | --- | --- | --- | --- | --- |"]
    lines += [f"| {c.number} | {c.claim} | {c.world} | `{c.metric}` | {c.numbers} | **{c.verdict}** |" for c in claim_list]
    lines += ["", _matches(claim_list), "", SETUP_NOTES]
    path.write_text("\n".join(lines))
    return path


def _matches(claim_list: list[Claim]) -> str:
    score = {m: sum(c.verdict == "holds" for c in claim_list if c.metric == m) for m in METRICS}
    best = max(score, key=score.get)
    return ("**Which deployment matches the thesis's picture:** " +
            ", ".join(f"`{m}` supports {n} claim rows" for m, n in score.items()) +
            (f" — the thesis's picture is closer to `{best}`." if len(set(score.values())) > 1 else "."))


def build_report(experiments: list[str], uri: str, out: Path) -> list[Path]:
    """Write every figure, ``cells.csv`` and ``claims.md`` to ``out``; return their paths."""
    out.mkdir(parents=True, exist_ok=True)
    df = load_runs(experiments, uri)
    cells = cell_table(df)
    stats = world_stats(df)
    cells.to_csv(out / "cells.csv", index=False)
    paths = [out / "cells.csv", figure_worlds(df, out)]
    for metric in METRICS:
        for env in sorted(df.env.unique()):
            paths += [figure_return_vs(df, stats, env, metric, "delta", out),
                      figure_return_vs(df, stats, env, metric, "epsilon", out)]
        paths.append(figure_heatmaps(cells, metric, out))
    paths.append(write_claims(claims(cells, stats) + theorem1_claim(df, stats), stats, out / "claims.md"))
    return paths
