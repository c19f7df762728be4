"""Maze2D environment and waypoint expert: layouts, physics, rewards, resets, time limits, rendering and the
cross-check against Gymnasium-Robotics PointMaze (spec: shared/specs/maze2d.md)."""

from __future__ import annotations

import itertools
import math
from typing import Any

import gymnasium
import numpy as np
import pytest

import rediffuser.envs  # noqa: F401  (registers the ids)
from rediffuser.envs import maze2d
from rediffuser.envs.maze2d import (
    MAZES,
    REF_SCORES,
    Maze2DEnv,
    distance_to_walls,
    free_cells,
    goal_cell,
    normalized_score,
    parse_env_name,
    wall_boxes,
    wall_mask,
)
from rediffuser.envs.waypoint_expert import (
    DISCOUNT,
    GRID_ACTIONS,
    WaypointExpert,
    grid_transitions,
    plan_cells,
    q_iteration,
)
from rediffuser.errors import ConfigError

# -- layouts and pure helpers ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("maze", "n_free", "goal", "shape"),
    [("umaze", 7, (1, 1), (5, 5)), ("medium", 26, (6, 6), (8, 8)), ("large", 46, (7, 9), (9, 12))],
)
def test_layout_free_cells_and_goal(maze: str, n_free: int, goal: tuple[int, int], shape: tuple[int, int]) -> None:
    cells = free_cells(maze)
    assert len(cells) == n_free
    assert goal_cell(maze) == goal
    assert tuple(cells[-1]) == goal  # D4RL's order: empty cells sorted, then G
    assert wall_mask(maze).shape == shape
    assert not wall_mask(maze)[cells[:, 0], cells[:, 1]].any()
    assert wall_mask(maze)[[0, -1], :].all() and wall_mask(maze)[:, [0, -1]].all()


def test_wall_boxes_are_shifted_by_minus_0_2() -> None:
    boxes = wall_boxes("umaze")
    assert boxes.shape == (int(wall_mask("umaze").sum()), 4)
    # wall cell (0, 0) spans [-0.7, 0.3] x [-0.7, 0.3] in observation coordinates
    np.testing.assert_allclose(boxes[0], [-0.7, 0.3, -0.7, 0.3])


def test_env_names_parse_and_reject() -> None:
    assert parse_env_name("maze2d-large-dense-v1") == ("large", "dense")
    assert parse_env_name("rediffuser/maze2d-umaze-v1") == ("umaze", "sparse")
    assert parse_env_name("maze2d-medium") == ("medium", "sparse")
    with pytest.raises(ConfigError, match="maze2d-umaze-v1"):
        parse_env_name("maze2d-huge-v1")
    with pytest.raises(ConfigError, match="umaze, medium, large"):
        Maze2DEnv("huge")


def test_normalized_score_constants() -> None:
    for name, (low, high) in REF_SCORES.items():
        assert normalized_score(name, low) == pytest.approx(0.0)
        assert normalized_score(name, high) == pytest.approx(100.0)
    assert normalized_score("rediffuser/maze2d-umaze-v1", 161.86) == pytest.approx(100.0)
    np.testing.assert_allclose(normalized_score("maze2d-large-v1", np.array([6.7, 273.99])), [0.0, 100.0])


# -- MuJoCo model ----------------------------------------------------------------------------------------------


def test_model_matches_spec() -> None:
    import mujoco

    env = Maze2DEnv("medium")
    model = env.model
    assert model.opt.timestep == 0.01
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_EULER
    assert model.opt.iterations == 20
    np.testing.assert_allclose(model.opt.gravity, 0.0)
    particle = model.body("particle")
    np.testing.assert_allclose(particle.pos, [1.2, 1.2, 0.0])
    assert particle.mass[0] == pytest.approx(4.18879, abs=1e-5)
    np.testing.assert_allclose(model.dof_damping, [1.0, 1.0])
    np.testing.assert_allclose(model.actuator_gear[:, 0], [100.0, 100.0])
    np.testing.assert_allclose(model.actuator_ctrlrange, [[-1, 1], [-1, 1]])
    walls = [model.geom(i) for i in range(model.ngeom) if model.geom(i).name.startswith("wall_")]
    assert len(walls) == int(wall_mask("medium").sum())
    np.testing.assert_allclose(model.geom("wall_3_5").pos, [4.0, 6.0, 0.0])
    np.testing.assert_allclose(model.geom("wall_3_5").size, [0.5, 0.5, 0.2])
    assert model.geom("ground").pos[2] == pytest.approx(-0.1)


