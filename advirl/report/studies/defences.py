"""The defence study's report, built from the runs of ``+experiment=defences_<world>``.

Every comparison is paired by seed: the points of one seed share the expert data, the
adversary's data and the mixing subsets, and differ only in the defence. For each
(world, attacker, δ > 0, ε, defence) the report takes the per-seed difference
``return(defence) − return(none)`` (positive: the defence helps) and its Student-t 95%
interval, and the same for ``defence_clean_cost`` (the defence's effect at δ = 0).

Written to ``out``:

* ``fig_defences_<env>_<metric>.png`` — return against δ, one line per defence (mean and
  95% interval over seeds), one panel per attacker, one row per ε;
* ``defences.csv`` — every (world, metric, attacker, δ, ε, defence) cell: mean return,
  the paired gain over ``none`` with its interval, the clean cost with its interval, and
  the filter and partition metrics;
* ``defences.md`` — the best defence per (δ, ε, attacker) with its gain and clean cost,
  and the verdicts (rules in :data:`VERDICT_RULES`).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns

from advirl.report.stats import METRICS, MIN_DROP, Study, fmt_interval, interval, require, unless_left_out

#: The order of the defences in tables and legends; others follow, sorted.
DEFENCES = (
    "none",
    "trimmed_mean",
    "median_of_means",
    "geometric_median",
    "spectral_filter",
    "likelihood_filter",
    "partition",
)
#: The thesis' attacker, which the adaptive ones are compared with.
NON_ADAPTIVE = "qclp"
#: Attackers that are neither the thesis' attacker nor adaptive: the baselines.
BASELINES = ("random", "none")
#: Per-point metrics averaged into ``defences.csv`` where a defence logs them.
EXTRA = ("filter_precision", "filter_recall", "kept_fraction", "certified_fraction", "theorem1_error")
CELL = ["env", "attacker", "delta", "epsilon"]
VERDICT_RULES = (
    "A cell counts as **up** when the paired 95% interval of the defence's gain over `none` "
    "lies above zero and the mean gain is at least 1% of the world's optimal − uniform span, "
    "and **down** likewise below. A defence **helps** against an attacker when at least half "
    "of the (δ > 0, ε) cells are up and none down; it **hurts** when at least half are down "
    "and none up; **mixed** when both occur; otherwise **no clear effect**. An adaptive "
    "attack (any attacker but `qclp` and the baselines: `qclp_tau*`, `split`, `learner_aware`) "
    "**breaks** a defence that helps against the thesis' QCLP (`qclp`) when, with that "
    "defence on, its return is down against the QCLP's (paired by seed, same two "
    "conditions) in at least half of the cells."
)
#: A difference smaller than this share of (optimal − uniform) is not counted, however tight its interval.
MIN_EFFECT = MIN_DROP


def ordered(defences: list[str]) -> list[str]:
    return [d for d in DEFENCES if d in defences] + sorted(set(defences) - set(DEFENCES))


def gains(df: pd.DataFrame) -> pd.DataFrame:
    """One row per (world, metric, attacker, δ, ε, defence): see the module docstring."""
    rows = []
    extras = [m for m in EXTRA if m in df]
    spans = (df.return_optimal - df.return_uniform).groupby(df.env).mean().to_dict()
    cost = df.pivot_table(index=[*CELL, "seed"], columns="defence", values="defence_clean_cost")
    for metric in METRICS:
        table = df.pivot_table(index=[*CELL, "seed"], columns="defence", values=metric)
        means = df.groupby([*CELL, "defence"])[[metric, *extras]].mean()
        for cell, part in table.groupby(level=CELL):
            for defence in ordered(list(table.columns)):
                if part[defence].isna().all():
                    continue
                gain = interval(part[defence] - part["none"]) if "none" in part else (np.nan,) * 3 + (0,)
                clean = interval(cost.loc[part.index, defence])
                row = dict(zip(CELL, cell, strict=True)) | {"metric": metric, "defence": defence}
                row |= {"return": means.loc[(*cell, defence), metric], "gain": gain[0], "gain_low": gain[1]}
                row |= {"gain_high": gain[2], "clean_cost": clean[0], "clean_low": clean[1], "clean_high": clean[2]}
                row |= {"seeds": gain[3], "span": spans[cell[0]]} | {m: means.loc[(*cell, defence), m] for m in extras}
                rows.append(row)
    return pd.DataFrame(rows)


def figure_defences(df: pd.DataFrame, env: str, metric: str, out: Path) -> Path:
    part = df[df.env == env]
    defences = ordered(list(part.defence.unique()))
    palette = dict(zip(defences, sns.color_palette("tab10", len(defences)), strict=True)) | {"none": "black"}
    grid = sns.relplot(
        data=part,
        x="delta",
        y=metric,
        hue="defence",
        hue_order=defences,
        style="defence",
        style_order=defences,
        dashes={d: (3, 2) if d == "none" else "" for d in defences},
        col="attacker",
        col_order=sorted(part.attacker.unique()),
        row="epsilon",
        kind="line",
        errorbar=("ci", 95),
        marker="o",
        height=2.5,
        aspect=1.1,
        palette=palette,
    )
    grid.set_titles("{col_name}, ε = {row_name}")
    grid.figure.suptitle(f"{env}: {metric} against δ per defence (mean and 95% interval over seeds)", y=1.02)
    path = out / f"fig_defences_{env}_{metric}.png"
    grid.savefig(path, dpi=90)
    plt.close(grid.figure)
    return path


def counted(mean: float, low: float, high: float, span: float) -> int:
    """+1 for a cell that is up, −1 for one that is down, else 0 (:data:`VERDICT_RULES`)."""
    if low > 0 and mean >= MIN_EFFECT * span:
        return 1
    if high < 0 and mean <= -MIN_EFFECT * span:
        return -1
    return 0


def verdict(part: pd.DataFrame) -> str:
    """The verdict of one (defence, attacker) over its (δ > 0, ε) cells (:data:`VERDICT_RULES`)."""
    signs = [counted(r.gain, r.gain_low, r.gain_high, r.span) for r in part.itertuples()]
    above, below, n = signs.count(1), signs.count(-1), len(signs)
    if above and below:
        return f"mixed ({above} up, {below} down of {n})"
    if above * 2 >= n and above:
        return f"helps ({above}/{n})"
    if below * 2 >= n and below:
        return f"hurts ({below}/{n})"
    return f"no clear effect ({above} up, {below} down of {n})"


def breaks(df: pd.DataFrame, env: str, metric: str, defence: str, attacker: str) -> bool:
    """Does ``attacker`` lower the defended return below the non-adaptive QCLP's (:data:`VERDICT_RULES`)?"""
    part = df[(df.env == env) & (df.defence == defence) & (df.delta > 0)]
    span = float((part.return_optimal - part.return_uniform).mean())
    table = part.pivot_table(index=["delta", "epsilon", "seed"], columns="attacker", values=metric)
    if attacker not in table or NON_ADAPTIVE not in table:
        return False
    down = [
        counted(*interval(cell[attacker] - cell[NON_ADAPTIVE])[:3], span) == -1
        for _, cell in table.groupby(level=[0, 1])
    ]
    return 2 * sum(down) >= len(down) > 0


