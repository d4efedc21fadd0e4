from collections import deque

import numpy as np
import pytest

from advirl.envs import cliffworld, fourrooms, gridworld, load_layout, open_grid
from advirl.envs.gridworld import open_grid_layout
from advirl.planning import policy_return, value_iteration


def _cell(mdp, row, col):
    return int(np.flatnonzero((mdp.grid.cells == [row, col]).all(axis=1))[0])


@pytest.mark.parametrize("make", [cliffworld, fourrooms, open_grid])
def test_transition_rows_sum_to_one(make):
    mdp = make()
    np.testing.assert_allclose(mdp.dense_transitions().sum(axis=2), 1.0, atol=1e-12)


def test_cliffworld_layout_and_rewards():
    mdp = cliffworld()
    assert mdp.n_states == 28 and mdp.n_actions == 4 and mdp.horizon == 10
    # State id is row * width + col.
    np.testing.assert_array_equal(mdp.grid.cells[:, 0] * 7 + mdp.grid.cells[:, 1], np.arange(28))
    expected = np.full((4, 7), -1.0)
    expected[0, 1:6] = -10.0
    expected[0, 6] = 10.0
    np.testing.assert_array_equal(mdp.reward.reshape(4, 7), expected)
    assert mdp.initial[0] == 1.0


def test_cliffworld_hand_checked_transitions():
    mdp = cliffworld()
    down_right = mdp.dense_transitions()[_cell(mdp, 1, 1), 3]
    assert down_right[_cell(mdp, 2, 2)] == pytest.approx(0.7)
    assert down_right[_cell(mdp, 1, 2)] == pytest.approx(0.3)
    assert down_right.sum() == pytest.approx(1.0)
    # Top row: up-right is clamped to a move right, wind or not.
    for col in range(6):
        assert mdp.dense_transitions()[_cell(mdp, 0, col), 1, _cell(mdp, 0, col + 1)] == pytest.approx(1.0)
    # Up-left from (2, 3): (1, 2) without wind, (0, 2) with it.
    up_left = mdp.dense_transitions()[_cell(mdp, 2, 3), 0]
    assert up_left[_cell(mdp, 1, 2)] == pytest.approx(0.7)
    assert up_left[_cell(mdp, 0, 2)] == pytest.approx(0.3)
    # Bottom-right corner: down-right clamps to staying put, and so does the wind's (row+1-1, col+1).
    assert mdp.dense_transitions()[_cell(mdp, 3, 6), 3, _cell(mdp, 3, 6)] == pytest.approx(1.0)


def test_cliffworld_parameters():
    mdp = cliffworld(width=5, height=3, horizon=4, fail_p=0.0, reward_goal=3.0)
    assert mdp.n_states == 15 and mdp.horizon == 4
    assert mdp.reward[4] == 3.0
    assert mdp.dense_transitions()[_cell(mdp, 1, 1), 3, _cell(mdp, 2, 2)] == 1.0
    with pytest.raises(ValueError, match="fail_p"):
        cliffworld(fail_p=1.5)
    with pytest.raises(ValueError, match="width >= 3"):
        cliffworld(width=2)


def _bfs_distance(layout, start, goal):
    rows = len(layout)
    dist = {start: 0}
    queue = deque([start])
    while queue:
        r, c = queue.popleft()
        for dr, dc in ((-1, 0), (0, 1), (1, 0), (0, -1)):
            n = (r + dr, c + dc)
            if 0 <= n[0] < rows and layout[n[0]][n[1]] != "#" and n not in dist:
                dist[n] = dist[(r, c)] + 1
                queue.append(n)
    return dist[goal]


def test_fourrooms_layout_and_shortest_path():
    mdp = fourrooms()
    layout = load_layout("fourrooms")
    assert mdp.n_states == 260 and mdp.horizon == 50 and mdp.grid.layout == layout
    assert layout[1][1] == "S" and layout[16][14] == "B" and layout[17][17] == "G"
    steps = _bfs_distance(layout, (1, 1), (17, 17))
    assert steps == 32
    # Optimal return: -1 for each of the `steps` cells before G, then +1 per step at G.
    optimal = policy_return(mdp, value_iteration(mdp).policy)
    assert optimal == pytest.approx(-steps + (mdp.horizon - steps))


def test_fourrooms_goal_is_absorbing_and_walls_block():
    mdp = fourrooms()
    goal = _cell(mdp, 17, 17)
    np.testing.assert_array_equal(mdp.dense_transitions()[goal, :, goal], 1.0)
    start = _cell(mdp, 1, 1)
    assert mdp.dense_transitions()[start, 0, start] == 1.0  # up into the wall
    assert mdp.dense_transitions()[start, 1, _cell(mdp, 1, 2)] == 1.0


def test_slip_spreads_probability():
    mdp = fourrooms(slip=0.2)
    centre = _cell(mdp, 3, 3)
    row = mdp.dense_transitions()[centre, 1]
    assert row[_cell(mdp, 3, 4)] == pytest.approx(0.8 + 0.05)
    assert row[_cell(mdp, 2, 3)] == pytest.approx(0.05)


