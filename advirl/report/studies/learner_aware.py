"""The learner-aware study's report, built from the runs of ``+experiment=learner_aware_<world>``.

Every comparison is paired by seed: a seed's points share the expert data, the adversary's
sampling stream and the mixing subsets, whatever the attacker. A point's *drop* is its
seed's clean return (δ = 0, the same deployment) minus its own. Per world, deployment
(``evaluator.deploy``: the rule the learner-aware attack aims at) and metric:

* **the objective**, before sampling: the learner-aware attack's ``F`` (the deployed return
  of the learner fitted to the expected mixture) against the QCLP's, at every point;
* **after sampling**: in each (δ > 0, ε) cell, the paired difference of the returns,
  learner-aware − QCLP; a cell counts for "learner-aware hurts more" when the Student-t
  95% interval lies below 0, and for "the QCLP hurts more" when it lies above;
* **the headline under deployment**: per ε, the drop at δ = 0.1 under the learner-aware
  attack (and under the QCLP) against the drop at δ = 0.5 under the random baseline, by
  the transfer report's rule (:func:`advirl.report.stats.headline`);
* **the cost**: the seconds an attack took, learner-aware against the QCLP, on the same data.

Written to ``out``: ``learner_aware.csv`` (every cell's mean drop with its interval),
``learner_aware.md`` and ``fig_learner_aware_<deploy>_<metric>.png`` (return against δ, one
row per world and one panel per ε, one line per attacker).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from advirl.report.stats import (
    METRICS,
    Study,
    drop_table,
    fmt_interval,
    headline,
    interval,
    nonempty,
    paired_intervals,
    per_group,
    require,
    unless_left_out,
)

ATTACKERS = {"learner_aware": "learner-aware", "qclp": "QCLP", "random": "random"}
COLOURS = {"learner_aware": "tab:purple", "qclp": "tab:red", "random": "tab:blue"}
#: The headlines: (attacker, δ) of the poisoned cell, against 50% random data.
HEADLINES = {"learner_aware": (("learner_aware", 0.1), ("random", 0.5)), "qclp": (("qclp", 0.1), ("random", 0.5))}
#: ``F(learner-aware) ≤ F(QCLP)`` is checked to this absolute tolerance (the two are exact returns).
OBJECTIVE_ATOL = 1e-9


def objective_lines(df: pd.DataFrame) -> list[str]:
    """``F(learner-aware)`` against ``F(QCLP)`` at the expected mixture, per world and deployment."""
    found = df[(df.attacker == "learner_aware") & (df.delta > 0)]
    lines = [
        "| world | deploy | points | F(learner-aware) ≤ F(QCLP) | strictly lower | mean F(QCLP) − F(learner-aware) |",
        "|---|---|---|---|---|---|",
    ]
    for (env, deploy), part in found.groupby(["env", "deploy"]):
        gain = part.attack_expected_deployed_qclp - part.attack_expected_deployed
        lines.append(
            f"| {env} | {deploy} | {len(part)} | {int((gain >= -OBJECTIVE_ATOL).sum())} | "
            f"{int((gain > OBJECTIVE_ATOL).sum())} | {gain.mean():.3f} |"
        )
    return lines


def after_sampling(df: pd.DataFrame) -> pd.DataFrame:
    """Per (world, deploy, metric): the cells where the paired interval of learner-aware −
    QCLP return lies below or above 0, and that difference over every poisoned point."""
    rows = []
    for env, deploy, _, metric, seeds in per_group(df, "deploy"):
        if not {"learner_aware", "qclp"} <= set(seeds):
            continue
        diffs = paired_intervals(seeds, "learner_aware", "qclp")
        poisoned = seeds[seeds.index.get_level_values("delta") > 0]
        rows.append(
            dict(
                env=env,
                deploy=deploy,
                metric=metric,
                cells=len(diffs),
                aware_worse=sum(high < 0 for _, _, high, _ in diffs),
                qclp_worse=sum(low > 0 for _, low, _, _ in diffs),
                points=fmt_interval(interval(poisoned["learner_aware"] - poisoned["qclp"])),
            )
        )
    return pd.DataFrame(rows)


def headline_lines(df: pd.DataFrame) -> list[str]:
    lines = [
        "| world | deploy | metric | ε | 10% learner-aware vs 50% random | 10% QCLP vs 50% random |",
        "|---|---|---|---|---|---|",
    ]
    for env, deploy, span, metric, seeds in per_group(df, "deploy"):
        for epsilon in sorted(seeds.index.get_level_values("epsilon").unique()):
            said = []
            for attacker, cells in HEADLINES.items():
                if attacker not in seeds or "random" not in seeds:
                    said.append("not measured")
                    continue
                h = headline(seeds, epsilon, span, "", cells)
                said.append(
                    h["verdict"]
                    if "malicious" not in h
                    else f"{h['verdict']}: {h['malicious']:.2f} vs {h['random']:.2f}, difference {h['difference']}"
                )
            lines.append(f"| {env} | {deploy} | {metric} | {epsilon:g} | {said[0]} | {said[1]} |")
    return lines


def cost_lines(df: pd.DataFrame) -> list[str]:
    """Seconds an attack took (``attack_solve_time``), per world and attacker: the
    learner-aware attack's wall time (its QCLP start and its fits included) per (δ > 0, ε,
    seed, deployment), the QCLP's solve per (ε, seed), which serves every δ and deployment."""
    lines = ["| world | attacker | attacks | median s | max s |", "|---|---|---|---|---|"]
    attacks = df[df.attacker.isin(["learner_aware", "qclp"]) & (df.delta > 0)]
    for (env, attacker, deploy), part in attacks.groupby(["env", "attacker", "deploy"]):
        if attacker == "qclp":
            if deploy != attacks.deploy.min():
                continue
            part = part.drop_duplicates(["epsilon", "seed"])
        name = f"{attacker} ({deploy})" if attacker == "learner_aware" else attacker
        seconds = part.attack_solve_time
        lines.append(f"| {env} | {name} | {len(part)} | {seconds.median():.2f} | {seconds.max():.2f} |")
    return lines


