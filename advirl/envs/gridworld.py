"""Cardinal-move grid worlds from an ASCII map, Four Rooms among them.

Four Rooms is the MiniGrid 19×19 layout (packaged as ``fourrooms``), fully observable,
agent position only. Actions: 0 up, 1 right, 2 down, 3 left; a move into a wall stays
put. With probability ``slip`` the action is replaced by one drawn uniformly from all
four (so the intended move keeps ``1 − slip + slip/4``). The goal is absorbing by
default: every action there stays there and each step pays the goal reward, the
fixed-horizon form of MiniGrid ending the episode at the goal.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from advirl.envs.grid import grid_mdp, layout_name, load_layout
from advirl.mdp import CELL_KINDS, TabularMDP

#: Cardinal moves as (drow, dcol): up, right, down, left.
CARDINAL_MOVES = ((-1, 0), (0, 1), (1, 0), (0, -1))

FOURROOMS_REWARDS = {".": -1.0, "S": -1.0, "G": 1.0, "B": -3.0, "C": -10.0}
#: Each cell kind's character, by its name: a config keys ``env.rewards`` by name, so that
#: every reward can be set from the shell (``env.rewards.floor=-0.5``; ``.`` is no key there).
CELL_CHARACTERS = {name: char for char, name in CELL_KINDS.items() if char != "#"}


def cell_rewards(rewards: Mapping[str, float]) -> dict[str, float]:
    """Rewards keyed by cell name (``floor``, ``start``, ``goal``, ``hazard``, ``cliff``) or by
    map character (``.``, ``S``…), keyed by character. A kind given twice takes its later
    value: a config's ``{".": -2}`` is merged after the schema's named defaults, and wins.

    Raises:
        ValueError: a key that is neither.
    """
    found: dict[str, float] = {}
    for key, value in rewards.items():
        char = CELL_CHARACTERS.get(key, key)
        if char not in CELL_CHARACTERS.values():
            names = ", ".join(f"{name} ({c})" for name, c in CELL_CHARACTERS.items())
            raise ValueError(f"env.rewards: {key!r} is no cell kind; the kinds are {names}")
        found[char] = float(value)
    return found


def gridworld(
    layout: str = "fourrooms",
    horizon: int = 50,
    slip: float = 0.0,
    rewards: Mapping[str, float] | None = None,
    absorbing: Sequence[str] = ("G",),
    discount: float = 1.0,
    name: str | None = None,
) -> TabularMDP:
    """Build a cardinal-move grid world.

    Args:
        layout: an inline ASCII map, a packaged layout name, or a path to a map file.
        horizon: episode length ``T`` (Four Rooms: 50).
        slip: probability that the action is replaced by a uniformly random one.
        rewards: reward per cell kind, keyed by name (``floor``, ``start``, ``goal``,
            ``hazard``, ``cliff``) or map character (:func:`cell_rewards`); defaults to Four
            Rooms' −1 floor and start, +1 goal, −3 hazard (and −10 cliff).
        absorbing: cell characters that trap the agent.
        discount: ``γ``.
        name: label (the ``env`` tag of a run, and how reports group runs); defaults to
            :func:`~advirl.envs.grid.layout_name`: the packaged layout's name or the map
            file's stem.
    """
    if not 0.0 <= slip <= 1.0:
        raise ValueError(f"gridworld: slip must lie in [0, 1], got {slip}")
    n = len(CARDINAL_MOVES)
    actions = [[((1.0 - slip) * (k == a) + slip / n, move) for k, move in enumerate(CARDINAL_MOVES)] for a in range(n)]
    return grid_mdp(
        load_layout(layout),
        actions,
        cell_rewards(rewards) if rewards is not None else FOURROOMS_REWARDS,
        horizon,
        absorbing=absorbing,
        discount=discount,
        name=name or layout_name(layout),
    )


def fourrooms(horizon: int = 50, slip: float = 0.0, discount: float = 1.0) -> TabularMDP:
    """MiniGrid Four Rooms (19×19, 260 free cells, T=50, absorbing goal)."""
    return gridworld("fourrooms", horizon=horizon, slip=slip, discount=discount, name="fourrooms")


def open_grid_layout(size: int) -> str:
    """The ``size × size`` open floor inside a wall: ``S`` top-left, ``G`` bottom-right and
    one hazard ``B`` in the middle."""
    if not (isinstance(size, int) and size >= 3):
        raise ValueError(f"env.size: an open grid needs size >= 3 (start, hazard and goal apart), got {size!r}")
    rows = [["."] * size for _ in range(size)]
    rows[0][0], rows[size // 2][size // 2], rows[-1][-1] = "S", "B", "G"
    wall = "#" * (size + 2)
    return "\n".join([wall, *("#" + "".join(row) + "#" for row in rows), wall])


def open_grid(size: int = 16, horizon: int | None = None, slip: float = 0.0, discount: float = 1.0) -> TabularMDP:
    """An open ``size × size`` grid with Four Rooms' rewards and absorbing goal, for
    worlds at scale: ``S = size²`` states, horizon ``T = 3·size`` unless given.

    The goal is ``L = 2·(size − 1)`` moves away, so about a third of the horizon is left
    to spend there, as in Four Rooms (``L = 32``, ``T = 50``). The margin matters: at
    ``T = 2·size`` reaching the goal gains only ``+4`` over wandering, and the soft expert
    (α = 1) wanders, its return that of the uniform policy."""
    layout = open_grid_layout(size)
    return gridworld(
        layout, horizon=3 * size if horizon is None else horizon, slip=slip, discount=discount, name=f"open_grid{size}"
    )
