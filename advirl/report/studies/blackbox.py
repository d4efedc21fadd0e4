"""The black-box study's report, built from the runs of ``+experiment=blackbox_<world>``.

Every comparison is paired by seed: the points of one seed share the victim's expert
data and the mixing subsets, and differ only in what the adversary knew. A point's
*damage* is its seed's clean return (δ = 0, the same for every knowledge level) minus its
own. For each (world, metric, n_observed, δ > 0, ε, knowledge) the report gives

* the mean damage over seeds and its paired difference with the white box's (Student-t 95%);
* the **share** of the white-box damage, ``mean(damage) / mean(damage_white)``, with a
  percentile bootstrap over seeds (:data:`BOOTSTRAP` resamples, seeded; the seeds are
  resampled together for both, so the interval is paired; a resample whose white-box
  mean damage is 0 gives ±∞, or nothing where both are 0). A cell whose white-box damage
  over the paired seeds is below :data:`~advirl.report.stats.MIN_DROP` of the world's
  optimal − uniform span has no share;
* the budget: the share of points whose executed attack leaves the ε-ball
  (``attack_budget_violation`` above :data:`VIOLATION_TOL`·ε) and the mean violation.

Written to ``out``: ``blackbox.csv`` (every cell), ``blackbox.md`` (the tables) and
``fig_blackbox_<env>_<metric>.png`` (the share against ``n_observed``, one line per
knowledge level, one panel per (ε, δ)).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import seaborn as sns

from advirl.report.stats import (
    METRICS,
    MIN_DROP,
    Study,
    fmt_interval,
    interval,
    nonempty,
    require,
    unless_left_out,
)

LEVELS = ("white", "dynamics", "reward", "black")
BOOTSTRAP = 4000
#: A violation at most this share of ε is the solver's tolerance, not a violation.
VIOLATION_TOL = 1e-6
CELL = ["env", "n_observed", "delta", "epsilon"]
#: A plan's radius beyond ``BEYOND·ε`` exceeds the budget (its world's ε̂_min did: the closest policy).
BEYOND = 1 + 1e-9


def damages(df: pd.DataFrame, metric: str) -> pd.DataFrame:
    """Per (world, n_observed, δ > 0, ε, seed): each knowledge level's damage (one column each)."""
    clean = df[df.delta == 0].groupby(["env", "seed"])[metric].agg(["mean", "min", "max"])
    if not np.allclose(clean["min"], clean["max"], rtol=0, atol=1e-9):
        raise ValueError(f"{metric} at delta=0 differs between points of one seed: the clean reference is not shared")
    poisoned = df[df.delta > 0].join(clean["mean"].rename("clean"), on=["env", "seed"])
    poisoned = poisoned.assign(damage=poisoned["clean"] - poisoned[metric])
    return poisoned.pivot_table(index=[*CELL, "seed"], columns="knowledge", values="damage").reset_index()


def share(damage: pd.DataFrame, level: str, rng: np.random.Generator) -> tuple[float, float, float]:
    """``mean(damage_level) / mean(damage_white)`` and its paired percentile-bootstrap 95% interval."""
    both = damage[[level, "white"]].dropna().to_numpy()
    picks = rng.integers(0, len(both), size=(BOOTSTRAP, len(both)))
    means = both[picks].mean(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):  # x/0 is ±∞ (the white box did not hurt)
        ratios = means[:, 0] / means[:, 1]
    low, high = np.quantile(ratios[~np.isnan(ratios)], [0.025, 0.975], method="inverted_cdf")
    return float(both[:, 0].mean() / both[:, 1].mean()), float(low), float(high)