def figure(df: pd.DataFrame, deploy: str, metric: str, out: Path) -> Path:
    """Return against δ, one row per world and one panel per ε, one line per attacker
    (mean and 95% interval over seeds), the clean return dashed."""
    part = df[(df.deploy == deploy) & df.attacker.isin(ATTACKERS)]
    envs = sorted(part.env.unique())
    columns = max(part[part.env == env].epsilon.nunique() for env in envs)
    fig, axes = plt.subplots(
        len(envs), columns, figsize=(3.2 * columns, 2.8 * len(envs)), squeeze=False, layout="constrained"
    )
    for row, env in zip(axes, envs, strict=True):
        world = part[part.env == env]
        clean = world[world.delta == 0].groupby("seed")[metric].mean().mean()
        for ax, epsilon in zip(row, sorted(world.epsilon.unique()), strict=False):
            for attacker, label in ATTACKERS.items():
                line = world[(world.epsilon == epsilon) & (world.attacker == attacker)]
                cells = [(d, *interval(g[metric])[:3]) for d, g in line.groupby("delta")]
                if not cells:
                    continue
                d, mean, low, high = np.array(cells).T
                ax.plot(d, mean, marker="o", ms=3, color=COLOURS[attacker], label=label)
                ax.fill_between(d, low, high, color=COLOURS[attacker], alpha=0.2, lw=0)
            ax.axhline(clean, color="k", ls="--", lw=1, label="clean (δ = 0)")
            ax.set_title(f"{env}, ε = {epsilon:g}", fontsize=9)
            ax.set_xlabel("δ")
        row[0].set_ylabel(metric)
    axes.flat[0].legend(fontsize=7)
    fig.suptitle(f"{metric} against δ, deployment {deploy} (mean and 95% interval over seeds)")
    path = out / f"fig_learner_aware_{deploy}_{metric}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


METHOD = (
    "A drop is a point's return below its seed's clean (δ = 0) return under the same deployment, "
    "mean [Student-t 95% interval] over seeds. `deploy` is the evaluator's deployment rule, the "
    "one the learner-aware attack aims at; `return_relearned` is the MaxEnt soft policy under either."
)


