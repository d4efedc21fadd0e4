"""The arrays behind a point's figures, their npz file, and the compact picture drawn from them."""

import numpy as np
import pytest

from advirl.attackers import QCLPAttacker
from advirl.envs import cliffworld, fourrooms, gridworld
from advirl.evaluation import Evaluator
from advirl.experiment import run_point
from advirl.learners import MaxEntIRL
from advirl.planning import occupancy
from advirl.snapshot import (
    BAR,
    KIND_COLOURS,
    MIN_CELL,
    MIN_PANEL,
    TITLE,
    VISITED,
    Layout,
    PointArrays,
    compact_image,
    compact_picture,
    learned_range,
)


@pytest.fixture(scope="module")
def point():
    mdp = cliffworld()
    return run_point(
        mdp, QCLPAttacker(), MaxEntIRL(), Evaluator(n_eval=10), delta=0.2, epsilon=2.0, n_demos=100, seed=0
    )


def test_arrays_hold_the_points_visits_and_round_trip_through_npz(point, tmp_path):
    arrays = PointArrays.of(point)
    # Expected visits sum to the horizon (one state per step), and match the occupancy.
    for name in VISITED:
        assert arrays.visits[name].sum() == pytest.approx(point.mdp.horizon)
    policies = (point.demos.expert_policy, point.demos.attack.policy, point.deployed_policy)
    for name, policy in zip(VISITED, policies, strict=True):
        np.testing.assert_allclose(arrays.visits[name], occupancy(point.mdp, policy)[0].sum(0))
    arrays.save(tmp_path / "p.npz")
    back = PointArrays.load(tmp_path / "p.npz")
    assert back.name == "cliffworld" and back.grid.layout == point.mdp.grid.layout
    np.testing.assert_array_equal(back.grid.cells, point.mdp.grid.cells)
    for name in VISITED:
        np.testing.assert_array_equal(back.visits[name], arrays.visits[name])
    np.testing.assert_array_equal(back.learned_reward, point.learned.reward)
    np.testing.assert_array_equal(back.trace, np.asarray(point.learned.trace))


def _rgb(colour):
    return [int(colour[i : i + 2], 16) for i in (1, 3, 5)]


@pytest.mark.parametrize("make", [cliffworld, fourrooms])
def test_compact_picture_shows_six_titled_panels_cell_by_cell(make, tmp_path):
    mdp = make()
    uniform = np.full(mdp.n_states, 1.0)
    arrays = PointArrays(
        mdp.name, mdp.grid, mdp.reward, -mdp.reward, {k: uniform * (i + 1) for i, k in enumerate(VISITED)}, np.zeros(3)
    )
    image = compact_image(arrays)
    layout = Layout.of(mdp.grid)
    rows, cols = mdp.grid.shape
    assert image.shape == (*layout.size, 3) and image.dtype == np.uint8
    assert layout.scale >= MIN_CELL and max(rows, cols) * layout.scale >= MIN_PANEL  # readable at 100%

    def cell(panel, r, c):
        y, x = layout.origins[panel]
        return [int(v) for v in image[y + r * layout.scale + 2, x + c * layout.scale + 2]]  # inside the outline

    start = tuple(mdp.grid.cells[np.argmax(mdp.initial)])
    goal_state = int(np.flatnonzero([mdp.grid.layout[r][c] == "G" for r, c in mdp.grid.cells])[0])
    goal = tuple(mdp.grid.cells[goal_state])
    assert cell(0, *start) == _rgb(KIND_COLOURS["S"]) and cell(0, *goal) == _rgb(KIND_COLOURS["G"])
    wall = (
        next((r, c) for r, row in enumerate(mdp.grid.layout) for c, ch in enumerate(row) if ch == "#")
        if any("#" in row for row in mdp.grid.layout)
        else None
    )
    if wall is not None:
        assert all(cell(p, *wall) == _rgb(KIND_COLOURS["#"]) for p in range(6))  # walls dark on every panel
    # The goal has the largest true reward: the reddest cell of panel 1, the bluest of panel 2 (r̂ = −r).
    red, blue = cell(1, *goal), cell(2, *goal)
    assert red[0] > red[2] and blue[2] > blue[0]
    # Visits: the deployed panel (the largest values) is the brightest.
    assert sum(cell(5, *start)) > sum(cell(3, *start))
    for y, x in layout.origins:  # each panel has a title: ink in the band above it
        assert (image[y - TITLE + 2 : y - 2, x : x + cols * layout.scale] == 0).all(axis=-1).any()
    # Start and goal outlined on every panel.
    for panel in range(6):
        y, x = layout.origins[panel]
        r, c = goal
        border = image[y + r * layout.scale, x + c * layout.scale : x + (c + 1) * layout.scale]
        assert len({tuple(px) for px in border}) == 1 and tuple(border[0]) in {(0, 0, 0), (255, 255, 255)}
    path = tmp_path / "compact.png"
    compact_picture(arrays).save(path, compress_level=1)  # as a sweep writes it
    assert path.stat().st_size <= 20_000


def test_the_learned_reward_is_scaled_to_its_own_values_a_lone_cell_at_the_bound_clipped():
    values = np.linspace(-3.0, 1.0, 40)
    values[7] = 50.0  # one weight at the learner's bound
    low, high = learned_range(values)
    ordered = np.sort(values)
    assert (low, high) == (ordered[1], ordered[-2]) == (ordered[1], 1.0)  # its central 95%: the bound left out
    saturated = np.repeat([-50.0, 50.0], 20)  # a fit whose weights all sit at the bound is shown as it is
    assert learned_range(saturated) == (-50.0, 50.0)
    assert learned_range(np.full(5, 2.0)) == (2.0 - 1e-12, 2.0 + 1e-12)


def test_the_world_panel_has_a_legend_of_the_kinds_its_map_holds(tmp_path):
    layout = "#######\n#S.BB.#\n#.CCC.#\n#....G#\n#######"
    mdp = gridworld(layout, horizon=6)
    uniform = np.ones(mdp.n_states)
    arrays = PointArrays(mdp.name, mdp.grid, mdp.reward, mdp.reward, dict.fromkeys(VISITED, uniform), np.zeros(2))
    image = compact_image(arrays)
    box = Layout.of(mdp.grid)
    y, x = box.origins[0]
    rows, cols = mdp.grid.shape
    legend = image[y + rows * box.scale + 2 : y + rows * box.scale + BAR, x : x + cols * box.scale]
    shown = {tuple(px) for px in legend.reshape(-1, 3)}
    assert {tuple(_rgb(KIND_COLOURS[k])) for k in "#.SGCB"} <= shown  # a swatch of every kind, hazard included