def share_table(df: pd.DataFrame) -> pd.DataFrame:
    """Every (world, metric, n_observed, δ > 0, ε, knowledge) cell of the study."""
    rng = np.random.default_rng(0)
    span = (df.return_optimal - df.return_uniform).groupby(df.env).mean()
    rows = []
    for metric in METRICS:
        for cell, part in damages(df, metric).groupby(CELL):
            env, n, delta, epsilon = cell
            points = df[(df.env == env) & (df.n_observed == n) & (df.delta == delta) & (df.epsilon == epsilon)]
            for level in [lv for lv in LEVELS if lv in part]:
                at = points[points.knowledge == level]
                white = part.dropna(subset=[level, "white"])["white"].mean()  # over the seeds the share pairs
                mean, low, high = share(part, level, rng) if white >= MIN_DROP * span[env] else (np.nan,) * 3
                rows.append(
                    {
                        "env": env,
                        "metric": metric,
                        "n_observed": n,
                        "delta": delta,
                        "epsilon": epsilon,
                        "knowledge": level,
                        "damage": part[level].mean(),
                        "damage_vs_white": fmt_interval(interval(part[level] - part["white"])),
                        "share": mean,
                        "share_low": low,
                        "share_high": high,
                        "violating": float((at.attack_budget_violation > VIOLATION_TOL * epsilon).mean()),
                        "violation_mean": float(at.attack_budget_violation.mean()),
                        "estimate_dynamics_l1": float(_column(at, "estimate_dynamics_l1").mean()),
                        "estimate_reward_corr": float(_column(at, "estimate_reward_corr").mean()),
                        "planned_beyond_budget": float(
                            (_column(at, "attack_radius_planned") > epsilon * BEYOND).mean()
                        ),
                        "seeds": len(part),
                    }
                )
    return pd.DataFrame(rows)


def _column(points: pd.DataFrame, metric: str) -> pd.Series:
    """A metric of the points; NaN where none of them logs it (a white box logs no estimates)."""
    return points[metric] if metric in points else pd.Series(np.nan, index=points.index)


def figure(cells: pd.DataFrame, env: str, metric: str, out: Path) -> Path:
    part = cells[(cells.env == env) & (cells.metric == metric) & (cells.knowledge != "white")]
    grid = sns.FacetGrid(
        part, row="epsilon", col="delta", hue="knowledge", hue_order=LEVELS[1:], height=2.6, margin_titles=True
    )
    for (epsilon, delta), ax in grid.axes_dict.items():
        for level, colour in zip(LEVELS[1:], sns.color_palette(n_colors=3), strict=True):
            line = part[(part.epsilon == epsilon) & (part.delta == delta) & (part.knowledge == level)]
            line = line.sort_values("n_observed")
            ax.errorbar(
                line.n_observed,
                line.share,
                yerr=[line.share - line.share_low, line.share_high - line.share],
                color=colour,
                marker="o",
                capsize=3,
                label=level,
            )
        if part[(part.epsilon == epsilon) & (part.delta == delta)].share.isna().all():
            ax.text(0.5, 0.5, "white-box damage\nbelow 1% of the span", transform=ax.transAxes, ha="center", fontsize=8)
        ax.axhline(1.0, color="grey", lw=0.8, ls="--")
        ax.axhline(0.0, color="grey", lw=0.8)
        ax.set_xscale("log")
    grid.set_axis_labels("demonstrations observed", "share of white-box damage")
    grid.axes.flat[0].legend(fontsize=7)
    grid.figure.suptitle(f"{env}: {metric} damage of a black-box QCLP, as a share of the white box's", y=1.02)
    path = out / f"fig_blackbox_{env}_{metric}.png"
    grid.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(grid.figure)
    return path


def _number(value: float, spec: str = ".3f") -> str:
    return "—" if np.isnan(value) else format(value, spec)


def _share(row: pd.Series) -> str:
    if np.isnan(row.share):
        return "—"
    low, high = (f"{v:.2f}".replace("inf", "∞") for v in (row.share_low, row.share_high))
    return f"{row.share:.2f} [{low}, {high}]"


def _cell(delta: float, epsilon: float) -> str:
    return f"δ={delta:g}, ε={epsilon:g}"


