"""What a point's figures are drawn from: a few arrays, a compact picture of them, an npz file.

A sweep logs, for every run, the arrays (``figures/point.npz``) and a compact picture
drawn straight from them (``figures/compact.png``): six panels side by side, each one
pixel block per grid cell, with no text, in a few milliseconds. Left to right: the world
(wall, floor, start, goal, cliff, hazard in the colours of :data:`KIND_COLOURS`), the
true reward and the learned reward (blue negative, red positive, centred on zero, each
on its own scale), and the expected visits of the expert, the adversary and the deployed
policy (magma, one shared square-root scale). The full annotated matplotlib figure
(:func:`advirl.plots.point_figure`) is drawn from the same arrays, for single runs, or for
any run later with ``python scripts/figure.py RUN_ID``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from advirl.mdp import GridInfo
from advirl.planning import expected_visits

if TYPE_CHECKING:
    from advirl.experiment import PointResult

#: Colour of each cell kind, shared by the compact picture and the matplotlib figures.
KIND_COLOURS = {"#": "#404040", ".": "#f4f4f4", "S": "#4c9be8", "G": "#3cb371", "C": "#e05c5c", "B": "#f0a040"}
VISITED = ("expert", "adversary", "deployed")
#: Pixels per grid cell in the compact picture (at least), and between panels.
CELL_PIXELS = 96
GAP = 2


@dataclass(frozen=True)
class PointArrays:
    """The arrays behind a point's figures.

    Attributes:
        name: the world's name.
        grid: the map and each state's ``(row, col)``.
        reward: the true reward ``r(s)``.
        learned_reward: ``r̂(s) = φ(s)ᵀŵ``.
        visits: expected visits ``Σ_t D_t(s)`` of the expert, the adversary and the deployed policy.
        trace: the learner's objective per iteration.
    """

    name: str
    grid: GridInfo
    reward: np.ndarray
    learned_reward: np.ndarray
    visits: dict[str, np.ndarray]
    trace: np.ndarray

    @staticmethod
    def of(point: PointResult) -> PointArrays:
        mdp = point.mdp
        if mdp.grid is None:
            raise ValueError(f"{mdp.name}: not a grid world, so it has no map to draw")
        demos = point.demos
        deployed = expected_visits(mdp, point.deployed_policy)
        visits = dict(zip(VISITED, (demos.expert_visits, demos.adversary_visits, deployed), strict=True))
        return PointArrays(
            mdp.name, mdp.grid, mdp.reward, point.learned.reward, visits, np.asarray(point.learned.trace)
        )

    def save(self, path: str | Path) -> None:
        """Write the arrays as an ``.npz`` file (loadable without advirl: plain arrays and strings)."""
        arrays: dict[str, np.ndarray] = {
            "name": np.array(self.name), "layout": np.array(self.grid.layout), "cells": self.grid.cells,
            "reward": self.reward, "learned_reward": self.learned_reward, "trace": self.trace,
        }  # fmt: skip
        arrays |= {f"visits_{k}": v for k, v in self.visits.items()}
        np.savez_compressed(path, **arrays)  # type: ignore[arg-type]

    @staticmethod
    def load(path: str | Path) -> PointArrays:
        with np.load(path) as f:
            grid = GridInfo(layout=tuple(str(r) for r in f["layout"]), cells=f["cells"])
            visits = {k: f[f"visits_{k}"] for k in VISITED}
            return PointArrays(str(f["name"]), grid, f["reward"], f["learned_reward"], visits, f["trace"])


def _hex_rgb(colour: str) -> tuple[int, int, int]:
    return int(colour[1:3], 16), int(colour[3:5], 16), int(colour[5:7], 16)


_KINDS = list(KIND_COLOURS)
_KIND_RGB = np.array([_hex_rgb(c) for c in KIND_COLOURS.values()], dtype=np.uint8)
_WALL_RGB = _KIND_RGB[_KINDS.index("#")]


def _panel(grid: GridInfo, rgb: np.ndarray) -> np.ndarray:
    """Per-state colours ``(S, 3)`` onto the ``(rows, cols, 3)`` grid, walls dark."""
    image = np.broadcast_to(_WALL_RGB, (*grid.shape, 3)).copy()
    image[grid.cells[:, 0], grid.cells[:, 1]] = rgb
    return image


def _colour(values: np.ndarray, cmap: str, low: float, high: float) -> np.ndarray:
    from matplotlib import colormaps

    scaled = np.clip((values - low) / (high - low), 0.0, 1.0) if high > low else np.full_like(values, 0.5)
    return colormaps[cmap](scaled, bytes=True)[:, :3]


def compact_image(arrays: PointArrays) -> np.ndarray:
    """The six panels as one ``(H, W, 3)`` uint8 image (see the module docstring)."""
    grid = arrays.grid
    world = np.array([[_KINDS.index(c) for c in row] for row in grid.layout])
    panels = [_KIND_RGB[world]]
    for values in (arrays.reward, arrays.learned_reward):
        bound = max(float(np.abs(values).max()), 1e-12)
        panels.append(_panel(grid, _colour(values, "coolwarm", -bound, bound)))
    top = max(float(v.max()) for v in arrays.visits.values())
    panels += [_panel(grid, _colour(np.sqrt(arrays.visits[k]), "magma", 0.0, np.sqrt(top))) for k in VISITED]
    scale = max(1, -(-CELL_PIXELS // max(grid.shape)))
    blocks = [np.repeat(np.repeat(p, scale, axis=0), scale, axis=1) for p in panels]
    gap = np.full((blocks[0].shape[0], GAP, 3), 255, dtype=np.uint8)
    return np.concatenate([part for block in blocks for part in (block, gap)][:-1], axis=1)
