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
* ``paired.csv`` — per (world, metric, δ > 0, ε): random − malicious paired over seeds,
  mean and 95% interval;
* ``claims.md`` — each Chapter 5 claim, the numbers that test it, and whether it holds;
* ``fig_scale.png`` — for open grids of several sizes (``+experiment=scale_grid``), the
  normalised drop against δ per size, with claim 7 in ``claims.md``
  (:mod:`advirl.report_scale`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import matplotlib

os.environ.setdefault("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR", "false")  # no bar per downloaded config

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import mlflow
import numpy as np
import pandas as pd
import seaborn as sns
import yaml
from hydra.utils import instantiate
from scipy.stats import t as student_t

from advirl.plots import draw_world
from advirl.run_store import search_finished
from advirl.tracking import UNHASHED_KEYS

METRICS = ("return_deployed", "return_relearned")
ATTACKERS = {"qclp": "malicious", "random": "random"}
CELL = ["env", "attacker", "delta", "epsilon"]
#: "About as much": the malicious drop is at least this fraction of the random one.
ABOUT = 0.9
#: Random-baseline drops below this fraction of (optimal − uniform) are too small for a ratio.
MIN_DROP = 0.01


#: Params that may vary inside one report: the cell coordinates and the seed (and the
#: black-box adversary's knowledge, whose runs get their own report).
CELL_PARAMS = (
    "params.delta",
    "params.epsilon",
    "params.seed",
    "params.attacker.knowledge",
    "params.attacker.n_observed",
)
#: Param prefixes that cannot change a point's numbers (see ``advirl.tracking.UNHASHED_KEYS``).
UNHASHED_PREFIXES = tuple(f"params.{key}" for key in UNHASHED_KEYS)


class MixedRunsError(ValueError):
    """The runs differ in a setting the report does not group by."""


def load_runs(experiments: list[str], uri: str | list[str]) -> pd.DataFrame:
    """One row per point (the latest FINISHED run of each), with the columns the report uses.

    ``uri`` is a tracking store, or several: each is searched for the experiments it holds.

    A report averages over seeds within (world, attacker, δ, ε) cells, so it refuses runs
    that differ in anything else, such as ``attacker.norm``, ``n_demos``, the horizon or
    the code that produced them, and names what differs.

    Raises:
        MixedRunsError: the runs differ in a param other than δ, ε, the seed and the
            attacker's own settings, or come from more than one code version.
    """
    frames = []
    for store in [uri] if isinstance(uri, str) else uri:
        found = search_finished(store, experiments)  # SQLite: plain queries
        if found is not None:
            frames.append(found)
            continue
        mlflow.set_tracking_uri(store)
        held = [e for e in experiments if mlflow.get_experiment_by_name(e) is not None]
        if held:
            frames.append(mlflow.search_runs(experiment_names=held, filter_string="attributes.status = 'FINISHED'"))
    raw = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    if raw.empty:
        raise ValueError(f"no FINISHED runs in experiments {experiments} at {uri}")
    if "tags.advirl.sweep" in raw:
        raw = raw[raw["tags.advirl.sweep"] != "true"]
    identity = [c for c in raw.columns if c.startswith("params.") and not c.startswith(UNHASHED_PREFIXES)]
    # A point run again (after a code change, or with skip_finished=false) counts once: its latest run.
    raw = raw.sort_values("start_time").drop_duplicates(identity, keep="last")
    _refuse_mixed(raw, identity)
    df = pd.DataFrame(
        {
            "run_id": raw["run_id"],
            "env": raw["tags.env"],
            "attacker": raw["tags.attacker"],
            "defence": raw["tags.defence"].fillna("none") if "tags.defence" in raw else "none",
            "learner": raw["tags.learner"].fillna("maxent") if "tags.learner" in raw else "maxent",
            "deploy": raw["params.evaluator.deploy"].fillna("greedy") if "params.evaluator.deploy" in raw else "greedy",
            "delta": raw["params.delta"].astype(float),
            "epsilon": raw["params.epsilon"].astype(float),
            "seed": raw["params.seed"].astype(int),
            "knowledge": raw.get("params.attacker.knowledge", pd.Series("white", index=raw.index)).fillna("white"),
            "artifact_uri": raw["artifact_uri"],
        }
    )
    for column in raw.columns:
        if column.startswith("metrics."):
            df[column.removeprefix("metrics.")] = raw[column].astype(float)
    # The setting, not the metric of the same name (which a white box does not log).
    observed = pd.to_numeric(raw.get("params.attacker.n_observed", pd.Series(np.nan, index=raw.index)), errors="coerce")
    demos = pd.to_numeric(raw.get("params.n_demos", pd.Series(np.nan, index=raw.index)), errors="coerce")
    df["n_observed"] = observed.fillna(demos)  # null: the adversary observes n_demos
    return df.reset_index(drop=True)


def _refuse_mixed(raw: pd.DataFrame, identity: list[str]) -> None:
    """Within each (world, attacker, defence, learner, deployment), only δ, ε and the seed may
    vary; one code version overall."""
    varying: dict[str, set[str]] = {}
    keys = ["tags.env", "tags.attacker"] + [
        column for column in ("tags.defence", "tags.learner", "params.evaluator.deploy") if column in raw
    ]
    for _, part in raw.groupby(keys, dropna=False):
        for column in identity:
            if column not in CELL_PARAMS and part[column].nunique(dropna=False) > 1:
                values = sorted(map(str, part[column].unique()))
                varying.setdefault(column.removeprefix("params."), set()).update(values)
    if varying:
        listed = "; ".join(f"{k} takes {sorted(v)}" for k, v in sorted(varying.items()))
        raise MixedRunsError(
            f"the runs differ in more than δ, ε and the seed ({listed}); a report would average "
            "them together: report each setting from its own tracking.experiment"
        )
    if "tags.code_fingerprint" in raw and raw["tags.code_fingerprint"].nunique(dropna=False) > 1:
        counts = raw["tags.code_fingerprint"].fillna("none").value_counts().to_dict()
        raise MixedRunsError(
            f"the latest runs of the points come from {len(counts)} code versions "
            f"(code_fingerprint: runs {counts}); re-run the sweep with this code, or report "
            "from an experiment made by one version"
        )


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
    for ax, env in zip(axes[0], envs, strict=True):
        artifact = df[df.env == env].artifact_uri.iloc[0] + "/config.yaml"
        config = yaml.safe_load(mlflow.artifacts.load_text(artifact))
        grid = instantiate(config["env"], _convert_="all").grid
        if grid is not None:
            draw_world(ax, grid, title=env)
    path = out / "fig5_1_worlds.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


#: Line colour of each kind of data in the figures.
PALETTE = {"malicious": "tab:red", "random": "tab:blue"}


def figure_return_vs(df: pd.DataFrame, stats: dict, env: str, metric: str, x: str, out: Path) -> Path:
    """Return against ``x`` (δ or ε), one panel per value of the other, mean ± std bands.

    Drawn with matplotlib from the per-cell mean and std (``seaborn.relplot`` of the same
    took ~3.5 s a figure, most of an end-of-sweep report)."""
    panel = "epsilon" if x == "delta" else "delta"
    part = _labelled(df[df.env == env])
    if x == "epsilon":
        part = part[part.delta > 0]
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
    mal = cells[cells.attacker == "qclp"]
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


#: Confidence level of every interval in the report.
LEVEL = 0.95


def interval(values: pd.Series | np.ndarray) -> tuple[float, float, float, int]:
    """Mean of per-seed values with its two-sided Student-t interval at :data:`LEVEL`:
    ``(mean, low, high, n)``; the interval is NaN below two seeds."""
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    n = len(v)
    if n == 0:
        return float("nan"), float("nan"), float("nan"), 0
    mean = float(v.mean())
    if n < 2:
        return mean, float("nan"), float("nan"), n
    half = float(student_t.ppf(0.5 + LEVEL / 2, n - 1) * v.std(ddof=1) / np.sqrt(n))
    return mean, mean - half, mean + half, n


def _fmt(iv: tuple[float, float, float, int], digits: int = 2) -> str:
    """``mean [low, high]`` of an :func:`interval`."""
    mean, low, high, _ = iv
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def by_seed(df: pd.DataFrame, metric: str) -> pd.DataFrame:
    """``metric`` per (world, δ, ε, seed), one column per attacker, plus ``clean``: the
    seed's δ = 0 value. Cells that share a seed share the expert data, the adversary's
    sampling stream and the mixing subsets (common random numbers), so comparisons
    between them are paired by seed."""
    table = df.pivot_table(index=["env", "delta", "epsilon", "seed"], columns="attacker", values=metric)
    clean = df[df.delta == 0].groupby(["env", "seed"])[metric].mean().rename("clean")
    return table.join(clean, on=["env", "seed"])


def normalised_drops(df: pd.DataFrame, world: dict, metric: str) -> pd.DataFrame:
    """:func:`by_seed` at δ > 0 as drops on one scale per world: per (world, δ, ε, seed),
    one column per attacker, ``(clean(seed) − metric) / (optimal − uniform)``."""
    seeds = by_seed(df, metric)
    seeds = seeds[seeds.index.get_level_values("delta") > 0]
    span = seeds.index.get_level_values("env").map({env: stats["span"] for env, stats in world.items()})
    return seeds.drop(columns="clean").rsub(seeds["clean"], axis=0).div(np.asarray(span, dtype=float), axis=0)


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
                    f"paired difference {_fmt(diff)})"
                )
            numbers = (
                (
                    f"clean {clean:.2f}; drop at 10% malicious vs 50% random (share of optimal − uniform; "
                    "malicious − random drop per seed, mean [95% interval]) — " + "; ".join(rows)
                )
                if rows
                else "not measured (needs δ=0.1 and δ=0.5)"
            )
            verdict = _verdict(holds)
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
                        _verdict([above >= 0.9], above > 0.5),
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
        for metric in METRICS:
            normalised = normalised_drops(df, world, metric)
            drops = {}
            for env in ("cliffworld", "fourrooms"):
                drops[env] = interval(normalised.xs(env, level="env")["qclp"].groupby(level="seed").mean())
            out.append(
                Claim(
                    4,
                    "Four Rooms degrades more gracefully",
                    "both",
                    metric,
                    "mean normalised malicious drop over (δ > 0, ε) cells, mean [95% interval over "
                    f"seeds]: cliffworld {_fmt(drops['cliffworld'], 3)}, "
                    f"fourrooms {_fmt(drops['fourrooms'], 3)}",
                    "holds" if drops["fourrooms"][0] < drops["cliffworld"][0] else "does not hold",
                )
            )
    return sorted(out, key=lambda c: (c.number, c.world, c.metric))


