"""The statistics and formatting every study's report shares (a leaf: it imports nothing else
of :mod:`advirl.report`).

Every comparison in a report is paired by seed: the points of one seed share the expert
data, the adversary's sampling stream and the mixing subsets (common random numbers), so a
difference between two cells is taken seed by seed, and its mean is given with a two-sided
Student-t interval at :data:`LEVEL` over the seeds (:func:`interval`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import numpy as np
import pandas as pd
from scipy.stats import t as student_t

#: The two deployments every report scores: value iteration on r̂, and the learner's own policy.
METRICS = ("return_deployed", "return_relearned")
#: The thesis' two attackers, by the kind of data they give.
ATTACKERS = {"qclp": "malicious", "random": "random"}
#: Line colour of each kind of data in the figures.
PALETTE = {"malicious": "tab:red", "random": "tab:blue"}
#: "About as much": the malicious drop is at least this fraction of the random one.
ABOUT = 0.9
#: Drops below this fraction of (optimal − uniform) are too small for a ratio or a verdict.
MIN_DROP = 0.01
#: Confidence level of every interval in the reports.
LEVEL = 0.95
#: The headline's two cells, (attacker, δ): 10% malicious data against 50% random data.
HEADLINE = (("qclp", 0.1), ("random", 0.5))

#: A mean with its interval and count: ``(mean, low, high, n)``.
Interval = tuple[float, float, float, int]
T = TypeVar("T")


class LeftOut(Exception):
    """A figure, table or verdict the runs cannot give (its baseline is missing); the
    message says what is missing and what would give it."""


def unless_left_out(left_out: list[str], what: str, make: Callable[[], T]) -> T | None:
    """``make()``, or ``None`` with one line in ``left_out``: ``what``, and why (a :class:`LeftOut`)."""
    try:
        return make()
    except LeftOut as why:
        left_out.append(f"{what}: {why}")
        return None


def nonempty(table: pd.DataFrame, needs: str) -> pd.DataFrame:
    """``table``, or :class:`LeftOut` saying what it ``needs`` when it has no rows."""
    if table.empty:
        raise LeftOut(needs)
    return table


def require(df: pd.DataFrame, what: str, **values: object) -> pd.DataFrame:
    """The rows of ``df`` whose columns take the given values (``attacker="qclp"``); raise
    :class:`LeftOut` naming ``what`` needs them when there are none."""
    rows = df
    for column, value in values.items():
        rows = rows[rows[column] == value]
    if rows.empty:
        wanted = ", ".join(f"{column}={value}" for column, value in values.items())
        raise LeftOut(f"needs runs with {wanted} ({what}); these runs have none")
    return rows


@dataclass(frozen=True)
class Study:
    """A study's report, as the dispatcher (:func:`advirl.report.build_report`) sees it.

    Attributes:
        name: the study's name, in the report's README.
        order: the dispatcher asks the studies whether they apply in this order, lowest first.
        applies: whether the runs (:func:`advirl.report.runs.load_runs`) are this study's.
        write: ``write(runs, folder, left_out)`` writes the report's files into the folder and
            returns their paths; what the runs cannot give it leaves out, one line in
            ``left_out`` each (:func:`unless_left_out`). It builds from any runs it applies to.
        mixes_deployments: whether the study reports runs of several ``evaluator.deploy``
            apart (the others refuse such runs before they are asked).
    """

    name: str
    order: int
    applies: Callable[[pd.DataFrame], bool]
    write: Callable[[pd.DataFrame, Path, list[str]], list[Path]]
    mixes_deployments: bool = False


@dataclass
class Claim:
    """One row of a claims table: a claim, where and on which metric it was tested, the numbers, the verdict."""

    number: int
    claim: str
    world: str
    metric: str
    numbers: str
    verdict: str


def interval(values: pd.Series | np.ndarray) -> Interval:
    """Mean of per-seed values with its two-sided Student-t interval at :data:`LEVEL`:
    ``(mean, low, high, n)``, NaN values left out; the interval is NaN below two seeds."""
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


def fmt_interval(iv: Interval, digits: int = 2) -> str:
    """``mean [low, high]`` of an :func:`interval`."""
    mean, low, high, _ = iv
    return f"{mean:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def verdict_of(holds: list[bool], partly: bool | None = None) -> str:
    """``holds`` if every test holds, ``partly`` if some do (or as ``partly`` says), else
    ``does not hold``; ``not measured`` without tests."""
    if not holds:
        return "not measured"
    if all(holds):
        return "holds"
    return "partly" if (any(holds) if partly is None else partly) else "does not hold"


def world_stats(df: pd.DataFrame) -> dict[str, dict[str, float]]:
    """Per world: the clean (δ = 0) mean of each metric, and ``span`` = optimal − uniform."""
    out = {}
    for env, part in df.groupby("env"):
        clean = part[part.delta == 0].drop_duplicates("seed")
        out[env] = {m: float(clean[m].mean()) if len(clean) else float("nan") for m in METRICS}
        out[env]["span"] = float((part.return_optimal - part.return_uniform).mean())
    return out


def by_seed(df: pd.DataFrame, metric: str) -> pd.DataFrame:
    """``metric`` per (world, δ, ε, seed), one column per attacker, plus ``clean``: the
    seed's δ = 0 value, so that every comparison can be paired by seed."""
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