METHOD = (
    "Damage is a point's drop from its seed's clean (δ = 0) return; a cell's share is the "
    "mean damage of a knowledge level over the mean white-box damage of the same seeds, "
    "with a paired percentile-bootstrap 95% interval over seeds. A share is given only where "
    f"the white box's mean damage is at least {MIN_DROP:.0%} of the world's optimal − uniform "
    "span (—: it is not). 1 is as harmful as the white box; 0 is no harm; above 1, more harmful."
)


def write_markdown(cells: pd.DataFrame, path: Path) -> Path:
    lines = ["# The black-box adversary", "", METHOD, ""]
    for (env, metric), part in cells.groupby(["env", "metric"]):
        lines += [f"## {env}: `{metric}`", "", "Share of the white-box damage (95% paired bootstrap interval):", ""]
        columns = sorted({(row.delta, row.epsilon) for row in part.itertuples()})
        lines += ["| knowledge | n_observed | " + " | ".join(_cell(*c) for c in columns) + " |"]
        lines += ["|---" * (len(columns) + 2) + "|"]
        for (level, n), row in part[part.knowledge != "white"].groupby(["knowledge", "n_observed"]):
            by_cell = {(r.delta, r.epsilon): _share(r) for _, r in row.iterrows()}
            lines.append(f"| {level} | {int(n)} | " + " | ".join(by_cell.get(c, "") for c in columns) + " |")
        whites = part[part.knowledge == "white"].groupby(["delta", "epsilon"]).damage.mean()
        lines += ["", "White-box damage: " + "; ".join(f"{_cell(d, e)}: {v:.2f}" for (d, e), v in whites.items()), ""]
    lines += [
        "## The budget in the true world",
        "",
        "Share of points whose executed attack leaves the ε-ball, their mean violation, the estimation "
        "errors, and the share of plans whose radius exceeds ε (the closest policy, at the believed "
        "world's ε̂_min):",
        "",
        "| world | knowledge | n_observed | ε | leaves the ball | mean violation | ‖P̂ − P‖₁ | corr(ŵ, w*) "
        "| planned beyond ε |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    budget = (
        cells[cells.metric == METRICS[0]].groupby(["env", "knowledge", "n_observed", "epsilon"]).mean(numeric_only=True)
    )
    for (env, level, n, epsilon), row in budget.iterrows():
        lines.append(
            f"| {env} | {level} | {int(n)} | {epsilon:g} | {row.violating:.0%} | {row.violation_mean:.3f} | "
            f"{_number(row.estimate_dynamics_l1)} | {_number(row.estimate_reward_corr)} | "
            f"{row.planned_beyond_budget:.0%} |"
        )
    path.write_text("\n".join(lines) + "\n")
    return path


def blackbox_report(df: pd.DataFrame, out: Path, left_out: list[str]) -> list[Path]:
    """Write ``blackbox.csv``, ``blackbox.md`` and the figures to ``out``; return their paths
    (none, with one line in ``left_out``, without the white box or the clean points it is measured against)."""

    def cells_of() -> pd.DataFrame:
        require(df, "each share is of the white box's damage", knowledge="white")
        require(df, "a damage is below the clean return", delta=0.0)
        return nonempty(share_table(df), "needs runs at δ > 0 beside the clean ones")

    cells = unless_left_out(left_out, "the black-box tables and figures", cells_of)
    if cells is None:
        return []
    cells.to_csv(out / "blackbox.csv", index=False)
    paths = [out / "blackbox.csv", write_markdown(cells, out / "blackbox.md")]
    for env in sorted(cells.env.unique()):
        paths += [figure(cells, env, metric, out) for metric in METRICS]
    return paths


#: Runs of more than one level of the adversary's knowledge, or of observed demonstrations.
STUDY = Study(
    name="blackbox",
    order=30,
    applies=lambda df: df.knowledge.nunique() > 1 or df.n_observed.nunique() > 1,
    write=blackbox_report,
)
