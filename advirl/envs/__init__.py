"""Environments: each is a function returning a :class:`~advirl.mdp.TabularMDP`."""

from advirl.envs.cliffworld import cliffworld
from advirl.envs.grid import grid_mdp, load_layout, parse_layout
from advirl.envs.gridworld import fourrooms, gridworld, open_grid

__all__ = ["cliffworld", "fourrooms", "grid_mdp", "gridworld", "load_layout", "open_grid", "parse_layout"]
