"""Per-run figures (matplotlib, Agg backend): the world, rewards, and state visitation."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.colors import ListedColormap  # noqa: E402

from advirl.mdp import TabularMDP  # noqa: E402
from advirl.planning import occupancy  # noqa: E402

#: Drawing order and colour of each cell kind.
KIND_COLOURS = {"#": "#404040", ".": "#f4f4f4", "S": "#4c9be8", "G": "#3cb371", "C": "#e05c5c", "B": "#f0a040"}


def draw_world(ax: plt.Axes, mdp: TabularMDP, title: str | None = None) -> None:
    """The grid map: walls, floor, start S, goal G, cliff C and hazard B."""
    layout = mdp.grid.layout
    kinds = list(KIND_COLOURS)
    codes = np.array([[kinds.index(c) for c in row] for row in layout])
    ax.imshow(codes, cmap=ListedColormap(list(KIND_COLOURS.values())), vmin=0, vmax=len(kinds) - 1)
    for r, row in enumerate(layout):
        for c, ch in enumerate(row):
            if ch in "SGCB":
                ax.text(c, r, ch, ha="center", va="center", fontsize=8, weight="bold")
    _finish(ax, title or f"{mdp.name}")


def draw_values(ax: plt.Axes, mdp: TabularMDP, values: np.ndarray, title: str, cmap: str = "viridis") -> None:
    """A per-state vector as a heatmap on the grid (walls blank)."""
    im = ax.imshow(mdp.grid.to_grid(values), cmap=cmap)
    plt.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
    _finish(ax, title)


def visitation(mdp: TabularMDP, policy: np.ndarray) -> np.ndarray:
    """Expected visits per state over the episode, ``Σ_t D_t(s)``."""
    return occupancy(mdp, policy)[0].sum(axis=0)


def point_figure(mdp: TabularMDP, learned_reward: np.ndarray, policies: dict[str, np.ndarray]) -> plt.Figure:
    """World map, true and learned reward, and the visitation of each named policy."""
    n = 3 + len(policies)
    cols = 3
    rows = -(-n // cols)
    scale = 3.2 if mdp.grid.shape[0] > 8 else 2.6
    fig, axes = plt.subplots(rows, cols, figsize=(cols * scale * 1.25, rows * scale), squeeze=False)
    axes = axes.ravel()
    draw_world(axes[0], mdp)
    draw_values(axes[1], mdp, mdp.reward, "true reward r", cmap="coolwarm")
    draw_values(axes[2], mdp, learned_reward, "learned reward r̂", cmap="coolwarm")
    for ax, (name, policy) in zip(axes[3:], policies.items()):
        draw_values(ax, mdp, visitation(mdp, policy), f"{name} visits", cmap="magma")
    for ax in axes[n:]:
        ax.set_visible(False)
    fig.tight_layout()
    return fig


def convergence_figure(trace: list[float]) -> plt.Figure:
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot(np.arange(len(trace)), trace)
    ax.set(xlabel="iteration", ylabel="log-likelihood L(ŵ)", title="MaxEnt IRL convergence")
    fig.tight_layout()
    return fig


def _finish(ax: plt.Axes, title: str) -> None:
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
