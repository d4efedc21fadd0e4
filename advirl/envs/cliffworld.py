"""CliffWorld, with the dynamics of seals' ``CliffWorldEnv``.

The grid is ``height`` rows by ``width`` columns, row 0 at the top. Row 0 holds the
start ``S`` (col 0), the cliff (cols 1..width-2) and the goal ``G`` (col width-1);
every other cell is floor. Actions move diagonally: ``a = (drow+1) + (dcol+1)//2``
for ``drow, dcol ∈ {−1, +1}`` (0 up-left, 1 up-right, 2 down-left, 3 down-right).
With probability ``fail_p`` the wind blows the agent one extra row up, to
``(row + drow − 1, col + dcol)``. Positions clamp to the grid; nothing is absorbing,
and the state id is ``row·width + col``.
"""

from __future__ import annotations

from advirl.envs.grid import grid_mdp
from advirl.mdp import TabularMDP


def cliffworld(
    width: int = 7,
    height: int = 4,
    horizon: int = 10,
    fail_p: float = 0.3,
    reward_default: float = -1.0,
    reward_cliff: float = -10.0,
    reward_goal: float = 10.0,
    discount: float = 1.0,
) -> TabularMDP:
    """Build CliffWorld (defaults: 7×4, T=10, fail_p=0.3, rewards −1/−10/+10)."""
    if width < 3 or height < 2:
        raise ValueError(f"cliffworld: needs width >= 3 and height >= 2, got width={width}, height={height}")
    if not 0.0 <= fail_p <= 1.0:
        raise ValueError(f"cliffworld: fail_p must lie in [0, 1], got {fail_p}")
    layout = ["S" + "C" * (width - 2) + "G"] + ["." * width] * (height - 1)
    actions = [[(1.0 - fail_p, (drow, dcol)), (fail_p, (drow - 1, dcol))] for drow in (-1, 1) for dcol in (-1, 1)]
    rewards = {".": reward_default, "S": reward_default, "C": reward_cliff, "G": reward_goal}
    return grid_mdp(layout, actions, rewards, horizon, discount=discount, name="cliffworld")
