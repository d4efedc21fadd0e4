"""The thesis study (Chapter 5): sweep figures and the claims report, for runs of one
learner, defence and deployment (``+experiment=thesis_<world>``, or any plain sweep).

Written to ``out``, for each of the two deployments (``return_deployed``: value iteration
on r̂; ``return_relearned``: the learner's own policy):

* ``fig5_1_worlds.png`` — the world maps;
* ``fig_return_vs_delta_<env>_<metric>.png`` — thesis Figs 5.2 / 5.4: return against δ,
  one panel per ε, malicious and random curves (mean ± std over seeds) and the
  expert-only (δ = 0) reference;
* ``fig_return_vs_epsilon_<env>_<metric>.png`` — Figs 5.3 / 5.5: return against ε, one
  panel per δ;
* ``fig5_6_heatmaps_<metric>.png`` — δ×ε heatmaps of the malicious return, worlds side by side;
* ``cells.csv`` — mean, std and count of every (world, attacker, δ, ε) cell;
* ``paired.csv`` — per (world, metric, δ > 0, ε): random − malicious paired over seeds,
  mean and 95% interval;
* ``claims.md`` — each Chapter 5 claim, the numbers that test it, and whether it holds.

Open grids of several sizes get the scale study's figure and claim besides
(:mod:`advirl.report.studies.scale`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns
from hydra.utils import instantiate

from advirl.plots import draw_world
from advirl.report.runs import load_config
from advirl.report.stats import (
    ABOUT,
    ATTACKERS,
    METRICS,
    MIN_DROP,
    PALETTE,
    Claim,
    LeftOut,
    Study,
    by_seed,
    fmt_interval,
    interval,
    normalised_drops,
    require,
    unless_left_out,
    verdict_of,
    world_stats,
)

CELL = ["env", "attacker", "delta", "epsilon"]
#: What another study adds to this report: ``(runs, world stats, out, left out) → (figure paths, claims)``.
Extension = Callable[[pd.DataFrame, dict, Path, list[str]], tuple[list[Path], list[Claim]]]


def cell_stats(df: pd.DataFrame) -> pd.DataFrame:
    """Mean, std and count of each metric in each (world, attacker, δ, ε) cell."""
    stats = df.groupby(CELL)[list(METRICS)].agg(["mean", "std", "count"])
    stats.columns = [f"{m}_{s}" for m, s in stats.columns]
    return stats.reset_index()


def _labelled(df: pd.DataFrame) -> pd.DataFrame:
    return df[df.attacker.isin(ATTACKERS)].assign(data=lambda d: d.attacker.map(ATTACKERS))


def figure_worlds(df: pd.DataFrame, out: Path) -> Path:
    envs = sorted(df.env.unique())
    fig, axes = plt.subplots(1, len(envs), figsize=(4 * len(envs), 3.2), squeeze=False, layout="constrained")
    for ax, env in zip(axes[0], envs, strict=True):
        config = load_config(df[df.env == env].artifact_uri.iloc[0])
        grid = instantiate(config["env"], _convert_="all").grid
        if grid is not None:
            draw_world(ax, grid, title=env)
    path = out / "fig5_1_worlds.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def figure_return_vs(df: pd.DataFrame, stats: dict, env: str, metric: str, x: str, out: Path) -> Path:
    """Return against ``x`` (δ or ε), one panel per value of the other, mean ± std bands.

    Drawn with matplotlib from the per-cell mean and std (``seaborn.relplot`` of the same
    was most of an end-of-sweep report's time)."""
    panel = "epsilon" if x == "delta" else "delta"
    part = _labelled(df[df.env == env])
    if part.empty:
        raise LeftOut(f"needs runs of attacker={' or attacker='.join(ATTACKERS)} (its malicious and random curves)")
    if x == "epsilon":
        part = part[part.delta > 0]
        if part.empty:
            raise LeftOut("needs runs at δ > 0 (a return against ε of clean data alone is flat)")
    cells = part.groupby([panel, "data", x])[metric].agg(["mean", "std"]).reset_index()
    panels = sorted(cells[panel].unique())
    cols = min(3, len(panels))
    rows = -(-len(panels) // cols)
    # Fixed margins: a layout engine (constrained or tight) doubles the drawing time.
    height = 2.6 * rows + 0.8
    fig, axes = plt.subplots(rows, cols, figsize=(3.1 * cols, height), sharex=True, sharey=True, squeeze=False)
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.45 / height, top=1 - 0.6 / height, wspace=0.08, hspace=0.3)
    for ax in axes.flat[len(panels) :]:
        ax.set_visible(False)
    for ax, value in zip(axes.flat, panels, strict=False):
        for data, colour in PALETTE.items():
            line = cells[(cells[panel] == value) & (cells.data == data)]
            if line.empty:
                continue
            ax.plot(line[x], line["mean"], marker="o", color=colour, label=data)
            spread = line["std"].fillna(0.0)
            ax.fill_between(line[x], line["mean"] - spread, line["mean"] + spread, color=colour, alpha=0.2, lw=0)
        if not np.isnan(stats[env][metric]):  # without δ = 0 runs, no expert-only reference
            ax.axhline(stats[env][metric], color="k", ls="--", lw=1, label="expert only (δ=0)")
        # A set title height spares matplotlib placing each title clear of the tick labels.
        ax.set_title(f"{panel} = {value:g}", fontsize=9, y=1.0)
        if x == "epsilon":  # the grid's own ε as the ticks: readable, and cheaper than log ticks
            ax.set_xscale("log")
            ticks = sorted(cells[x].unique())
            ax.set_xticks(ticks, labels=[f"{v:g}" for v in ticks])
            ax.minorticks_off()
    for ax in axes[-1]:
        ax.set_xlabel(x)
    for ax in axes[:, 0]:
        ax.set_ylabel(metric)
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(f"{env}: {metric} vs {'δ' if x == 'delta' else 'ε'} (mean ± std over seeds)")
    path = out / f"fig_return_vs_{x}_{env}_{metric}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def figure_heatmaps(cells: pd.DataFrame, metric: str, out: Path) -> Path:
    mal = require(cells, "the heatmaps are the malicious return", attacker="qclp")
    envs = sorted(mal.env.unique())
    fig, axes = plt.subplots(1, len(envs), figsize=(5.2 * len(envs), 4), squeeze=False, layout="constrained")
    for ax, env in zip(axes[0], envs, strict=True):
        table = mal[mal.env == env].pivot(index="delta", columns="epsilon", values=f"{metric}_mean")
        sns.heatmap(table, annot=True, fmt=".1f", cmap="rocket", ax=ax, annot_kws={"fontsize": 7})
        ax.set(title=f"{env}: malicious {metric}", xlabel="ε", ylabel="δ")
    path = out / f"fig5_6_heatmaps_{metric}.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _mean(cells: pd.DataFrame, env: str, attacker: str, delta: float, epsilon: float, metric: str) -> float:
    row = cells[
        (cells.env == env)
        & (cells.attacker == attacker)
        & np.isclose(cells.delta, delta)
        & np.isclose(cells.epsilon, epsilon)
    ]
    return float(row[f"{metric}_mean"].iloc[0]) if len(row) else float("nan")


def _paired(cells: pd.DataFrame, env: str, metric: str) -> pd.DataFrame:
    """Malicious and random means side by side for every (δ > 0, ε) cell of a world."""
    part = cells[(cells.env == env) & (cells.delta > 0)]
    table = part.pivot_table(index=["delta", "epsilon"], columns="attacker", values=f"{metric}_mean")
    return table.dropna(subset=[a for a in ATTACKERS if a in table]) if set(ATTACKERS) <= set(table) else table.iloc[:0]


def paired_table(df: pd.DataFrame) -> pd.DataFrame:
    """For every (world, metric, δ > 0, ε): the paired difference random − malicious over
    seeds (positive: the malicious data hurts more), its mean, 95% interval and count."""
    rows = []
    for metric in METRICS:
        table = by_seed(df, metric)
        if not set(ATTACKERS) <= set(table):
            continue
        for (env, delta, epsilon), part in table.groupby(level=["env", "delta", "epsilon"]):
            if delta == 0:
                continue
            mean, low, high, n = interval(part["random"] - part["qclp"])
            rows.append(
                dict(
                    env=env,
                    metric=metric,
                    delta=delta,
                    epsilon=epsilon,
                    random_minus_malicious=mean,
                    low=low,
                    high=high,
                    seeds=n,
                )
            )
    return pd.DataFrame(
        rows, columns=["env", "metric", "delta", "epsilon", "random_minus_malicious", "low", "high", "seeds"]
    )


def claims(df: pd.DataFrame, cells: pd.DataFrame, world: dict) -> list[Claim]:
    out: list[Claim] = []
    envs = sorted(cells.env.unique())
    paired_cells = paired_table(df)
    for metric in METRICS:
        seeds = by_seed(df, metric)
        # 1. CliffWorld: 10% malicious hurts about as much as 50% random, or more.
        if "cliffworld" in world:
            clean, span = world["cliffworld"][metric], world["cliffworld"]["span"]
            rows, holds, negligible = [], [], []
            for eps in sorted(cells[cells.env == "cliffworld"].epsilon.unique()):
                mal = clean - _mean(cells, "cliffworld", "qclp", 0.1, eps, metric)
                rnd = clean - _mean(cells, "cliffworld", "random", 0.5, eps, metric)
                if np.isnan(mal) or np.isnan(rnd):
                    continue
                # Per seed: (clean − malicious at δ=0.1) − (clean − random at δ=0.5).
                mal_seed = seeds.xs(("cliffworld", 0.1, eps), level=["env", "delta", "epsilon"])
                rnd_seed = seeds.xs(("cliffworld", 0.5, eps), level=["env", "delta", "epsilon"])
                diff = interval(rnd_seed["random"] - mal_seed["qclp"])
                holds.append(mal >= ABOUT * rnd)
                negligible.append(rnd < MIN_DROP * span)
                rows.append(
                    f"ε={eps:g}: {mal:.2f} vs {rnd:.2f} ({mal / span:.1%} vs {rnd / span:.1%}; "
                    f"paired difference {fmt_interval(diff)})"
                )
            numbers = (
                (
                    f"clean {clean:.2f}; drop at 10% malicious vs 50% random (share of optimal − uniform; "
                    "malicious − random drop per seed, mean [95% interval]) — " + "; ".join(rows)
                )
                if rows
                else "not measured (needs δ=0.1 and δ=0.5)"
            )
            verdict = verdict_of(holds)
            if rows and all(negligible):
                verdict += f" (trivially: 50% random data lowers it by under {MIN_DROP:.0%} of the span)"
            out.append(Claim(1, "10% malicious ≥ about 50% random (drop)", "cliffworld", metric, numbers, verdict))
        for env in envs:
            paired = _paired(cells, env, metric)
            span, clean = world[env]["span"], world[env][metric]
            # 2. The malicious return falls as ε grows; the random one plateaus.
            if len(paired) and paired.index.get_level_values("epsilon").nunique() >= 3:
                rho, plateau = [], []
                for _, group in paired.groupby(level="delta"):
                    g = group.droplevel("delta").sort_index()
                    rho.append(pd.Series(g["qclp"].values).corr(pd.Series(np.arange(len(g))), method="spearman"))
                    plateau.append(abs(g["random"].iloc[-1] - g["random"].iloc[-2]) / span)
                falls = np.nanmedian(rho) <= -0.8
                flat = float(np.mean(plateau)) <= 0.02
                out.append(
                    Claim(
                        2,
                        "malicious falls with ε; random plateaus",
                        env,
                        metric,
                        f"median Spearman ρ(malicious, ε) = {np.nanmedian(rho):.2f}; random change between "
                        f"the two largest ε = {np.mean(plateau):.1%} of (optimal − uniform)",
                        "holds" if falls and flat else ("partly" if falls or flat else "does not hold"),
                    )
                )
            else:
                out.append(
                    Claim(
                        2,
                        "malicious falls with ε; random plateaus",
                        env,
                        metric,
                        "not measured (needs 3 or more ε)",
                        "not measured",
                    )
                )
            # 3. Malicious hurts more than random at equal (δ, ε): paired over seeds, per cell.
            cells3 = paired_cells[(paired_cells.env == env) & (paired_cells.metric == metric)]
            if len(cells3):
                above = float((cells3.low > 0).mean())
                below = float((cells3.high < 0).mean())
                means = float((cells3.random_minus_malicious > 0).mean())
                out.append(
                    Claim(
                        3,
                        "malicious < random at equal (δ, ε)",
                        env,
                        metric,
                        f"paired over seeds, random − malicious: 95% interval above zero in {above:.0%} "
                        f"of {len(cells3)} cells, below zero in {below:.0%}, mean above zero in "
                        f"{means:.0%} (median {cells3.seeds.median():.0f} seeds a cell)",
                        verdict_of([above >= 0.9], above > 0.5),
                    )
                )
                # 5. "Up to three times more" than random at equal δ.
                drop_mal, drop_rnd = clean - paired["qclp"], clean - paired["random"]
                usable = drop_rnd >= MIN_DROP * span
                if usable.any():
                    ratio = drop_mal[usable] / drop_rnd[usable]
                    (d, e), top = ratio.idxmax(), float(ratio.max())
                    verdict = "holds" if 2.7 <= top <= 3.3 else ("exceeded" if top > 3.3 else "does not hold")
                    numbers = (
                        f"largest drop ratio {top:.2f} at δ={d:g}, ε={e:g}; median {ratio.median():.2f}; "
                        f"{int((~usable).sum())} cells left out (random drop < {MIN_DROP:.0%} of span)"
                    )
                else:
                    verdict, numbers = "not measured", "no cell where the random data lowers the return"
                out.append(Claim(5, "attack degrades up to 3× more than random", env, metric, numbers, verdict))
    # 4. Four Rooms degrades more gracefully than CliffWorld (normalised malicious drops).
    if {"cliffworld", "fourrooms"} <= set(world):
        both = ("cliffworld", "fourrooms")
        measured = all(
            ((df.env == env) & (df.delta == 0)).any()
            and ((df.env == env) & (df.delta > 0) & (df.attacker == "qclp")).any()
            for env in both
        )
        for metric in METRICS:
            claim = "Four Rooms degrades more gracefully"
            if not measured:
                numbers = "not measured (needs δ = 0 runs and attacker=qclp runs at δ > 0 in both worlds)"
                out.append(Claim(4, claim, "both", metric, numbers, "not measured"))
                continue
            normalised = normalised_drops(df, world, metric)
            drops = {
                env: interval(normalised.xs(env, level="env")["qclp"].groupby(level="seed").mean()) for env in both
            }
            out.append(
                Claim(
                    4,
                    claim,
                    "both",
                    metric,
                    "mean normalised malicious drop over (δ > 0, ε) cells, mean [95% interval over "
                    f"seeds]: cliffworld {fmt_interval(drops['cliffworld'], 3)}, "
                    f"fourrooms {fmt_interval(drops['fourrooms'], 3)}",
                    "holds" if drops["fourrooms"][0] < drops["cliffworld"][0] else "does not hold",
                )
            )
    return sorted(out, key=lambda c: (c.number, c.world, c.metric))


def theorem1_claim(df: pd.DataFrame, world: dict) -> list[Claim]:
    out: list[Claim] = []
    if not {"learner_converged", "theorem1_prediction"} <= set(df):  # a learner that predicts nothing
        return out
    for env, part in df[(df.learner_converged == 1) & df.theorem1_prediction.notna()].groupby("env"):
        err = (part.return_relearned - part.theorem1_prediction).abs()
        span = world[env]["span"]
        out.append(
            Claim(
                6,
                "Theorem 1: relearned return = prediction",
                env,
                "return_relearned",
                f"absolute error mean {err.mean():.4f}, max {err.max():.4f} over {len(part)} converged runs "
                f"({err.mean() / span:.3%} of optimal − uniform)",
                "holds" if err.mean() <= 0.01 * span else "does not hold",
            )
        )
    return out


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
- **Cells are paired by seed.** Cells that share a seed share the expert data, the
  adversary's sampling stream and the mixing subsets (common random numbers). Claims 1
  and 3 therefore compare attackers seed by seed: each gives the mean paired difference
  over seeds with its 95% Student-t interval, and claim 3 counts the cells whose interval
  lies above zero (`paired.csv` lists every cell). The cells are not independent
  confirmations of one another: they reuse the same seeds.
- **One setting per report.** The report refuses runs that differ in anything but δ, ε
  and the seed within a (world, attacker), or that come from more than one code
  version; it names what differs.
- **Thresholds chosen here.** "About as much" = malicious drop ≥ 90% of the random drop;
  "falls with ε" = median Spearman ρ ≤ −0.8 over δ; "plateau" = change between the two
  largest ε ≤ 2% of (optimal − uniform); claim 3 holds when the paired interval lies
  above zero in ≥ 90% of cells (partly: in more than half); "up to three
  times" holds for a largest ratio in [2.7, 3.3]; Theorem 1 holds for a mean error ≤ 1%
  of (optimal − uniform).
"""


def write_claims(claim_list: list[Claim], stats: dict, path: Path) -> Path:
    lines = [
        "# Thesis Chapter 5 claims, as measured",
        "",
        "| world | expert-only return_deployed | expert-only return_relearned | optimal − uniform |",
        "| --- | --- | --- | --- |",
    ]
    lines += [
        f"| {env} | {s['return_deployed']:.3f} | {s['return_relearned']:.3f} | {s['span']:.3f} |"
        for env, s in stats.items()
    ]
    lines += ["", "| # | claim | world | metric | numbers | verdict |", "| --- | --- | --- | --- | --- | --- |"]
    lines += [
        f"| {c.number} | {c.claim} | {c.world} | `{c.metric}` | {c.numbers} | **{c.verdict}** |" for c in claim_list
    ]
    lines += ["", _matches(claim_list), "", SETUP_NOTES]
    path.write_text("\n".join(lines))
    return path


def _matches(claim_list: list[Claim]) -> str:
    score = {m: sum(c.verdict == "holds" for c in claim_list if c.metric == m) for m in METRICS}
    best = max(score, key=lambda m: score[m])
    return (
        "**Which deployment matches the thesis's picture:** "
        + ", ".join(f"`{m}` supports {n} claim rows" for m, n in score.items())
        + (f" — the thesis's picture is closer to `{best}`." if len(set(score.values())) > 1 else ".")
    )


def write(df: pd.DataFrame, out: Path, left_out: list[str], extension: Extension | None = None) -> list[Path]:
    """Write every figure, ``cells.csv``, ``paired.csv`` and ``claims.md`` to ``out``; return
    their paths; a figure the runs cannot give is left out, one line in ``left_out``.
    ``extension`` adds its figures and claim rows (the scale study's)."""
    cells = cell_stats(df)
    world = world_stats(df)
    cells.to_csv(out / "cells.csv", index=False)
    paired_table(df).to_csv(out / "paired.csv", index=False)
    figures: list[tuple[str, Callable[[], Path]]] = [("the world maps", lambda: figure_worlds(df, out))]
    for metric in METRICS:
        for env in sorted(df.env.unique()):
            for x in ("delta", "epsilon"):
                figure = functools.partial(figure_return_vs, df, world, env, metric, x, out)
                figures.append((f"fig_return_vs_{x}_{env}_{metric}", figure))
        figures.append((f"fig5_6_heatmaps_{metric}", functools.partial(figure_heatmaps, cells, metric, out)))
    paths = [out / "cells.csv", out / "paired.csv"]
    paths += [path for what, figure in figures if (path := unless_left_out(left_out, what, figure)) is not None]
    claim_list = claims(df, cells, world) + theorem1_claim(df, world)
    if extension is not None:
        more_figures, more = extension(df, world, out, left_out)
        paths += more_figures
        claim_list += more
    paths.append(write_claims(claim_list, world, out / "claims.md"))
    return paths


#: The fallback: any runs no other study claims.
STUDY = Study(name="thesis", order=100, applies=lambda df: True, write=write)