def per_group(df: pd.DataFrame, group: str = "learner") -> Iterator[tuple[str, str, float, str, pd.DataFrame]]:
    """``(world, value of group, span, metric, by_seed)`` for every world, value of the
    column ``group`` and metric: each group's points apart, so that its clean return is its own."""
    for (env, key), part in df.groupby(["env", group]):
        span = world_stats(part)[env]["span"]
        for metric in METRICS:
            yield env, key, span, metric, by_seed(part, metric)


def drop_table(df: pd.DataFrame, group: str = "learner", attackers: tuple[str, ...] = tuple(ATTACKERS)) -> pd.DataFrame:
    """Per (world, metric, ``group``, attacker, δ > 0, ε): the mean drop below the seed's clean
    return of its own group, with its interval (:func:`per_group`)."""
    rows = []
    for env, key, span, metric, seeds in per_group(df, group):
        for (delta, epsilon), cell in seeds.groupby(level=["delta", "epsilon"]):
            if delta == 0:
                continue
            for attacker in (a for a in attackers if a in cell):
                mean, low, high, n = interval(cell["clean"] - cell[attacker])
                rows.append(
                    {
                        "env": env,
                        "metric": metric,
                        group: key,
                        "attacker": attacker,
                        "delta": delta,
                        "epsilon": epsilon,
                        "clean": float(cell["clean"].mean()),
                        "mean_drop": mean,
                        "low": low,
                        "high": high,
                        "seeds": n,
                        "span": span,
                    }
                )
    return pd.DataFrame(rows)


def paired_intervals(seeds: pd.DataFrame, first: str, second: str) -> list[Interval]:
    """Per (δ > 0, ε) cell of a :func:`by_seed` table, the interval of the paired
    difference ``first − second`` of two attackers' returns."""
    poisoned = seeds[seeds.index.get_level_values("delta") > 0]
    return [interval(c[first] - c[second]) for _, c in poisoned.groupby(level=["delta", "epsilon"])]


def headline(seeds: pd.DataFrame, epsilon: float, span: float, prefix: str, cells: tuple = HEADLINE) -> dict:
    """The headline at one ε, from a :func:`by_seed` table: the drops of the two ``cells``
    ((attacker, δ) each, the poisoned one first), their paired difference and the verdict.
    It holds when the first drop is at least :data:`ABOUT` of the second, and holds
    *trivially* when the second is below :data:`MIN_DROP` of the world's span."""
    (mal, mal_delta), (rnd, rnd_delta) = cells
    deltas = seeds.index.get_level_values("delta")
    if not {mal_delta, rnd_delta} <= set(deltas):
        return {prefix + "verdict": "not measured (needs δ=0.1 and δ=0.5)"}
    at = {d: seeds.xs((d, epsilon), level=["delta", "epsilon"]) for d in (mal_delta, rnd_delta)}
    mal_drop = at[mal_delta]["clean"] - at[mal_delta][mal]
    rnd_drop = at[rnd_delta]["clean"] - at[rnd_delta][rnd]
    m, r = float(mal_drop.mean()), float(rnd_drop.mean())
    if np.isnan(m) or np.isnan(r):  # every point of a cell left out (a sampler's unmixed fits)
        return {prefix + "verdict": "not measured (no point of a headline cell is left)"}
    verdict = "holds" if m >= ABOUT * r else "does not hold"
    if m >= ABOUT * r and r < MIN_DROP * span:
        verdict += f" trivially (50% random data lowers it by under {MIN_DROP:.0%} of the span)"
    difference = interval(mal_drop.sub(rnd_drop).dropna())
    return {
        prefix + "malicious": m,
        prefix + "random": r,
        prefix + "difference": fmt_interval(difference),
        prefix + "verdict": verdict,
    }