@pytest.mark.parametrize(
    "layout, message",
    [
        ("S..\n..\n..G", "row 1 has 2 characters"),
        ("...\n...\n..G", "exactly one start"),
        ("S..\n...\n...", "at least one goal"),
        ("S.#\n.##\n##G", "no goal cell 'G' can be reached"),
        ("S.x\n...\n..G", r"unknown characters \['x'\]"),
    ],
)
def test_bad_layouts_raise(layout, message):
    with pytest.raises(ValueError, match=message):
        gridworld(layout, horizon=5)


def test_user_layout_from_file(tmp_path):
    path = tmp_path / "tiny.txt"
    path.write_text("#####\n#S.G#\n#####\n")
    mdp = gridworld(str(path), horizon=3)
    assert mdp.n_states == 3
    assert policy_return(mdp, value_iteration(mdp).policy) == pytest.approx(-1 - 1 + 1)
    with pytest.raises(ValueError, match="neither a packaged layout"):
        gridworld(str(tmp_path / "missing.txt"), horizon=3)


@pytest.mark.parametrize("size", [3, 8, 17])
def test_open_grid_reaches_every_cell_and_its_optimum_is_the_shortest_path(size):
    mdp = open_grid(size)
    layout = open_grid_layout(size)
    rows = layout.splitlines()
    assert mdp.n_states == size * size and mdp.horizon == 3 * size and mdp.name == f"open_grid{size}"
    assert rows[1][1] == "S" and rows[size][size] == "G" and rows[1 + size // 2][1 + size // 2] == "B"
    np.testing.assert_allclose(mdp.dense_transitions().sum(axis=2), 1.0)
    # Every cell is reachable from the start within the horizon.
    D = np.zeros(mdp.n_states)
    D[_cell(mdp, 1, 1)] = 1.0
    seen = D > 0
    step = mdp.dense_transitions().sum(axis=1) > 0
    for _ in range(mdp.horizon):
        seen |= (seen.astype(float) @ step) > 0
    assert seen.all()
    goal = _cell(mdp, size, size)
    np.testing.assert_array_equal(mdp.dense_transitions()[goal, :, goal], 1.0)
    # The optimum: -1 on each of the BFS distance's cells before G, then +1 a step at G
    # (a shortest path goes round the hazard).
    steps = _bfs_distance(rows, (1, 1), (size, size))
    assert steps == 2 * (size - 1)
    optimal = policy_return(mdp, value_iteration(mdp).policy)
    assert optimal == pytest.approx(-steps + (mdp.horizon - steps))


@pytest.mark.parametrize("size", [2, 0, 2.5])
def test_open_grid_rejects_a_size_too_small(size):
    with pytest.raises(ValueError, match=r"env.size: an open grid needs size >= 3"):
        open_grid(size)


@pytest.mark.parametrize("size", [8, 16])
def test_open_grids_soft_expert_reaches_the_goal_at_the_default_horizon(size):
    from advirl.evaluation import reference_returns
    from advirl.planning import soft_value_iteration

    mdp = open_grid(size)
    optimal, uniform = reference_returns(mdp)
    expert = policy_return(mdp, soft_value_iteration(mdp).policy)
    assert expert - uniform >= 0.9 * (optimal - uniform)
    # At T = 2N it would not: the goal gains too little over wandering.
    short = open_grid(size, horizon=2 * size)
    wandering = policy_return(short, soft_value_iteration(short).policy)
    assert wandering == pytest.approx(reference_returns(short)[1], abs=0.1)


@pytest.mark.parametrize("env", ["fourrooms", "grid"])
def test_every_reward_of_a_grid_world_is_set_from_the_shell(tmp_path, env):
    from hydra import compose, initialize_config_dir

    from advirl.app import CONF_DIR
    from advirl.stages import build_world

    layout = tmp_path / "lava.txt"
    layout.write_text("#######\n#S...G#\n#.BBB.#\n#.....#\n#CCCCC#\n#######\n")
    set_ = {"floor": -0.5, "start": -0.25, "goal": 7.0, "hazard": -20.0, "cliff": -50.0}
    overrides = [f"env={env}", *(f"env.rewards.{name}={value}" for name, value in set_.items())]
    overrides += [f"env.layout={layout}"] if env == "grid" else []
    with initialize_config_dir(config_dir=CONF_DIR, version_base=None):
        mdp = build_world(compose("config", overrides=overrides))
    chars = {"floor": ".", "start": "S", "goal": "G", "hazard": "B", "cliff": "C"}
    kind = np.array([mdp.grid.layout[r][c] for r, c in mdp.grid.cells])
    present = {name for name, char in chars.items() if (kind == char).any()}
    assert present >= {"floor", "start", "goal", "hazard"}
    for name in present:
        np.testing.assert_array_equal(mdp.reward[kind == chars[name]], set_[name], err_msg=name)


def test_a_reward_for_no_cell_kind_is_refused_naming_the_kinds():
    with pytest.raises(
        ValueError, match=r"env.rewards: 'lava' is no cell kind; the kinds are floor \(\.\), start \(S\)"
    ):
        gridworld("fourrooms", rewards={"floor": -1, "lava": -5})
    # A map character after the names (a config's own key, merged after the defaults) wins.
    mdp = gridworld("fourrooms", rewards={"floor": -1, "start": -1, "goal": 1, "hazard": -3, ".": -2})
    kind = np.array([mdp.grid.layout[r][c] for r, c in mdp.grid.cells])
    assert set(mdp.reward[kind == "."]) == {-2.0}
