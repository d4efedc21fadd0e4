"""What a point's figures are drawn from: a few arrays, a compact picture of them, an npz file.

A sweep logs, for every run, the arrays (``figures/point.npz``) and a compact picture
drawn straight from them (``figures/compact.png``), made to be read at 100% in the MLflow
UI: six titled panels in two rows, each grid cell a block of at least :data:`MIN_CELL`
pixels. Top: the world (wall, floor, start, goal, cliff, hazard in the colours of
:data:`KIND_COLOURS`, with a legend of the kinds its map holds), the true reward (blue
negative, red positive, centred on zero) and the learned reward (the same colours from
its low to its high end, not centred on zero, since a constant shift changes no policy
when every episode makes ``T`` steps; its ends are the central :data:`SPREAD` of its cells'
values, so that a few cells a fit pushes to its weight bound are clipped, which the bar's
ends mark with ``<`` and ``>``, rather than flattening every other cell); bottom: the
expected visits of the expert, the adversary and the deployed policy (magma, one shared
square-root scale). Each heat map has a colour bar with its range, walls are dark grey,
and the start and goal cells are outlined and lettered on every panel. It is a palette
image (one byte a pixel: coolwarm and magma in :data:`LEVELS` steps each), which keeps it
to a few milliseconds and ~10 kB for Four Rooms. The full annotated matplotlib figure
(:func:`advirl.plots.point_figure`) is drawn from the same arrays, for single runs, or for
any run later with ``python scripts/figure.py RUN_ID``.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from advirl.mdp import CELL_KINDS, GridInfo
from advirl.planning import expected_visits

if TYPE_CHECKING:
    from advirl.experiment import PointResult

#: Colour of each cell kind, shared by the compact picture and the matplotlib figures.
KIND_COLOURS = {"#": "#404040", ".": "#f4f4f4", "S": "#4c9be8", "G": "#3cb371", "C": "#e05c5c", "B": "#f0a040"}
VISITED = ("expert", "adversary", "deployed")
#: Pixels per grid cell in the compact picture, at least (worlds of up to 40 cells a side).
MIN_CELL = 12
#: A panel's side in pixels: at least (a small world's cells grow), at most (where 12-pixel
#: cells would make it larger).
MIN_PANEL, MAX_PANEL = 150, 480
#: Colour steps of each heat map's scale.
LEVELS = 96
#: The learned reward's colour scale spans this central share of its cells' values.
SPREAD = 0.95
#: Heights of a panel's title and colour bar, and the margin around panels, in pixels.
TITLE, BAR, PAD = 15, 24, 8
TITLES = ("world", "true reward", "learned reward", "expert visits", "adversary visits", "deployed visits")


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
            "name": np.array(self.name),
            "layout": np.array(self.grid.layout),
            "cells": self.grid.cells,
            "reward": self.reward,
            "learned_reward": self.learned_reward,
            "trace": self.trace,
        }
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
#: The palette: the cell kinds, white, black, a grey for labels, then each colour scale.
_WHITE, _BLACK, _GREY = len(_KINDS), len(_KINDS) + 1, len(_KINDS) + 2
_COOLWARM, _MAGMA = len(_KINDS) + 3, len(_KINDS) + 3 + LEVELS


@functools.cache
def _palette() -> list[int]:
    from matplotlib import colormaps

    steps = np.linspace(0.0, 1.0, LEVELS)
    colours = np.concatenate(
        [
            np.array([_hex_rgb(c) for c in KIND_COLOURS.values()]),
            [[255, 255, 255], [0, 0, 0], [80, 80, 80]],
            colormaps["coolwarm"](steps, bytes=True)[:, :3],
            colormaps["magma"](steps, bytes=True)[:, :3],
        ]
    )
    return [int(v) for v in colours.astype(np.uint8).ravel()]


@functools.cache
def _font() -> Any:
    from PIL import ImageFont

    return ImageFont.load_default(size=11)


@functools.lru_cache(maxsize=1024)
def _glyphs(text: str) -> np.ndarray:
    """``text`` rendered once, as a boolean mask (a palette image has no partial ink)."""
    from PIL import Image, ImageDraw

    _, _, right, bottom = _font().getbbox(text)
    image = Image.new("L", (max(right, 1), max(bottom, 1)))
    ImageDraw.Draw(image).text((0, 0), text, fill=255, font=_font())
    return np.asarray(image) > 70  # thin strokes (a minus sign) keep a pixel


def _write(canvas: np.ndarray, text: str, x: float, y: float, ink: int, anchor: str = "la") -> None:
    """Ink ``text`` into ``canvas`` with its left (``l``), middle (``m``) or right (``r``)
    edge at ``x``, and its top (``a``) or middle (``m``) at ``y``."""
    mask = _glyphs(text)
    height, width = mask.shape
    left = round(x - {"l": 0.0, "m": width / 2, "r": width}[anchor[0]])
    top = round(y - {"a": 0.0, "m": height / 2}[anchor[1]])
    box = canvas[max(top, 0) : top + height, max(left, 0) : left + width]
    box[mask[max(-top, 0) : max(-top, 0) + box.shape[0], max(-left, 0) : max(-left, 0) + box.shape[1]]] = ink


def _outline(canvas: np.ndarray, top: int, left: int, size: int, ink: int) -> None:
    canvas[top, left : left + size] = canvas[top + size - 1, left : left + size] = ink
    canvas[top : top + size, left] = canvas[top : top + size, left + size - 1] = ink


def _levels(values: np.ndarray, low: float, high: float) -> np.ndarray:
    scaled = np.clip((values - low) / (high - low), 0.0, 1.0) if high > low else np.full_like(values, 0.5)
    return np.rint(scaled * (LEVELS - 1)).astype(np.uint8)


@dataclass(frozen=True)
class Layout:
    """Where the compact picture puts things: ``scale`` pixels a cell, each panel's top-left
    pixel ``(y, x)`` (the grid, below its title), and the picture's size ``(height, width)``."""

    scale: int
    origins: tuple[tuple[int, int], ...]
    size: tuple[int, int]

    @staticmethod
    def of(grid: GridInfo) -> Layout:
        rows, cols = grid.shape
        side = max(rows, cols)
        scale = max(1, min(max(MIN_CELL, -(-MIN_PANEL // side)), MAX_PANEL // side))
        width, height = cols * scale + PAD, TITLE + rows * scale + BAR + PAD
        origins = tuple((PAD + (i // 3) * height + TITLE, PAD + (i % 3) * width) for i in range(6))
        return Layout(scale, origins, (2 * height + PAD, 3 * width + PAD))


def compact_picture(arrays: PointArrays) -> Any:
    """The six panels as a palette ``PIL.Image`` (see the module docstring)."""
    from PIL import Image

    grid = arrays.grid
    rows, cols = grid.shape
    layout = Layout.of(grid)
    scale = layout.scale
    world = np.array([[_KINDS.index(c) for c in row] for row in grid.layout], dtype=np.uint8)

    def heat(values: np.ndarray, offset: int, low: float, high: float) -> np.ndarray:
        panel = np.full(grid.shape, _KINDS.index("#"), dtype=np.uint8)
        panel[grid.cells[:, 0], grid.cells[:, 1]] = offset + _levels(values, low, high)
        return panel

    bound = max(float(np.abs(arrays.reward).max()), 1e-12)
    learned = learned_range(arrays.learned_reward)
    top = max(float(v.max()) for v in arrays.visits.values())
    panels = [world, heat(arrays.reward, _COOLWARM, -bound, bound), heat(arrays.learned_reward, _COOLWARM, *learned)]
    panels += [heat(np.sqrt(arrays.visits[k]), _MAGMA, 0.0, np.sqrt(top)) for k in VISITED]
    ranges = [None, (_COOLWARM, -bound, bound), (_COOLWARM, *learned)] + [(_MAGMA, 0.0, top)] * 3
    canvas = np.full(layout.size, _WHITE, dtype=np.uint8)
    ph, pw = rows * scale, cols * scale
    ramp = (np.arange(pw) * LEVELS // max(pw, 1)).astype(np.uint8)
    for (y, x), panel, bar in zip(layout.origins, panels, ranges, strict=True):
        canvas[y : y + ph, x : x + pw] = np.repeat(np.repeat(panel, scale, axis=0), scale, axis=1)
        if bar is not None:
            canvas[y + ph + 3 : y + ph + 9, x : x + pw] = bar[0] + ramp
    marked = [(r, c, ch) for r, row in enumerate(grid.layout) for c, ch in enumerate(row) if ch in "SG"]
    for i, ((y, x), bar) in enumerate(zip(layout.origins, ranges, strict=True)):
        _write(canvas, TITLES[i], x, y - TITLE + 2, _BLACK)
        if bar is not None:
            values = arrays.learned_reward if i == 2 else None  # clipped ends say so
            below = "<" if values is not None and values.min() < bar[1] else ""
            above = ">" if values is not None and values.max() > bar[2] else ""
            _write(canvas, f"{below}{bar[1]:.3g}", x, y + ph + 11, _GREY)
            _write(canvas, f"{above}{bar[2]:.3g}", x + pw, y + ph + 11, _GREY, "ra")
            if bar[0] == _MAGMA:
                _write(canvas, "square-root scale", x + pw / 2, y + ph + 11, _GREY, "ma")
        else:
            _legend(canvas, grid, x, y + ph + 2, pw)
        for r, c, ch in marked:  # outlined and lettered, in the colour that reads on the cell
            top, left = y + r * scale, x + c * scale
            ink = _BLACK if _light(int(canvas[top + scale // 2, left + scale // 2])) else _WHITE
            _outline(canvas, top, left, scale, ink)
            if scale >= 10:
                _write(canvas, ch, left + scale / 2, top + scale / 2, ink, "mm")
    picture = Image.fromarray(canvas, mode="P")
    picture.putpalette(_palette())
    return picture


def learned_range(values: np.ndarray) -> tuple[float, float]:
    """The learned reward panel's colour range: the central :data:`SPREAD` of its values
    (module docstring); around a constant reward, ±1e-12."""
    low, high = (float(q) for q in np.quantile(values, [(1 - SPREAD) / 2, (1 + SPREAD) / 2], method="nearest"))
    return (low, high) if high > low else (low - 1e-12, low + 1e-12)


def _legend(canvas: np.ndarray, grid: GridInfo, x: int, y: int, width: int) -> None:
    """A swatch and the name of each cell kind the map holds, in rows of at most ``width``
    pixels, two rows at most (the band below a panel); a map too narrow for the names gets
    each kind's map character instead."""
    present = [(kind, name) for kind, name in CELL_KINDS.items() if any(kind in row for row in grid.layout)]
    rows = 1 + sum(1 for _ in _wrapped([10 + _glyphs(n).shape[1] + 8 for _, n in present], width))
    if rows > 2:
        present = [(kind, kind) for kind, _ in present]
    left, top = x, y
    for kind, name in present:
        item = 10 + _glyphs(name).shape[1] + 8
        if left > x and left + item - 8 > x + width:
            left, top = x, top + 12
        canvas[top + 2 : top + 10, left : left + 8] = _KINDS.index(kind)
        _outline(canvas, top + 2, left, 8, _GREY)
        _write(canvas, name, left + 10, top, _GREY)
        left += item


def _wrapped(items: list[int], width: int) -> list[int]:
    """Where a row of items of these widths breaks, laid out as :func:`_legend` does."""
    breaks, used = [], 0
    for i, item in enumerate(items):
        if used and used + item - 8 > width:
            breaks.append(i)
            used = 0
        used += item
    return breaks


def _light(index: int) -> bool:
    """Whether palette colour ``index`` is light (black reads on it)."""
    r, g, b = _palette()[3 * index : 3 * index + 3]
    return 0.299 * r + 0.587 * g + 0.114 * b > 140


def compact_image(arrays: PointArrays) -> np.ndarray:
    """The compact picture's pixels, ``(H, W, 3)`` uint8."""
    return np.asarray(compact_picture(arrays).convert("RGB"))
