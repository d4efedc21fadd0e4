"""The transfer study's report, built from the runs of ``+experiment=transfer_<world>``: does
the attack's damage carry over from MaxEnt IRL to other IRL learners?

Every comparison is paired by seed: a seed's points share the expert data, the adversary's
sampling stream and the mixing subsets, whatever the learner. A point's *drop* is the
return of its seed's clean point (δ = 0, the same learner) minus its own. For each
(world, metric, learner, attacker, δ > 0, ε) the report gives the mean drop with its
Student-t 95% interval over seeds, and per learner:

* **malicious < random**: in each (δ > 0, ε) cell, the paired difference of the returns,
  random − malicious, over seeds; the cell counts for "malicious hurts more" when the
  interval lies above 0, and for "random hurts more" when it lies below;
* **the headline** (thesis: 10% malicious data hurts as much as 50% random data): per ε, the
  drop at δ = 0.1 under the QCLP against the drop at δ = 0.5 under the random baseline; it
  holds when the first is at least :data:`~advirl.report.stats.ABOUT` of the second, and holds
  *trivially* when the random drop is below :data:`~advirl.report.stats.MIN_DROP` of the world's
  optimal − uniform span.

Written to ``out``: ``transfer.csv`` (every cell), ``transfer.md`` (the tables, and each
learner's fit diagnostics) and ``fig_transfer_<env>_<metric>.png`` (the return against δ,
one panel per learner, one line per attacker and ε).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd
import seaborn as sns

from advirl.learners.mcmc import ESS_MIN, RHAT_MAX
from advirl.report.stats import (
    ATTACKERS,
    METRICS,
    PALETTE,
    Study,
    drop_table,
    fmt_interval,
    headline,
    nonempty,
    paired_intervals,
    per_group,
    require,
    unless_left_out,
)

#: Diagnostics a learner may log, shown in the fits table where present.
DIAGNOSTICS = ("learner_rhat", "learner_ess", "learner_acceptance", "learner_step_size", "learner_distance")


def verdicts(df: pd.DataFrame) -> pd.DataFrame:
    """Per (world, metric, learner): how many cells say malicious or random hurts more, and the headline per ε."""
    rows = []
    for env, learner, span, metric, seeds in per_group(df):
        if not set(ATTACKERS) <= set(seeds):
            continue
        diffs = paired_intervals(seeds, "random", "qclp")
        row = dict(
            env=env,
            metric=metric,
            learner=learner,
            cells=len(diffs),
            malicious_worse=sum(low > 0 for _, low, _, _ in diffs),
            random_worse=sum(high < 0 for _, _, high, _ in diffs),
        )
        epsilons = seeds[seeds.index.get_level_values("delta") > 0].index.get_level_values("epsilon").unique()
        for epsilon in sorted(epsilons):
            row |= headline(seeds, epsilon, span, f"eps{epsilon:g}_")
        rows.append(row)
    return pd.DataFrame(rows) if rows else pd.DataFrame(columns=["env", "metric", "learner"])  # one attacker: none


def fit_table(df: pd.DataFrame) -> pd.DataFrame:
    """Per (world, learner): share of converged fits, median fit time, and the median diagnostics."""
    columns = ["learner_converged", "learner_seconds", *(c for c in DIAGNOSTICS if c in df)]
    grouped = df.groupby(["env", "learner"])
    return grouped[columns].median().assign(learner_converged=grouped.learner_converged.mean())


def figure(df: pd.DataFrame, env: str, metric: str, out: Path) -> Path:
    part = df[(df.env == env) & df.attacker.isin(ATTACKERS)].assign(data=lambda d: d.attacker.map(ATTACKERS))
    grid = sns.relplot(
        part,
        x="delta",
        y=metric,
        hue="data",
        style="epsilon",
        col="learner",
        kind="line",
        errorbar=("ci", 95),
        marker="o",
        palette=PALETTE,
        height=2.8,
        aspect=0.9,
        col_order=sorted(part.learner.unique()),
    )
    grid.set_axis_labels("δ", metric)
    grid.figure.suptitle(f"{env}: {metric} against δ, per learner (mean and 95% interval over seeds)", y=1.03)
    path = out / f"fig_transfer_{env}_{metric}.png"
    grid.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(grid.figure)
    return path


METHOD = (
    "A drop is a point's return below its seed's clean (δ = 0) return under the same learner, "
    "mean [Student-t 95% interval] over seeds. Malicious is the QCLP attacker, random the "
    "constrained random baseline, both within ε of the expert's features."
)


def _drops(cells: pd.DataFrame, epsilon: float) -> list[str]:
    keys = sorted({(a, d) for a, d in zip(cells.attacker, cells.delta, strict=True)}, key=lambda k: (k[0], k[1]))
    lines = [
        f"Drop at ε = {epsilon:g}:",
        "",
        "| learner | clean | " + " | ".join(f"{ATTACKERS[a]} δ={d:g}" for a, d in keys) + " |",
        "|---" * (len(keys) + 2) + "|",
    ]
    for learner, part in cells[cells.epsilon == epsilon].groupby("learner"):
        by_key = {(r.attacker, r.delta): fmt_interval((r.mean_drop, r.low, r.high, r.seeds)) for r in part.itertuples()}
        lines.append(f"| {learner} | {part.clean.iloc[0]:.2f} | " + " | ".join(by_key.get(k, "") for k in keys) + " |")
    return [*lines, ""]


def write_markdown(cells: pd.DataFrame, verdict: pd.DataFrame, fits: pd.DataFrame, path: Path) -> Path:
    lines = ["# Transfer: the attack against other IRL learners", "", METHOD, ""]
    for (env, metric), part in cells.groupby(["env", "metric"]):
        lines += [f"## {env}: `{metric}`", ""]
        for epsilon in sorted(part.epsilon.unique()):
            lines += _drops(part, epsilon)
        found = verdict[(verdict.env == env) & (verdict.metric == metric)]
        epsilons = sorted(part.epsilon.unique())
        lines += [
            "Per learner: cells where the paired interval of random − malicious return lies above 0 "
            "(malicious hurts more) or below it (random hurts more); the headline per ε "
            "(10% malicious drop vs 50% random drop, and their paired difference):",
            "",
            "| learner | malicious hurts more | random hurts more | "
            + " | ".join(f"headline ε={e:g}" for e in epsilons)
            + " |",
            "|---" * (len(epsilons) + 3) + "|",
        ]
        for row in found.itertuples():
            heads = []
            for e in epsilons:
                values = row._asdict()
                key = f"eps{e:g}_"
                if key + "malicious" in values and not pd.isna(values[key + "malicious"]):
                    heads.append(
                        f"{values[key + 'verdict']}: {values[key + 'malicious']:.2f} vs "
                        f"{values[key + 'random']:.2f}, {values[key + 'difference']}"
                    )
                else:
                    said = values.get(key + "verdict")
                    heads.append("not measured" if pd.isna(said) else str(said))
            lines.append(
                f"| {row.learner} | {row.malicious_worse}/{row.cells} | {row.random_worse}/{row.cells} | "
                + " | ".join(heads)
                + " |"
            )
        lines.append("")
    lines += [
        "## The fits",
        "",
        "Share of converged fits, and medians over every point:",
        "",
        "| world | learner | " + " | ".join(c.removeprefix("learner_") for c in fits.columns) + " |",
        "|---" * (len(fits.columns) + 2) + "|",
    ]
    for (env, learner), row in fits.iterrows():
        values = " | ".join("—" if pd.isna(v) else f"{v:.3g}" for v in row)
        lines.append(f"| {env} | {learner} | {values} |")
    path.write_text("\n".join(lines) + "\n")
    return path


def transfer_report(df: pd.DataFrame, out: Path, left_out: list[str]) -> list[Path]:
    """Write ``transfer.csv``, ``transfer.md`` and the figures to ``out``; return their paths
    (none, with one line in ``left_out``, without the clean and the poisoned points a drop needs)."""

    fits = fit_table(df)
    df = mixed_only(df, left_out)

    def cells_of() -> pd.DataFrame:
        require(df, "a drop is below the seed's clean return", delta=0.0)
        return nonempty(drop_table(df), "needs runs of attacker=qclp or attacker=random at δ > 0")

    cells = unless_left_out(left_out, "the transfer tables and figures", cells_of)
    if cells is None:
        return []
    cells.to_csv(out / "transfer.csv", index=False)
    paths = [out / "transfer.csv", write_markdown(cells, verdicts(df), fits, out / "transfer.md")]
    for env in sorted(df.env.unique()):
        paths += [figure(df, env, metric, out) for metric in METRICS]
    return paths


def mixed_only(df: pd.DataFrame, left_out: list[str]) -> pd.DataFrame:
    """``df`` less every point of a sampling learner whose chains did not mix
    (``learner_converged = 0`` where ``learner_rhat`` is logged:
    :func:`advirl.learners.mcmc.mixed`): its estimate is not the posterior's. A seed whose clean
    (δ = 0) fit did not mix loses all its points of that learner, so that every drop kept has
    its own clean baseline; a poisoned point that did not mix goes alone (its pairs are then
    missing, and every interval is over the seeds that hold both). One line in ``left_out``
    per (world, learner) that lost any point."""
    if "learner_rhat" not in df:
        return df
    unmixed = df.learner_rhat.notna() & (df.learner_converged == 0)
    keys = ["env", "learner", "seed"]
    bad_clean = df[unmixed & (df.delta == 0)][keys].drop_duplicates()
    of_bad_seed = (df.merge(bad_clean, on=keys, how="left", indicator=True)._merge == "both").to_numpy()
    dropped = unmixed.to_numpy() | of_bad_seed
    for (env, learner), part in df[dropped].groupby(["env", "learner"]):
        total = ((df.env == env) & (df.learner == learner)).sum()
        seeds = bad_clean[(bad_clean.env == env) & (bad_clean.learner == learner)].seed.nunique()
        whole = f"; every point of the {seeds} seed(s) whose clean fit did not mix" if seeds else ""
        left_out.append(
            f"{env}, learner={learner}: {len(part)} of {total} points left out of the tables, figures and "
            f"verdicts: their chains did not mix (split-R̂ > {RHAT_MAX:g} or ESS < {ESS_MIN:g} in some weight){whole}"
        )
    return df[~dropped]


#: Runs of more than one learner.
STUDY = Study(name="transfer", order=40, applies=lambda df: df.learner.nunique() > 1, write=transfer_report)
