"""The scale study's figure and verdict, from the runs of ``+experiment=scale_grid``.

The thesis reads Four Rooms degrading more gracefully than CliffWorld as "complexity as a
partial defence". Open N×N grids ask the same of one world family as it grows. Returns
are put on one scale per world, the drop below the expert-only return as a share of
``optimal − uniform``:

    drop(seed) = mean over the δ > 0 cells of (clean(seed) − return) / (optimal − uniform),

with ``clean(seed)`` the seed's δ = 0 return. The verdict compares these per-seed drops
across sizes (different worlds, so unpaired): it *holds* if the mean malicious drop falls
at every step up in N and the largest grid's 95% interval lies below the smallest's,
*partly* if only one of the two is true.

The report is the thesis study's (:mod:`advirl.report.studies.thesis`), with
``fig_scale.png`` (drop against δ, one line per N, one panel per attacker, one row per
deployment metric) and the verdict rows of claim 7 in its ``claims.md``.
"""

from __future__ import annotations

import re
from itertools import pairwise
from pathlib import Path

import matplotlib.pyplot as plt
import pandas as pd

from advirl.report.stats import (
    ATTACKERS,
    METRICS,
    PALETTE,
    Claim,
    LeftOut,
    Study,
    fmt_interval,
    interval,
    normalised_drops,
    require,
    unless_left_out,
)
from advirl.report.studies import thesis

#: The ``env`` name of an open grid, as :func:`advirl.envs.open_grid` labels it.
OPEN_GRID = re.compile(r"open_grid(\d+)")


def grid_sizes(df: pd.DataFrame) -> dict[str, int]:
    """The open grids among the runs' worlds, by name, with their side N; empty unless
    every world is an open grid and there are at least two sizes."""
    matches = [OPEN_GRID.fullmatch(env) for env in df.env.unique()]
    sizes = {m.string: int(m.group(1)) for m in matches if m is not None}
    if len(sizes) < max(len(matches), 2):
        return {}
    return dict(sorted(sizes.items(), key=lambda kv: kv[1]))


def figure_scale(df: pd.DataFrame, world: dict, out: Path) -> Path:
    """Normalised drop against δ, one line per grid size (mean and 95% interval over seeds)."""
    sizes = grid_sizes(df)
    if not set(ATTACKERS) & set(df.attacker):
        raise LeftOut(f"needs runs of attacker={' or attacker='.join(ATTACKERS)}")
    fig, axes = plt.subplots(
        len(METRICS),
        len(ATTACKERS),
        figsize=(4.2 * len(ATTACKERS), 3.0 * len(METRICS)),
        sharex=True,
        sharey="row",
        squeeze=False,
        layout="constrained",
    )
    shades = plt.get_cmap("viridis")([i / max(len(sizes) - 1, 1) * 0.85 for i in range(len(sizes))])
    for row, metric in zip(axes, METRICS, strict=True):
        drops = normalised_drops(df, world, metric)
        for ax, (attacker, label) in zip(row, ATTACKERS.items(), strict=True):
            for (env, size), colour in zip(sizes.items(), shades, strict=True):
                if attacker not in drops:  # no runs of it
                    break
                ivs = drops.xs(env, level="env")[attacker].groupby(level="delta").apply(interval)
                deltas = list(ivs.index)
                ax.plot(deltas, [iv[0] for iv in ivs], marker="o", color=colour, label=f"N = {size}")
                ax.fill_between(deltas, [iv[1] for iv in ivs], [iv[2] for iv in ivs], color=colour, alpha=0.2, lw=0)
            ax.axhline(0.0, color="k", lw=0.8)
            ax.set_title(f"{label} data ({metric})", fontsize=9, color=PALETTE[label])
            ax.set_xlabel("δ")
        row[0].set_ylabel("drop / (optimal − uniform)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Open N×N grids: drop below the expert-only return (mean, 95% interval over seeds)")
    path = out / "fig_scale.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def scale_claims(df: pd.DataFrame, world: dict) -> list[Claim]:
    """Claim 7, per metric: the malicious drop shrinks as the grid grows."""
    sizes = grid_sizes(df)
    require(df, "claim 7 is about the malicious drop", attacker="qclp")
    require(df, "the drop is below the expert-only return", delta=0.0)
    out = []
    for metric in METRICS:
        malicious = normalised_drops(df, world, metric)["qclp"]
        ivs = {env: interval(malicious.xs(env, level="env").groupby(level="seed").mean()) for env in sizes}
        falls = all(later[0] < earlier[0] for earlier, later in pairwise(ivs.values()))
        first, *_, last = ivs.values()
        separated = last[2] < first[1]
        verdict = "holds" if falls and separated else ("partly" if falls or separated else "does not hold")
        numbers = "mean normalised malicious drop over δ > 0, mean [95% interval over seeds]: " + ", ".join(
            f"N = {size} {fmt_interval(ivs[env], 3)}" for env, size in sizes.items()
        )
        out.append(
            Claim(
                7,
                "complexity as a partial defence: the drop shrinks as N grows",
                "open grids",
                metric,
                numbers,
                verdict,
            )
        )
    return out


def extension(df: pd.DataFrame, world: dict, out: Path, left_out: list[str]) -> tuple[list[Path], list[Claim]]:
    """The scale study's figure and claim, added to the thesis report (left out, one line
    in ``left_out``, without runs of the QCLP or of the random baseline)."""
    figure = unless_left_out(left_out, "fig_scale", lambda: figure_scale(df, world, out))
    claims = unless_left_out(left_out, "claim 7 (the drop shrinks as N grows)", lambda: scale_claims(df, world))
    return [figure] if figure is not None else [], claims or []


#: Open grids of several sizes (``+experiment=scale_grid``): the thesis report and claim 7.
STUDY = Study(
    name="scale",
    order=90,
    applies=lambda df: bool(grid_sizes(df)),
    write=lambda df, out, left_out: thesis.write(df, out, left_out, extension),
)