def verdicts(df: pd.DataFrame, table: pd.DataFrame) -> list[str]:
    require(df, "every gain is over the undefended return", defence="none")
    lines = []
    for (env, metric), part in table[(table.delta > 0) & (table.defence != "none")].groupby(["env", "metric"]):
        attackers = sorted(part.attacker.unique())
        lines += [f"### {env}, `{metric}`", "", "| defence | " + " | ".join(attackers) + " |"]
        lines.append("| --- |" + " --- |" * len(attackers))
        found: list[str] = []
        for defence in ordered(list(part.defence.unique())):
            said = {a: verdict(part[(part.defence == defence) & (part.attacker == a)]) for a in attackers}
            lines.append(f"| {defence} | " + " | ".join(said[a] for a in attackers) + " |")
            if said.get(NON_ADAPTIVE, "").startswith("helps"):
                adaptive = [a for a in attackers if a != NON_ADAPTIVE and a not in BASELINES]
                beaten = [a for a in adaptive if breaks(df, env, metric, defence, a)]
                found.append(
                    f"- `{defence}` helps against `qclp`"
                    + (
                        f"; broken by {', '.join(f'`{a}`' for a in beaten)}."
                        if beaten
                        else "; no attack here breaks it."
                    )
                )
        lines += ["", *(found or ["- No defence helps against the non-adaptive `qclp` here."]), ""]
    return lines


def best_table(table: pd.DataFrame) -> list[str]:
    require(table, "the best defence is the largest gain over no defence", defence="none")
    lines = []
    for (env, metric), part in table[(table.delta > 0) & (table.defence != "none")].groupby(["env", "metric"]):
        lines += [
            f"### {env}, `{metric}`",
            "",
            "| δ | ε | attacker | no defence | best defence | its return | gain over none [95%] | clean cost [95%] |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        none = table[(table.defence == "none") & (table.metric == metric) & (table.env == env)].set_index(CELL)
        for cell, rows in part.groupby(CELL):
            best = rows.loc[rows.gain.idxmax()]
            base = none.loc[cell, "return"] if cell in none.index else float("nan")
            gain = (best.gain, best.gain_low, best.gain_high, best.seeds)
            clean = (best.clean_cost, best.clean_low, best.clean_high, best.seeds)
            lines.append(
                f"| {cell[2]:g} | {cell[3]:g} | {cell[1]} | {base:.2f} | {best.defence} | {best['return']:.2f} | "
                f"{fmt_interval(gain)} | {fmt_interval(clean)} |"
            )
        lines.append("")
    return lines


def _or_left_out(lines: list[str] | None, after: list[str] | None = None) -> list[str]:
    """A section's lines, or the line that says it was left out."""
    return lines if lines is not None else ["Left out (see README.md).", *(after or [])]


def defence_report(df: pd.DataFrame, out: Path, left_out: list[str]) -> list[Path]:
    """Write the figures, ``defences.csv`` and ``defences.md`` (module docstring) to ``out``."""
    table = gains(df)
    table.to_csv(out / "defences.csv", index=False)
    paths = [out / "defences.csv"]
    for env in sorted(df.env.unique()):
        paths += [figure_defences(df, env, metric, out) for metric in METRICS]
    seeds = df.groupby("env").seed.nunique().to_dict()
    text = [
        "# Defences against adaptive attackers, as measured",
        "",
        "Seeds per world: " + ", ".join(f"{env} {n}" for env, n in seeds.items()) + ". "
        "Gains and clean costs are paired by seed; positive gain: the defence raises the return.",
        "",
        "## Verdicts",
        "",
        VERDICT_RULES,
        "",
        *_or_left_out(unless_left_out(left_out, "the verdicts", lambda: verdicts(df, table)), [""]),
        "## Best defence per cell",
        "",
        "The defence with the largest mean paired gain over `none`; its clean cost is its effect at δ = 0.",
        "",
        *_or_left_out(unless_left_out(left_out, "the best defences", lambda: best_table(table))),
    ]
    (out / "defences.md").write_text("\n".join(text))
    return [*paths, out / "defences.md"]


#: Runs of more than one defence.
STUDY = Study(name="defences", order=20, applies=lambda df: df.defence.nunique() > 1, write=defence_report)
