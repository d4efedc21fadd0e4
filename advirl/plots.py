"""Per-run figures (matplotlib, Agg backend): the world, rewards, and state visitation."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import ListedColormap, Normalize, PowerNorm

from advirl.mdp import GridInfo, TabularMDP
from advirl.planning import occupancy

#: Drawing order and colour of each cell kind.
KIND_COLOURS = {"#": "#404040", ".": "#f4f4f4", "S": "#4c9be8", "G": "#3cb371", "C": "#e05c5c", "B": "#f0a040"}


def draw_world(ax: plt.Axes, mdp: TabularMDP, title: str | None = None) -> None:
    """The grid map: walls, floor, start S, goal G, cliff C and hazard B."""
    layout = _grid(mdp).layout
    kinds = list(KIND_COLOURS)
    codes = np.array([[kinds.index(c) for c in row] for row in layout])
    ax.imshow(codes, cmap=ListedColormap(list(KIND_COLOURS.values())), vmin=0, vmax=len(kinds) - 1)
    for r, row in enumerate(layout):
        for c, ch in enumerate(row):
            if ch in "SGCB":
                ax.text(c, r, ch, ha="center", va="center", fontsize=8, weight="bold")
    _finish(ax, title or f"{mdp.name}")


def draw_values(
    ax: plt.Axes, mdp: TabularMDP, values: np.ndarray, title: str, cmap: str = "viridis", norm: Normalize | None = None
) -> None:
    """A per-state vector as a heatmap on the grid (walls blank); the title gives its range.

    No colour bar: its tick labels would cost more to render than the rest of the
    panel, and a sweep draws thousands of these.
    """
    ax.imshow(_grid(mdp).to_grid(values), cmap=cmap, norm=norm)
    _finish(ax, f"{title}\n[{np.min(values):.3g}, {np.max(values):.3g}]")


def visitation(mdp: TabularMDP, policy: np.ndarray) -> np.ndarray:
    """Expected visits per state over the episode, ``Σ_t D_t(s)``."""
    return occupancy(mdp, policy)[0].sum(axis=0)


def point_figure(
    mdp: TabularMDP, learned_reward: np.ndarray, policies: dict[str, np.ndarray], trace: list[float]
) -> plt.Figure:
    """One experiment point at a glance, in one image (one render is what a sweep can afford).

    Panels: the world map; true and learned reward, centred on zero (blue negative, red
    positive); the visitation of each named policy on one shared square-root colour
    scale, so that paths stay visible beside an absorbing goal; the learner's objective.
    """
    visits = {name: visitation(mdp, policy) for name, policy in policies.items()}
    top = max(v.max() for v in visits.values())
    panels = 4 + len(visits)
    cols = 4
    rows = -(-panels // cols)
    height, width = _grid(mdp).shape
    size = 2.4 if height > 8 else 1.8
    aspect = max(width / height, 0.8)
    fig, axes = plt.subplots(
        rows, cols, figsize=(cols * size * aspect, rows * size * 1.15), squeeze=False, layout="constrained"
    )
    axes = axes.ravel()
    draw_world(axes[0], mdp)
    for ax, values, title in [(axes[1], mdp.reward, "true reward r"), (axes[2], learned_reward, "learned reward r̂")]:
        bound = max(np.abs(values).max(), 1e-12)
        draw_values(ax, mdp, values, title, cmap="coolwarm", norm=Normalize(-bound, bound))
    for ax, (name, v) in zip(axes[3 : 3 + len(visits)], visits.items(), strict=True):
        draw_values(ax, mdp, v, f"{name} visits", cmap="magma", norm=PowerNorm(0.5, 0.0, top))
    ax = axes[3 + len(visits)]
    ax.plot(np.arange(len(trace)), trace)
    ax.set_title("MaxEnt IRL objective L(ŵ)", fontsize=9)
    ax.set_xlabel("iteration", fontsize=8)
    ax.tick_params(labelsize=7)
    for ax in axes[panels:]:
        ax.set_visible(False)
    return fig


def _grid(mdp: TabularMDP) -> GridInfo:
    if mdp.grid is None:
        raise ValueError(f"{mdp.name}: not a grid world, so it has no map to draw")
    return mdp.grid


def _finish(ax: plt.Axes, title: str) -> None:
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