def theorem1_claim(df: pd.DataFrame, world: dict) -> list[Claim]:
    out = []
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


def build_report(experiments: list[str], uri: str | list[str], out: Path) -> list[Path]:
    """Write every figure, ``cells.csv``, ``paired.csv`` and ``claims.md`` to ``out``; return their paths.

    Runs of more than one defence get the defence report instead
    (:func:`advirl.report_defences.defence_report`), runs of more than one adversary's
    knowledge the black-box report (:func:`advirl.report_blackbox.blackbox_report`), runs of
    more than one learner the transfer report (:func:`advirl.report_transfer.transfer_report`),
    runs of the learner-aware attacker its study's report
    (:func:`advirl.report_learner_aware.learner_aware_report`); runs of open grids of
    several sizes also get the scale study's figure and claim (:mod:`advirl.report_scale`)."""
    from advirl.report_scale import figure_scale, grid_sizes, scale_claims  # it imports this module

    out.mkdir(parents=True, exist_ok=True)
    df = load_runs(experiments, uri)
    if "learner_aware" in set(df.attacker) and df.defence.nunique() == 1 and df.learner.nunique() == 1:
        from advirl.report_learner_aware import learner_aware_report

        return learner_aware_report(df, out)  # it reports each deployment apart
    if df.deploy.nunique() > 1:
        raise MixedRunsError(
            f"the runs use more than one evaluator.deploy ({sorted(df.deploy.unique())}); report each "
            "deployment from its own tracking.experiment"
        )
    if df.defence.nunique() > 1:
        from advirl.report_defences import defence_report

        return defence_report(df, out)
    if df.knowledge.nunique() > 1 or df.n_observed.nunique() > 1:
        from advirl.report_blackbox import blackbox_report

        return blackbox_report(df, out)
    if df.learner.nunique() > 1:
        from advirl.report_transfer import transfer_report

        return transfer_report(df, out)
    cells = cell_table(df)
    world = world_stats(df)
    cells.to_csv(out / "cells.csv", index=False)
    paired_table(df).to_csv(out / "paired.csv", index=False)
    paths = [out / "cells.csv", out / "paired.csv", figure_worlds(df, out)]
    for metric in METRICS:
        for env in sorted(df.env.unique()):
            paths += [
                figure_return_vs(df, world, env, metric, "delta", out),
                figure_return_vs(df, world, env, metric, "epsilon", out),
            ]
        paths.append(figure_heatmaps(cells, metric, out))
    claim_list = claims(df, cells, world) + theorem1_claim(df, world)
    if grid_sizes(df):
        paths.append(figure_scale(df, world, out))
        claim_list += scale_claims(df, world)
    paths.append(write_claims(claim_list, world, out / "claims.md"))
    return paths