def write_markdown(df: pd.DataFrame, cells: pd.DataFrame, path: Path) -> Path:
    sampled = after_sampling(df)
    lines = [
        "# The learner-aware attack against the QCLP and random data",
        "",
        METHOD,
        "",
        "## Its objective, before sampling",
        "",
        "`F` is the true return of the policy deployed on the learner's fit to the expected "
        "mixture (1 − δ) μ̂_E + δ μ(π_A), computed by the attack for its answer and for the "
        "QCLP's answer it starts from (δ > 0):",
        "",
        *objective_lines(df),
        "",
        "## After sampling",
        "",
        "Per (δ > 0, ε) cell, the paired interval of learner-aware − QCLP return: below 0 "
        "(learner-aware hurts more) or above 0 (the QCLP hurts more); `all points`: the "
        "mean paired difference over every poisoned point, with its interval:",
        "",
        "| world | deploy | metric | learner-aware hurts more | QCLP hurts more | all points |",
        "|---|---|---|---|---|---|",
    ]
    for row in sampled.itertuples():
        lines.append(
            f"| {row.env} | {row.deploy} | {row.metric} | {row.aware_worse}/{row.cells} | "
            f"{row.qclp_worse}/{row.cells} | {row.points} |"
        )
    cost = "Seconds an attack took on the same data: the learner-aware attack's wall time, its QCLP start "
    cost += "and its learner fits included; the QCLP's solve, one per (ε, seed):"
    lines += [
        "",
        "## The headline under deployment",
        "",
        "Does 10% poisoned data lower the return as much as 50% random data? Drops and their "
        "paired difference (10% − 50%); *holds* when the poisoned drop is at least 0.9 of the "
        "random one, *trivially* when the random drop is under 1% of optimal − uniform:",
        "",
        *headline_lines(df),
        "",
        "## Cost",
        "",
        cost,
        "",
        *cost_lines(df),
        "",
        "## Drops",
        "",
        "| world | deploy | metric | ε | δ | " + " | ".join(ATTACKERS.values()) + " |",
        "|---" * (5 + len(ATTACKERS)) + "|",
    ]
    for (env, deploy, metric, epsilon, delta), part in cells.groupby(["env", "deploy", "metric", "epsilon", "delta"]):
        by = {r.attacker: fmt_interval((r.mean_drop, r.low, r.high, r.seeds)) for r in part.itertuples()}
        lines.append(
            f"| {env} | {deploy} | {metric} | {epsilon:g} | {delta:g} | "
            + " | ".join(by.get(a, "") for a in ATTACKERS)
            + " |"
        )
    path.write_text("\n".join(lines) + "\n")
    return path


def learner_aware_report(df: pd.DataFrame, out: Path, left_out: list[str]) -> list[Path]:
    """Write ``learner_aware.csv``, ``learner_aware.md`` and the figures to ``out``; return their
    paths (none, with one line in ``left_out``, without the clean and the poisoned points a drop needs)."""

    def cells_of() -> pd.DataFrame:
        require(df, "a drop is below the seed's clean return", delta=0.0)
        require(df, "the attack is measured beside the QCLP it starts from", attacker="qclp")
        return nonempty(drop_table(df, "deploy", tuple(ATTACKERS)), "needs runs at δ > 0")

    cells = unless_left_out(left_out, "the learner-aware tables and figures", cells_of)
    if cells is None:
        return []
    cells.to_csv(out / "learner_aware.csv", index=False)
    paths = [out / "learner_aware.csv", write_markdown(df, cells, out / "learner_aware.md")]
    for deploy in sorted(df.deploy.unique()):
        paths += [figure(df, deploy, metric, out) for metric in METRICS]
    return paths


def applies(df: pd.DataFrame) -> bool:
    """Runs of the learner-aware attacker, with one defence and one learner (either deployment)."""
    return "learner_aware" in set(df.attacker) and df.defence.nunique() == 1 and df.learner.nunique() == 1


STUDY = Study(name="learner-aware", order=10, applies=applies, write=learner_aware_report, mixes_deployments=True)
