"""Annotated per-run figures (matplotlib, Agg backend), drawn from a point's arrays."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap, Normalize, PowerNorm

from advirl.mdp import GridInfo
from advirl.snapshot import KIND_COLOURS, PointArrays


def draw_world(ax: plt.Axes, grid: GridInfo, title: str) -> None:
    """The grid map: walls, floor, start S, goal G, cliff C and hazard B."""
    kinds = list(KIND_COLOURS)
    codes = np.array([[kinds.index(c) for c in row] for row in grid.layout])
    ax.imshow(codes, cmap=ListedColormap(list(KIND_COLOURS.values())), vmin=0, vmax=len(kinds) - 1)
    for r, row in enumerate(grid.layout):
        for c, ch in enumerate(row):
            if ch in "SGCB":
                ax.text(c, r, ch, ha="center", va="center", fontsize=8, weight="bold")
    _finish(ax, title)


def draw_values(
    ax: plt.Axes, grid: GridInfo, values: np.ndarray, title: str, cmap: str = "viridis", norm: Normalize | None = None
) -> None:
    """A per-state vector as a heatmap on the grid (walls blank); the title gives its range.

    No colour bar: its tick labels would cost more to render than the rest of the panel.
    """
    ax.imshow(grid.to_grid(values), cmap=cmap, norm=norm)
    _finish(ax, f"{title}\n[{np.min(values):.3g}, {np.max(values):.3g}]")


def point_figure(arrays: PointArrays) -> plt.Figure:
    """One experiment point at a glance, in one image.

    Panels: the world map; true and learned reward, centred on zero (blue negative, red
    positive); the visitation of the expert, the adversary and the deployed policy on one
    shared square-root colour scale, so that paths stay visible beside an absorbing goal;
    the learner's objective per iteration.
    """
    grid, visits = arrays.grid, arrays.visits
    top = max(v.max() for v in visits.values())
    panels = 4 + len(visits)
    cols = 4
    rows = -(-panels // cols)
    height, width = grid.shape
    size = 2.4 if height > 8 else 1.8
    aspect = max(width / height, 0.8)
    fig, axes = plt.subplots(
        rows, cols, figsize=(cols * size * aspect, rows * size * 1.15), squeeze=False, layout="constrained"
    )
    axes = axes.ravel()
    draw_world(axes[0], grid, arrays.name)
    rewards = [(axes[1], arrays.reward, "true reward r"), (axes[2], arrays.learned_reward, "learned reward r̂")]
    for ax, values, title in rewards:
        bound = max(np.abs(values).max(), 1e-12)
        draw_values(ax, grid, values, title, cmap="coolwarm", norm=Normalize(-bound, bound))
    for ax, (name, v) in zip(axes[3 : 3 + len(visits)], visits.items(), strict=True):
        draw_values(ax, grid, v, f"{name} visits", cmap="magma", norm=PowerNorm(0.5, 0.0, top))
    ax = axes[3 + len(visits)]
    ax.plot(np.arange(len(arrays.trace)), arrays.trace)
    ax.set_title("the learner's trace (objective, distance or log posterior)", fontsize=9)
    ax.set_xlabel("iteration", fontsize=8)
    ax.tick_params(labelsize=7)
    for ax in axes[panels:]:
        ax.set_visible(False)
    return fig


def _finish(ax: plt.Axes, title: str) -> None:
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