# -- step, reward, reset ---------------------------------------------------------------------------------------


def test_reward_radius_sparse_and_dense() -> None:
    for reward_type in ("sparse", "dense"):
        env = Maze2DEnv("umaze", reward_type=reward_type)
        env.reset(seed=0)
        goal = env.target
        for distance in (0.0, 0.49, 0.51, 1.5):
            env.set_state([goal[0], goal[1] + distance], [0.0, 0.0])
            _, reward, terminated, truncated, info = env.step(np.zeros(2))
            assert info["distance"] == pytest.approx(distance, abs=1e-9)
            expected = (1.0 if distance <= 0.5 else 0.0) if reward_type == "sparse" else math.exp(-distance)
            assert reward == pytest.approx(expected)
            assert not terminated and not truncated


def test_step_clips_action_and_velocity() -> None:
    env = Maze2DEnv("large")
    start = ([3.0, 1.0], [0.0, 0.0])
    env.set_state(*start)
    big = env.step(np.array([7.0, -3.0]))[0]
    env.set_state(*start)
    unit = env.step(np.array([1.0, -1.0]))[0]
    np.testing.assert_array_equal(big, unit)
    env.set_state([3.0, 1.0], [40.0, -9.0])
    fast = env.step(np.zeros(2))[0]
    env.set_state([3.0, 1.0], [5.0, -5.0])
    clipped = env.step(np.zeros(2))[0]
    np.testing.assert_array_equal(fast, clipped)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0]))


def test_reset_distribution_single_and_multi_task() -> None:
    for maze in MAZES:
        cells = free_cells(maze).astype(float)
        env = Maze2DEnv(maze)
        multi = Maze2DEnv(maze, multi_task=True)
        positions, velocities, targets = [], [], []
        for k in range(1500):
            obs, info = env.reset(seed=k if k == 0 else None)
            positions.append(obs[:2])
            velocities.append(obs[2:])
            np.testing.assert_array_equal(info["target"], cells[-1])  # G exactly
            targets.append(multi.reset(seed=k if k == 0 else None)[1]["target"])
        positions, velocities, targets = map(np.array, (positions, velocities, targets))
        for points in (positions, targets):
            offsets = points[:, None, :] - cells[None, :, :]
            nearest = np.abs(offsets).max(axis=2).argmin(axis=1)
            assert np.abs(offsets[np.arange(len(points)), nearest]).max() <= 0.1
            assert len(np.unique(nearest)) == len(cells)  # every free cell, G included, gets drawn
        assert np.std(velocities) == pytest.approx(0.1, rel=0.1)
        assert abs(np.mean(velocities)) < 0.01
        assert len(np.unique(targets[:, 0])) == len(targets)  # a new target every reset


def test_reset_options_and_state_helpers() -> None:
    env = Maze2DEnv("umaze")
    obs, info = env.reset(seed=3, options={"qpos": [3.0, 3.0], "qvel": [0.5, -0.5], "target": [3.0, 1.0]})
    np.testing.assert_array_equal(obs, [3.0, 3.0, 0.5, -0.5])
    np.testing.assert_array_equal(info["target"], [3.0, 1.0])
    np.testing.assert_array_equal(env.get_target(), [3.0, 1.0])
    env.unwrapped.set_target([1.0, 3.0])
    np.testing.assert_allclose(env.data.mocap_pos[0][:2], [2.2, 4.2])  # the target marker, world coordinates
    env.set_state([1.0, 2.0], [0.0, 0.0])
    np.testing.assert_array_equal(env.observation(), [1.0, 2.0, 0.0, 0.0])
    env.set_target()  # D4RL's random multi-task target
    offsets = np.abs(env.target - free_cells("umaze")).max(axis=1)
    assert offsets.min() <= 0.1 and not np.array_equal(env.target, [1.0, 3.0])
    assert obs.dtype == np.float64


def test_determinism_under_seed() -> None:
    def rollout(seed: int) -> np.ndarray:
        env = gymnasium.make("rediffuser/maze2d-medium-v1", multi_task=True)
        obs, _ = env.reset(seed=seed)
        env.action_space.seed(seed)
        states = [obs]
        for _ in range(200):
            states.append(env.step(env.action_space.sample())[0])
        return np.array(states)

    np.testing.assert_array_equal(rollout(5), rollout(5))
    assert not np.array_equal(rollout(5), rollout(6))


