"""Build a :class:`~advirl.mdp.TabularMDP` from an ASCII map.

A layout is data: a rectangle of the characters in :data:`advirl.mdp.CELL_KINDS`
(``#`` wall, ``.`` floor, ``S`` start, ``G`` goal, ``C`` cliff, ``B`` hazard). Every
non-wall cell is a state, numbered in row-major order. An action is a list of
``(probability, (drow, dcol))`` outcomes; a move is clamped to the grid, and a move
into a wall leaves the agent where it was.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterable, Mapping, Sequence
from importlib import resources
from pathlib import Path

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order

from advirl.mdp import CELL_KINDS, GridInfo, TabularMDP, summed_over_actions


def parse_layout(layout: str | Sequence[str]) -> tuple[str, ...]:
    """Split and check an ASCII map.

    Raises:
        ValueError: ragged rows, unknown characters, not exactly one ``S``, or no ``G``.
    """
    rows = layout.strip("\n").splitlines() if isinstance(layout, str) else list(layout)
    rows = [r.rstrip() for r in rows]
    if not rows or not rows[0]:
        raise ValueError("layout: the map is empty")
    for i, row in enumerate(rows):
        if len(row) != len(rows[0]):
            raise ValueError(
                f"layout: row {i} has {len(row)} characters but row 0 has {len(rows[0])}; "
                "every row of the map must have the same width"
            )
        unknown = sorted(set(row) - set(CELL_KINDS))
        if unknown:
            raise ValueError(f"layout: row {i} holds unknown characters {unknown}; allowed are {sorted(CELL_KINDS)}")
    n_start = sum(row.count("S") for row in rows)
    if n_start != 1:
        raise ValueError(f"layout: needs exactly one start cell 'S', found {n_start}")
    if not any("G" in row for row in rows):
        raise ValueError("layout: needs at least one goal cell 'G'")
    return tuple(rows)


def load_layout(spec: str) -> tuple[str, ...]:
    """Read a layout given inline (it holds a newline), by packaged name, or by file path.

    The file is read as text and parsed as data; nothing in it is executed.
    """
    if "\n" in spec:
        return parse_layout(spec)
    packaged = resources.files("advirl.envs").joinpath("layouts", f"{spec}.txt")
    if packaged.is_file():
        return parse_layout(packaged.read_text())
    path = Path(spec).expanduser()
    if not path.is_file():
        names = sorted(
            p.name.removesuffix(".txt") for p in resources.files("advirl.envs").joinpath("layouts").iterdir()
        )
        raise ValueError(f"layout: {spec!r} is neither a packaged layout {names} nor a readable file")
    return parse_layout(path.read_text())


def layout_name(spec: str) -> str:
    """The world's name for a layout spec: a packaged layout keeps its name, a map file
    takes its file's stem (with a content hash when the stem is a packaged layout's name,
    so a user's ``fourrooms.txt`` is never taken for Four Rooms), inline text is ``gridworld``."""
    if "\n" in spec:
        return "gridworld"
    layouts = resources.files("advirl.envs").joinpath("layouts")
    if layouts.joinpath(f"{spec}.txt").is_file():
        return spec
    path = Path(spec).expanduser()
    if layouts.joinpath(f"{path.stem}.txt").is_file():
        digest = hashlib.sha256(path.read_bytes()).hexdigest()[:8] if path.is_file() else "missing"
        return f"{path.stem}-{digest}"
    return path.stem


def grid_mdp(
    layout: str | Sequence[str],
    actions: Sequence[Sequence[tuple[float, tuple[int, int]]]],
    rewards: Mapping[str, float],
    horizon: int,
    absorbing: Iterable[str] = (),
    discount: float = 1.0,
    name: str = "grid",
) -> TabularMDP:
    """Compile an ASCII map and an action model into a tabular MDP.

    Args:
        layout: the map (see :func:`parse_layout`).
        actions: for each action, its outcomes as ``(probability, (drow, dcol))``.
        rewards: reward of each non-wall cell kind present in the map, keyed by its
            character (``"."``, ``"S"``, ``"G"``, ``"C"``, ``"B"``).
        horizon: episode length ``T``.
        absorbing: cell characters whose every action stays put (e.g. ``"G"``).
        discount: ``γ``.
        name: label of the world.

    Features are one-hot (``φ = I``), so ``w*`` is the reward table.

    Raises:
        ValueError: a bad map, a missing reward, or a goal the start cannot reach.
    """
    rows = parse_layout(layout)
    kinds = np.array([list(r) for r in rows])
    cells = np.argwhere(kinds != "#")
    S = len(cells)
    ids = np.full(kinds.shape, -1)
    ids[cells[:, 0], cells[:, 1]] = np.arange(S)
    cell_kind = kinds[cells[:, 0], cells[:, 1]]

    missing = sorted(set(cell_kind) - set(rewards))
    if missing:
        raise ValueError(f"rewards: no reward given for cell kinds {missing}")

    A = len(actions)
    K = max(len(outcomes) for outcomes in actions)
    probs = np.zeros((A, K))
    moves = np.zeros((A, K, 2), dtype=int)
    for a, outcomes in enumerate(actions):
        for k, (p, move) in enumerate(outcomes):
            probs[a, k], moves[a, k] = p, move
    if np.any(probs < 0) or not np.allclose(probs.sum(axis=1), 1.0):
        raise ValueError(
            f"actions: outcome probabilities must be >= 0 and sum to 1 per action, got {probs.sum(axis=1)}"
        )

    target = cells[:, None, None, :] + moves[None]  # (S, A, K, 2)
    target[..., 0] = target[..., 0].clip(0, kinds.shape[0] - 1)
    target[..., 1] = target[..., 1].clip(0, kinds.shape[1] - 1)
    nxt = ids[target[..., 0], target[..., 1]]
    nxt = np.where(nxt < 0, np.arange(S)[:, None, None], nxt)  # into a wall: stay put
    absorbing_states = np.isin(cell_kind, list(absorbing))
    nxt[absorbing_states] = np.flatnonzero(absorbing_states)[:, None, None]
    stay = np.eye(1, K)[0]  # an absorbing state's every action stays, with probability exactly 1
    weight = np.where(absorbing_states[:, None, None], stay, probs[None])
    source = np.broadcast_to(np.arange(S * A).reshape(S, A, 1), nxt.shape)
    # Row s·A + a of P(s' | s, a); outcomes that land in one cell add up.
    P = sp.csr_matrix((weight.ravel(), (source.ravel(), nxt.ravel())), shape=(S * A, S))

    start = int(np.flatnonzero(cell_kind == "S")[0])
    reachable = breadth_first_order(summed_over_actions(P), start, directed=True, return_predecessors=False)
    if not np.isin(np.flatnonzero(cell_kind == "G"), reachable).any():
        raise ValueError("layout: no goal cell 'G' can be reached from the start 'S'")

    reward = np.array([rewards[k] for k in cell_kind], dtype=float)
    initial = np.zeros(S)
    initial[start] = 1.0
    return TabularMDP(
        transitions=P,
        initial=initial,
        horizon=horizon,
        features=np.eye(S),
        reward_weights=reward,
        discount=discount,
        grid=GridInfo(layout=rows, cells=cells),
        name=name,
    )