@pytest.mark.parametrize(("name", "limit"), [("umaze", 300), ("medium", 600), ("large", 800)])
def test_time_limits_via_gymnasium_make(name: str, limit: int) -> None:
    for suffix in ("", "-dense"):
        env = gymnasium.make(f"rediffuser/maze2d-{name}{suffix}-v1")
        assert env.spec is not None and env.spec.max_episode_steps == limit
        env.reset(seed=0)
        steps, truncated, terminated = 0, False, False
        while not (terminated or truncated):
            _, reward, terminated, truncated, _ = env.step(np.zeros(2))
            steps += 1
            assert 0.0 <= reward <= 1.0
        assert steps == limit and truncated and not terminated
        assert env.unwrapped.reward_type == ("dense" if suffix else "sparse")


def _sticky_random_positions(maze: str, steps: int, seed: int) -> np.ndarray:
    """Positions under random actions held for 30 steps: fast runs that slam into walls and corners."""
    env = Maze2DEnv(maze)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    positions = np.empty((steps, 2))
    action = np.zeros(2)
    for t in range(steps):
        if t % 30 == 0:
            action = rng.uniform(-1.0, 1.0, size=2)
        positions[t] = env.step(action)[0][:2]
    return positions


@pytest.mark.parametrize("maze", MAZES)
def test_ball_never_enters_a_wall(maze: str) -> None:
    positions = _sticky_random_positions(maze, 20_000, seed=11)
    clearance = distance_to_walls(maze, positions)
    # Contacts are soft and detected within the 0.002 margin: a ball at full speed (5.2 per second, 0.052 per
    # step) can sink into a wall by up to one step's travel before it is pushed out, but never passes through.
    assert clearance.min() >= maze2d.BALL_RADIUS - 0.06
    assert clearance.min() <= maze2d.BALL_RADIUS  # it did hit walls
    # the geometric cell under the ball (walls shifted by -0.2) is always free
    under = np.floor(positions - maze2d.WALL_SHIFT + 0.5).astype(int)
    assert not wall_mask(maze)[under[:, 0], under[:, 1]].any()


# -- rendering and plots ---------------------------------------------------------------------------------------


def test_render_rgb_array() -> None:
    env = Maze2DEnv("umaze", render_mode="rgb_array", render_size=(96, 96))
    env.reset(seed=0)
    image = env.render()
    assert image is not None and image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] == 3
    assert image.std() > 0
    env.close()
    raster = maze2d.raster_maze("large", ball_xy=[1.0, 1.0], target_xy=[7.0, 9.0], pixels_per_cell=10)
    assert raster.shape == (90, 120, 3)
    # the ball at cell (1, 1) is drawn at pixel ((1 + 0.7) * 10, (1 + 0.7) * 10)
    assert tuple(raster[17, 17]) == maze2d._BALL_RGB
    assert tuple(raster[2, 2]) == maze2d._WALL_RGB
    assert Maze2DEnv("umaze").render() is None


def test_plot_maze_draws_paths_start_and_goal() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    planned = np.array([[3.0, 1.0], [3.0, 2.0], [3.0, 3.0], [1.0, 3.0], [1.0, 1.0]])
    executed = planned + 0.05
    maze2d.plot_maze(
        ax,
        "maze2d-umaze-v1",
        paths={"plan": planned, "rollout": executed},
        start=planned[0],
        goal=[1.0, 1.0],
        title="umaze",
    )
    labels = [line.get_label() for line in ax.get_lines()]
    assert "plan" in labels and "rollout" in labels
    assert len(ax.get_lines()) == 4  # two paths, the goal star, the start marker
    assert ax.get_ylim()[0] > ax.get_ylim()[1]  # rows downwards, as the layout reads
    plt.close(fig)


# -- waypoint expert -------------------------------------------------------------------------------------------


def _d4rl_backup_loop(transitions: np.ndarray, target: int, iterations: int) -> np.ndarray:
    """A direct transcription of D4RL's per-state, per-action Python-loop backup, to check the vectorised one."""
    n_states, n_actions = transitions.shape
    q = np.zeros((n_states, n_actions))
    for _ in range(iterations):
        values = q.max(axis=1)
        new_q = np.zeros_like(q)
        for s in range(n_states):
            for a in range(n_actions):
                new_q[s, a] = (1.0 if s == target else 0.0) + DISCOUNT * values[transitions[s, a]]
        q = new_q
    return q


def test_vectorised_q_iteration_equals_the_loop() -> None:
    walls = wall_mask("medium")
    transitions = grid_transitions(walls)
    cols = walls.shape[1]
    assert transitions.shape == (walls.size, len(GRID_ACTIONS))
    # a move into a wall stays put: from (1, 2) right is (1, 3), a wall
    assert transitions[1 * cols + 2, GRID_ACTIONS.index((0, 1))] == 1 * cols + 2
    assert transitions[1 * cols + 2, GRID_ACTIONS.index((1, 0))] == 2 * cols + 2
    targets = np.array([6 * cols + 6, 1 * cols + 1, 4 * cols + 4])
    fast = q_iteration(transitions, targets)
    for k, target in enumerate(targets):
        np.testing.assert_array_equal(fast[k], _d4rl_backup_loop(transitions, int(target), 50))


@pytest.mark.parametrize("maze", MAZES)
def test_plans_are_shortest_paths_through_free_cells(maze: str) -> None:
    walls = wall_mask(maze)
    cells = [tuple(c) for c in free_cells(maze)]
    for start in cells[::3]:
        for target in cells[1::4]:
            path = plan_cells(maze, start, target)
            assert path[-1] == target
            steps = [start, *path]
            for a, b in itertools.pairwise(steps):
                assert abs(a[0] - b[0]) + abs(a[1] - b[1]) == (0 if a == b == target else 1)
                assert not walls[b]
            assert len(path) == _bfs_distance(walls, start, target) or start == target


def _bfs_distance(walls: np.ndarray, start: tuple[int, int], target: tuple[int, int]) -> int:
    frontier, seen, depth = [start], {start}, 0
    while target not in seen:
        depth += 1
        frontier = [
            (r + dr, c + dc)
            for r, c in frontier
            for dr, dc in GRID_ACTIONS[1:]
            if not walls[r + dr, c + dc] and (r + dr, c + dc) not in seen
        ]
        seen.update(frontier)
    return depth


def test_expert_waypoints_and_reaching_the_goal() -> None:
    env = Maze2DEnv("umaze")
    expert = WaypointExpert("umaze", np.random.default_rng(0))
    for start in free_cells("umaze"):
        obs, _ = env.reset(seed=0, options={"qpos": start, "qvel": [0.0, 0.0]})
        expert.reset()
        total, done = 0.0, False
        for _ in range(300):
            action, done = expert.act(obs[:2], obs[2:], env.target)
            assert np.abs(action).max() <= 1.0
            obs, reward, *_ = env.step(action)
            total += reward
        waypoints = expert.waypoints
        np.testing.assert_array_equal(waypoints[-1], [1.0, 1.0])  # the last waypoint is the target cell exactly
        if len(waypoints) > 1:
            noise = np.round(waypoints[:-1]) - waypoints[:-1]
            assert (noise >= 0).all() and (noise <= 0.2).all()
        assert done and np.hypot(*(obs[:2] - env.target)) < 0.1
        assert total > 100


def test_expert_keeps_waypoints_until_the_target_cell_changes() -> None:
    expert = WaypointExpert("large", np.random.default_rng(1))
    expert.act([1.0, 1.0], [0.0, 0.0], [7.0, 9.0])
    first = expert.waypoints
    expert.act([5.0, 4.0], [0.0, 0.0], [7.05, 8.96])  # same target cell: stale waypoints are kept (D4RL)
    np.testing.assert_array_equal(expert.waypoints, first)
    expert.reset()
    expert.act([5.0, 4.0], [0.0, 0.0], [7.0, 9.0])
    assert len(expert.waypoints) != len(first)
    with pytest.raises(ValueError, match="outside"):
        expert.act([1.0, 1.0], [0.0, 0.0], [40.0, 2.0])


# -- cross-check against Gymnasium-Robotics PointMaze ---------------------------------------------------------

_POINTMAZE_IDS = {"umaze": "PointMaze_UMaze-v3", "medium": "PointMaze_Medium-v3", "large": "PointMaze_Large-v3"}


def _pointmaze_pair(maze: str, seed: int) -> tuple[Maze2DEnv, Any, Any, Any]:
    """Our env and Gymnasium-Robotics' PointMaze for ``maze`` in the same (mapped) state, plus the two maps.

    Map (spec: Cross-check): x_gr = y + 0.7 - W/2, y_gr = H/2 - 0.7 - x; velocities and actions (v1, -v0).
    PointMaze's own reset noise and goal are irrelevant: its MuJoCo state is set directly.
    """
    robotics = pytest.importorskip("gymnasium_robotics")
    gymnasium.register_envs(robotics)
    rows, cols = wall_mask(maze).shape
    shift = np.array([rows / 2 - 0.7, 0.7 - cols / 2])

    def to_gr(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.array([obs[1] + shift[1], shift[0] - obs[0]]), np.array([obs[3], -obs[2]])

    def from_gr(pos: np.ndarray, vel: np.ndarray) -> np.ndarray:
        return np.array([shift[0] - pos[1], pos[0] - shift[1], -vel[1], vel[0]])

    ours = Maze2DEnv(maze)
    obs, _ = ours.reset(seed=seed)
    other = gymnasium.make(_POINTMAZE_IDS[maze], continuing_task=True).unwrapped
    other.reset(seed=0)
    other.point_env.set_state(*to_gr(obs))
    return ours, other, to_gr, from_gr


def _compare_with_pointmaze(maze: str, seed: int, amplitude: float, hold: int, resync: bool) -> tuple[float, int]:
    """Drive both with the same mapped actions (random, held for ``hold`` steps) for 1,000 steps; return the
    largest mapped-state deviation and the number of steps in wall contact. With ``resync`` PointMaze is put
    back into our state before every step, so each step is compared from identical states."""
    ours, other, to_gr, from_gr = _pointmaze_pair(maze, seed)
    point = other.point_env
    rng = np.random.default_rng(seed)
    obs, action, worst, contacts = ours.observation(), np.zeros(2), 0.0, 0
    for t in range(1000):
        if t % hold == 0:
            action = rng.uniform(-amplitude, amplitude, size=2)  # beyond the limits too: both clip
        if resync:
            point.set_state(*to_gr(obs))
        obs = ours.step(action)[0]
        other.step(np.array([action[1], -action[0]]))
        worst = max(worst, float(np.abs(obs - from_gr(point.data.qpos, point.data.qvel)).max()))
        contacts += int(ours.data.ncon > 1)  # the ground plane is always one contact
    return worst, contacts


@pytest.mark.parametrize("maze", MAZES)
def test_equivalent_to_gymnasium_robotics_pointmaze(maze: str) -> None:
    """Same mapped actions give the same mapped states, with hundreds of wall contacts (spec: Cross-check).

    Step by step (PointMaze re-synchronised to our state before each step) the two agree to rounding, 1e-13.
    Running freely for 1,000 steps they agree to ~1e-9; impacts on convex wall corners are chaotic and can
    amplify those rounding differences on some action sequences, so the free run uses a fixed one.
    """
    worst, contacts = _compare_with_pointmaze(maze, seed=3, amplitude=1.5, hold=25, resync=True)
    assert contacts > 150
    assert worst < 1e-10, f"one-step deviation {worst:.2e}"
    worst, contacts = _compare_with_pointmaze(maze, seed=0, amplitude=1.0, hold=50, resync=False)
    assert contacts > 300
    assert worst < 1e-6, f"free-running deviation {worst:.2e}"


@pytest.mark.parametrize("maze", MAZES)
def test_the_wall_check_passes_shortest_paths_and_catches_shortcuts(maze: str) -> None:
    from rediffuser.envs.maze2d import plan_crosses_wall

    walls = wall_mask(maze)
    cells = [tuple(c) for c in free_cells(maze)]
    for start, target in [(cells[0], cells[-1]), (cells[1], cells[len(cells) // 2])]:
        path = np.array([start, *plan_cells(maze, start, target)], dtype=np.float64)
        legs = [np.linspace(a, b, 10, endpoint=False) for a, b in itertools.pairwise(path)]
        dense = np.concatenate([*legs, path[-1:]])
        assert not plan_crosses_wall(maze, dense)  # through free cell centres: never inside a wall
        assert not plan_crosses_wall(maze, dense + 0.25)  # off-centre by less than the free margin
    wall = tuple(np.argwhere(walls[1:-1, 1:-1])[0] + 1)  # an inner wall cell
    assert plan_crosses_wall(maze, np.array([wall], dtype=np.float64))
    row, col = wall
    around = [(row - 1, col), (row + 1, col)] if not walls[row - 1, col] and not walls[row + 1, col] else None
    if around:  # two free cells on either side of the wall: the straight segment between them crosses it
        assert plan_crosses_wall(maze, np.array(around, dtype=np.float64))
    assert plan_crosses_wall(maze, np.array([cells[0], (-5.0, 1.0)]))  # leaving the maze
