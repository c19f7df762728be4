"""Maze2D: D4RL's ``maze2d-{umaze,medium,large}-v1`` rebuilt on the official ``mujoco`` bindings.

Everything here follows ``shared/specs/maze2d.md`` (cited below as "spec"):

* **Layouts** (spec: Layouts): rows top to bottom, ``#`` wall, ``O`` free, ``G`` the goal cell. A cell is
  addressed ``(row, col)``; free cells number 7 / 26 / 46 (G included).
* **Coordinates.** Observations use D4RL's convention: the ball's *joint* positions ``qpos``, where the cell
  ``(i, j)`` is the point ``(i, j)`` (``x`` = row, ``y`` = column). The particle body sits at world
  ``(1.2, 1.2)`` and the wall of cell ``(i, j)`` is a box centred at world ``(i + 1, j + 1)``, so in observation
  coordinates every wall is shifted by ``-0.2``: the box of ``(i, j)`` spans ``[i - 0.7, i + 0.3] x
  [j - 0.7, j + 0.3]`` and a ball of radius 0.1 between two walls can reach ``[i - 0.6, i + 0.2]``
  (spec: MuJoCo model, "Consequence"). Reset positions and targets are cell indices plus noise, exactly as
  in D4RL, i.e. 0.2 off the geometric cell centre.
* **Physics** (spec: MuJoCo model; Observation, action, step, reward): timestep 0.01, no gravity, Euler,
  damping 1, gear 100, one ``mj_step`` per env step. A step clips the action to ``[-1, 1]``, clips ``qvel`` to
  ``[-5, 5]`` and writes it back, then steps (:func:`physics_step`).
* **Reward**: sparse ``1.0`` when the next position is within 0.5 of the target, dense ``exp(-distance)``.
  Episodes never terminate; ``gymnasium.make`` adds the 300 / 600 / 800-step time limit.
* **Reset** (spec: Reset and target): a uniform free cell + ``U(-0.1, 0.1)`` per axis, velocity
  ``N(0, 0.1^2)``. Single-task (default) target = the G cell exactly; ``multi_task=True`` draws a new target
  (free cell + ``U(-0.1, 0.1)``) at every reset.

Observations from the environment are float64 (MuJoCo's own precision); datasets store them as float32, as
D4RL's files do.
"""

from __future__ import annotations

import copy
import math
import re
import warnings
from collections.abc import Mapping, Sequence
from functools import cache
from typing import Any

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

from rediffuser._registration import MAZE2D_REWARD_TYPES, MAZE2D_TIME_LIMITS
from rediffuser.errors import ConfigError
from rediffuser.tasks.maze2d import REF_SCORES

# --------------------------------------------------------------------------------------------------------------
# Layouts and constants (spec: Layouts, MuJoCo model, Normalized score)
# --------------------------------------------------------------------------------------------------------------

LAYOUTS: dict[str, tuple[str, ...]] = {
    "umaze": (
        "#####",
        "#GOO#",
        "###O#",
        "#OOO#",
        "#####",
    ),
    "medium": (
        "########",
        "#OO##OO#",
        "#OO#OOO#",
        "##OOO###",
        "#OO#OOO#",
        "#O#OO#O#",
        "#OOO#OG#",
        "########",
    ),
    "large": (
        "############",
        "#OOOO#OOOOO#",
        "#O##O#O#O#O#",
        "#OOOOOO#OOO#",
        "#O####O###O#",
        "#OO#O#OOOOO#",
        "##O#O#O#O###",
        "#OO#OOO#OGO#",
        "############",
    ),
}
MAZES: tuple[str, ...] = tuple(LAYOUTS)
MAX_EPISODE_STEPS: dict[str, int] = MAZE2D_TIME_LIMITS
REWARD_TYPES: tuple[str, ...] = MAZE2D_REWARD_TYPES

BODY_OFFSET = 1.2  # world position of the particle body on both axes: qpos = world - 1.2
WALL_OFFSET = 1.0  # the wall of cell (i, j) is centred at world (i + 1, j + 1)
WALL_HALF_SIZE = (0.5, 0.5, 0.2)
WALL_SHIFT = WALL_OFFSET - BODY_OFFSET  # -0.2: walls in observation coordinates
BALL_RADIUS = 0.1
TIMESTEP = 0.01
ACTION_LIMIT = 1.0
VELOCITY_LIMIT = 5.0
GOAL_RADIUS = 0.5
RESET_POSITION_NOISE = 0.1
RESET_VELOCITY_STD = 0.1

# D4RL's (ref_min, ref_max) per environment live in the task registry.
ENV_NAMES: tuple[str, ...] = tuple(REF_SCORES)
_ENV_NAME = re.compile(r"^(?:rediffuser/)?maze2d-(umaze|medium|large)(-dense)?(?:-v1)?$")


# --------------------------------------------------------------------------------------------------------------
# Pure helpers on layouts and coordinates (usable without an environment)
# --------------------------------------------------------------------------------------------------------------


def check_maze(maze: str) -> str:
    """Return ``maze`` if it names a layout, else raise :class:`ConfigError` listing the known ones."""
    if maze not in LAYOUTS:
        raise ConfigError(f"unknown maze '{maze}'; choose one of {', '.join(MAZES)}")
    return maze


def parse_env_name(env_name: str) -> tuple[str, str]:
    """Split ``maze2d-<maze>[-dense]-v1`` (optionally ``rediffuser/``-prefixed, ``-v1`` optional) into
    ``(maze, reward_type)``; raise :class:`ConfigError` naming the known environments otherwise."""
    match = _ENV_NAME.match(env_name.strip())
    if match is None:
        raise ConfigError(f"unknown Maze2D environment '{env_name}'; known: {', '.join(ENV_NAMES)}")
    return match.group(1), "dense" if match.group(2) else "sparse"


def canonical_env_name(env_name: str) -> str:
    """The D4RL name (``maze2d-umaze-v1``, ``maze2d-large-dense-v1``, ...) of any accepted spelling."""
    maze, reward_type = parse_env_name(env_name)
    return env_name_for(maze, reward_type)


def env_name_for(maze: str, reward_type: str = "sparse") -> str:
    """The D4RL name of a maze and reward type, e.g. ``("large", "dense") -> "maze2d-large-dense-v1"``."""
    check_maze(maze)
    return f"maze2d-{maze}{'-dense' if reward_type == 'dense' else ''}-v1"


def layout(maze: str) -> tuple[str, ...]:
    """The layout rows of ``maze`` (top to bottom)."""
    return LAYOUTS[check_maze(maze)]


def wall_mask(maze: str) -> np.ndarray:
    """Boolean ``(rows, cols)`` array, True on walls."""
    return np.array([[c == "#" for c in row] for row in layout(maze)], dtype=bool)


def free_cells(maze: str) -> np.ndarray:
    """The free cells ``(K, 2)`` as ``(row, col)`` ints, in D4RL's order: the ``O`` cells sorted, then G.

    Resets and random targets draw uniformly from these (spec: Reset and target).
    """
    rows = layout(maze)
    empty = sorted((i, j) for i, row in enumerate(rows) for j, c in enumerate(row) if c == "O")
    return np.array([*empty, goal_cell(maze)], dtype=np.int64)


def goal_cell(maze: str) -> tuple[int, int]:
    """The ``(row, col)`` of the G cell: umaze (1, 1), medium (6, 6), large (7, 9)."""
    for i, row in enumerate(layout(maze)):
        j = row.find("G")
        if j >= 0:
            return i, j
    raise AssertionError(f"layout {maze} has no goal cell")  # pragma: no cover - layouts are constants


def wall_cells(maze: str) -> np.ndarray:
    """The wall cells ``(n, 2)`` as ``(row, col)`` ints, row-major."""
    return np.argwhere(wall_mask(maze)).astype(np.int64)


def cell_to_xy(cell: Sequence[int] | np.ndarray) -> np.ndarray:
    """Observation coordinates of a cell in D4RL's convention: cell ``(i, j)`` is the point ``(i, j)``."""
    return np.asarray(cell, dtype=np.float64).copy()


def xy_to_cell(xy: Sequence[float] | np.ndarray) -> tuple[int, int]:
    """The cell D4RL assigns to a position: each coordinate rounded to the nearest integer (half to even).

    This is the waypoint controller's ``gridify`` (spec: The expert). Because walls are shifted by -0.2, a
    ball pressed against a wall on its low side (``x`` down to ``i - 0.6``) rounds into that wall's cell.
    """
    return round(float(xy[0])), round(float(xy[1]))


def goal_xy(maze: str) -> np.ndarray:
    """The single-task target: the G cell exactly, no noise (spec: Reset and target)."""
    return cell_to_xy(goal_cell(maze))


def maze_goal(task: Any) -> np.ndarray:
    """The goal ``(x, y)`` of a Maze2D task (its ``fixed_goal`` entry point): the goal cell's centre, float64."""
    return np.asarray(goal_xy(task.name.removeprefix("maze2d-")), dtype=np.float64)


def wall_boxes(maze: str) -> np.ndarray:
    """Wall boxes in observation coordinates, ``(n, 4)`` rows ``(x_min, x_max, y_min, y_max)``.

    The box of wall cell ``(i, j)`` is ``[i - 0.7, i + 0.3] x [j - 0.7, j + 0.3]`` (the -0.2 shift).
    """
    centres = wall_cells(maze).astype(np.float64) + WALL_SHIFT
    half = WALL_HALF_SIZE[0]
    return np.stack([centres[:, 0] - half, centres[:, 0] + half, centres[:, 1] - half, centres[:, 1] + half], axis=1)


def distance_to_walls(maze: str, xy: np.ndarray) -> np.ndarray:
    """For each position in ``xy`` ``(T, 2)``, the distance from the point to the nearest wall box.

    A ball that never enters a wall keeps this at least :data:`BALL_RADIUS` (less a contact-softness
    tolerance of a few millimetres).
    """
    boxes = wall_boxes(maze)
    points = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    dx = np.maximum(np.maximum(boxes[None, :, 0] - points[:, None, 0], points[:, None, 0] - boxes[None, :, 1]), 0)
    dy = np.maximum(np.maximum(boxes[None, :, 2] - points[:, None, 1], points[:, None, 1] - boxes[None, :, 3]), 0)
    return np.hypot(dx, dy).min(axis=1)


PLAN_CHECK_SUBSTEPS = 4  # points checked per segment between consecutive plan states


def plan_crosses_wall(maze: str, xy: np.ndarray) -> bool:
    """Whether a planned path ``(H, 2)`` of positions puts the ball's centre inside a wall box (or outside the maze)
    at a plan state or on the straight segment between two consecutive ones (checked at
    :data:`PLAN_CHECK_SUBSTEPS` points per segment): a plan no controller can follow."""
    points = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if len(points) > 1:
        fractions = np.arange(PLAN_CHECK_SUBSTEPS)[None, :, None] / PLAN_CHECK_SUBSTEPS
        segments = points[:-1, None] + fractions * (points[1:, None] - points[:-1, None])
        points = np.concatenate([segments.reshape(-1, 2), points[-1:]])
    cells = np.floor(points - (WALL_SHIFT - WALL_HALF_SIZE[0])).astype(np.int64)  # the cell each point lies in
    outside = (cells < 0).any(axis=1) | (cells >= np.array(wall_mask(maze).shape)).any(axis=1)
    return bool(outside.any() or (distance_to_walls(maze, points) == 0).any())


def sample_reset_state(rng: np.random.Generator, cells: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """D4RL's reset: a uniform free cell + ``U(-0.1, 0.1)`` per axis, velocity ``N(0, 0.1^2)`` per axis."""
    cell = cells[rng.integers(len(cells))]
    qpos = cell + rng.uniform(-RESET_POSITION_NOISE, RESET_POSITION_NOISE, size=2)
    qvel = rng.standard_normal(2) * RESET_VELOCITY_STD
    return qpos, qvel


def sample_target(rng: np.random.Generator, cells: np.ndarray) -> np.ndarray:
    """A multi-task target: a uniform free cell + ``U(-0.1, 0.1)`` per axis (D4RL's ``set_target()``)."""
    cell = cells[rng.integers(len(cells))]
    return cell + rng.uniform(-RESET_POSITION_NOISE, RESET_POSITION_NOISE, size=2)


def normalized_score(env_name: str, raw_return: float | np.ndarray) -> float | np.ndarray:
    """D4RL's normalised score ``100 * (R - ref_min) / (ref_max - ref_min)`` (spec: Normalized score).

    ``raw_return`` is the sum of rewards over a full episode (sparse or dense, matching ``env_name``).
    """
    ref_min, ref_max = REF_SCORES[canonical_env_name(env_name)]
    score = 100.0 * (np.asarray(raw_return, dtype=np.float64) - ref_min) / (ref_max - ref_min)
    return float(score) if np.ndim(score) == 0 else score


# --------------------------------------------------------------------------------------------------------------
# MuJoCo model (spec: MuJoCo model)
# --------------------------------------------------------------------------------------------------------------

_XML_TEMPLATE = """<mujoco model="maze2d-{maze}">
  <compiler inertiafromgeom="true" angle="radian" coordinate="local"/>
  <option timestep="{timestep}" gravity="0 0 0" iterations="20" integrator="Euler"/>
  <default>
    <joint damping="1" limited="false"/>
    <geom friction=".5 .1 .1" density="1000" margin="0.002" condim="1" contype="2" conaffinity="1"/>
  </default>
  <asset>
    <texture type="2d" name="groundplane" builtin="checker" rgb1="0.2 0.3 0.4" rgb2="0.1 0.2 0.3"
             width="100" height="100"/>
    <material name="groundplane" texture="groundplane" texrepeat="20 20"/>
    <material name="wall" rgba="0.7 0.5 0.3 1"/>
    <material name="target" rgba="0.6 0.3 0.3 1"/>
  </asset>
  <visual>
    <headlight ambient=".4 .4 .4" diffuse=".8 .8 .8" specular="0.1 0.1 0.1"/>
    <map znear=".01"/>
  </visual>
  <worldbody>
    <camera name="topdown" pos="{cam_x} {cam_y} {cam_z}" xyaxes="0 1 0 -1 0 0" fovy="45"/>
    <geom name="ground" size="40 40 0.25" pos="0 0 -0.1" type="plane" contype="1" conaffinity="0"
          material="groundplane"/>
    <body name="particle" pos="{offset} {offset} 0">
      <geom name="particle_geom" type="sphere" size="{radius}" rgba="0.2 0.3 0.9 1" contype="1"/>
      <joint name="ball_x" type="slide" pos="0 0 0" axis="1 0 0"/>
      <joint name="ball_y" type="slide" pos="0 0 0" axis="0 1 0"/>
    </body>
    <body name="target" mocap="true" pos="0 0 0">
      <site name="target_site" pos="0 0 0" size="0.2" material="target"/>
    </body>
{walls}
  </worldbody>
  <actuator>
    <motor joint="ball_x" ctrlrange="-1.0 1.0" ctrllimited="true" gear="100"/>
    <motor joint="ball_y" ctrlrange="-1.0 1.0" ctrllimited="true" gear="100"/>
  </actuator>
</mujoco>
"""


def maze_xml(maze: str) -> str:
    """The MJCF of ``maze``: D4RL's point-maze model, one wall box per ``#`` at world ``(i + 1, j + 1, 0)``."""
    rows = layout(maze)
    hx, hy, hz = WALL_HALF_SIZE
    walls = "\n".join(
        f'    <geom name="wall_{i}_{j}" type="box" pos="{i + WALL_OFFSET} {j + WALL_OFFSET} 0" '
        f'size="{hx} {hy} {hz}" conaffinity="1" material="wall"/>'
        for i, j in wall_cells(maze)
    )
    extent = max(len(rows), len(rows[0]))
    return _XML_TEMPLATE.format(
        maze=maze,
        timestep=TIMESTEP,
        offset=BODY_OFFSET,
        radius=BALL_RADIUS,
        walls=walls,
        cam_x=(len(rows) + 1) / 2,
        cam_y=(len(rows[0]) + 1) / 2,
        cam_z=0.55 * extent / math.tan(math.radians(22.5)),
    )


@cache
def _compiled_model(maze: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(maze_xml(maze))


def build_model(maze: str) -> mujoco.MjModel:
    """A fresh compiled ``MjModel`` for ``maze`` (compiled once per process, then copied)."""
    return copy.copy(_compiled_model(check_maze(maze)))


def set_physics_state(model: mujoco.MjModel, data: mujoco.MjData, qpos: Any, qvel: Any) -> None:
    """Write ``qpos`` and ``qvel`` (2 values each, observation coordinates) and recompute derived quantities."""
    data.qpos[:] = np.asarray(qpos, dtype=np.float64).reshape(2)
    data.qvel[:] = np.asarray(qvel, dtype=np.float64).reshape(2)
    mujoco.mj_forward(model, data)


def physics_step(model: mujoco.MjModel, data: mujoco.MjData, ax: float, ay: float) -> None:
    """One D4RL Maze2D step (spec: step): clip the action to ``[-1, 1]``, clip ``qvel`` to ``[-5, 5]`` and write
    it back, then one ``mj_step`` with ``ctrl = action``. Plain floats keep it fast (a few microseconds)."""
    qvel = data.qvel
    vx, vy = qvel[0], qvel[1]
    if not -VELOCITY_LIMIT <= vx <= VELOCITY_LIMIT:
        qvel[0] = min(max(vx, -VELOCITY_LIMIT), VELOCITY_LIMIT)
    if not -VELOCITY_LIMIT <= vy <= VELOCITY_LIMIT:
        qvel[1] = min(max(vy, -VELOCITY_LIMIT), VELOCITY_LIMIT)
    ctrl = data.ctrl
    ctrl[0] = min(max(ax, -ACTION_LIMIT), ACTION_LIMIT)
    ctrl[1] = min(max(ay, -ACTION_LIMIT), ACTION_LIMIT)
    mujoco.mj_step(model, data)


def sparse_reward(distance: float) -> float:
    """1.0 within :data:`GOAL_RADIUS` (0.5, inclusive) of the target, else 0.0."""
    return 1.0 if distance <= GOAL_RADIUS else 0.0


def dense_reward(distance: float) -> float:
    """``exp(-distance)`` to the target."""
    return math.exp(-distance)


# --------------------------------------------------------------------------------------------------------------
# The Gymnasium environment
# --------------------------------------------------------------------------------------------------------------


class Maze2DEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """D4RL's Maze2D point-mass maze on ``mujoco``, Gymnasium API (see the module docstring and the spec).

    Args:
        maze: ``"umaze"``, ``"medium"`` or ``"large"``.
        reward_type: ``"sparse"`` (1 within 0.5 of the target) or ``"dense"`` (``exp(-distance)``).
        multi_task: draw a new random target at every reset (D4RL "Multi2D"); default single-task, target = G.
        render_mode: ``None`` or ``"rgb_array"``.
        render_size: ``(height, width)`` of rendered images in pixels.

    Observations are float64 ``(x, y, vx, vy)``; actions ``[-1, 1]^2``. The episode never terminates;
    ``gymnasium.make("rediffuser/maze2d-umaze-v1")`` adds the 300 / 600 / 800-step time limit.
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 100}  # noqa: RUF012

    def __init__(
        self,
        maze: str = "umaze",
        reward_type: str = "sparse",
        multi_task: bool = False,
        render_mode: str | None = None,
        render_size: tuple[int, int] = (480, 480),
    ) -> None:
        if reward_type not in REWARD_TYPES:
            raise ConfigError(f"unknown reward_type '{reward_type}'; choose 'sparse' or 'dense'")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ConfigError(f"unsupported render_mode '{render_mode}'; use None or 'rgb_array'")
        self.maze = check_maze(maze)
        self.reward_type = reward_type
        self.multi_task = bool(multi_task)
        self.render_mode = render_mode
        self.render_size = render_size
        self.env_name = env_name_for(self.maze, reward_type)
        self.max_episode_steps = MAX_EPISODE_STEPS[self.maze]
        self.model = build_model(self.maze)
        self.data = mujoco.MjData(self.model)
        self.observation_space = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64)
        self.action_space = spaces.Box(-ACTION_LIMIT, ACTION_LIMIT, shape=(2,), dtype=np.float32)
        self.free_cells = free_cells(self.maze)
        self.goal_cell = goal_cell(self.maze)
        self._reward = dense_reward if reward_type == "dense" else sparse_reward
        self._target = goal_xy(self.maze)
        self._target_mocap = int(self.model.body("target").mocapid[0])
        self._renderer: Any = None
        self._mujoco_render_failed = False
        self.set_target(self._target)

    # -- state and target ------------------------------------------------------------------------------------

    @property
    def target(self) -> np.ndarray:
        """The current target ``(x, y)`` in observation coordinates (a copy)."""
        return self._target.copy()

    def get_target(self) -> np.ndarray:
        """D4RL's accessor for :attr:`target`."""
        return self.target

    def set_target(self, xy: Sequence[float] | np.ndarray | None = None) -> None:
        """Set the target ``(x, y)`` (observation coordinates) and move the target marker there.

        Without ``xy``, draw a random multi-task target (free cell + ``U(-0.1, 0.1)``), as D4RL's
        ``set_target()`` does.
        """
        if xy is None:
            xy = sample_target(self.np_random, self.free_cells)
        target = np.asarray(xy, dtype=np.float64).reshape(2)
        if not np.isfinite(target).all():
            raise ValueError(f"target must be finite, got {target}")
        self._target = target
        self.data.mocap_pos[self._target_mocap] = (target[0] + BODY_OFFSET, target[1] + BODY_OFFSET, 0.0)

    def set_state(self, qpos: Sequence[float] | np.ndarray, qvel: Sequence[float] | np.ndarray) -> None:
        """Place the ball at ``qpos`` with velocity ``qvel`` (observation coordinates, 2 values each)."""
        set_physics_state(self.model, self.data, qpos, qvel)

    def _check_reset_state(self, qpos: Any, qvel: Any) -> None:
        """Refuse a requested start that is not finite, not 2 numbers each, or not inside a free cell."""
        position = np.asarray(qpos, dtype=np.float64).reshape(-1)
        velocity = np.asarray(qvel, dtype=np.float64).reshape(-1)
        if position.shape != (2,) or velocity.shape != (2,):
            raise ValueError(f"reset qpos and qvel must be 2 numbers each, got {position.tolist()} {velocity.tolist()}")
        if not (np.isfinite(position).all() and np.isfinite(velocity).all()):
            raise ValueError(f"reset qpos and qvel must be finite, got {position.tolist()}, {velocity.tolist()}")
        rows, cols = wall_mask(self.maze).shape
        inside = -0.5 <= position[0] <= rows - 0.5 and -0.5 <= position[1] <= cols - 0.5
        if not inside or distance_to_walls(self.maze, position[None])[0] <= 0.0:
            raise ValueError(f"reset qpos {position.tolist()} is not inside a free cell of the {self.maze} maze")

    def observation(self) -> np.ndarray:
        """The current observation ``(x, y, vx, vy)`` as float64."""
        return np.concatenate([self.data.qpos, self.data.qvel])

    # -- Gymnasium API ---------------------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset as D4RL does (uniform free cell + noise); options may override ``qpos``, ``qvel``, ``target``.

        In multi-task mode a new random target is drawn after the ball is placed (D4RL's order).
        """
        super().reset(seed=seed)
        qpos, qvel = sample_reset_state(self.np_random, self.free_cells)
        options = options or {}
        if "qpos" in options or "qvel" in options:
            self._check_reset_state(options.get("qpos", qpos), options.get("qvel", qvel))
        self.set_state(options.get("qpos", qpos), options.get("qvel", qvel))
        if "target" in options:
            self.set_target(options["target"])
        elif self.multi_task:
            self.set_target(sample_target(self.np_random, self.free_cells))
        obs = self.observation()
        return obs, {"target": self.target, "distance": self._distance(obs)}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Clip, step the physics once, and reward the *new* position against the target (spec: step)."""
        ax, ay = np.asarray(action, dtype=np.float64).reshape(2).tolist()
        if not (math.isfinite(ax) and math.isfinite(ay)):
            raise ValueError(f"action must be finite, got {action}")
        physics_step(self.model, self.data, ax, ay)
        obs = self.observation()
        distance = self._distance(obs)
        return obs, self._reward(distance), False, False, {"distance": distance, "success": distance <= GOAL_RADIUS}

    def _distance(self, obs: np.ndarray) -> float:
        return math.hypot(obs[0] - self._target[0], obs[1] - self._target[1])

    # -- rendering -------------------------------------------------------------------------------------------

    def render(self) -> np.ndarray | None:
        """A top-down RGB image ``(H, W, 3) uint8``: MuJoCo's offscreen renderer when an OpenGL context can be
        made (e.g. ``MUJOCO_GL=egl``), otherwise a numpy raster of walls, ball and target (:func:`raster_maze`).
        """
        if self.render_mode is None:
            return None
        image = self._render_mujoco()
        if image is not None:
            return image
        rows, cols = wall_mask(self.maze).shape
        pixels = max(8, min(self.render_size[0] // rows, self.render_size[1] // cols))
        return raster_maze(self.maze, self.data.qpos.copy(), self._target, pixels_per_cell=pixels)

    def _render_mujoco(self) -> np.ndarray | None:
        if self._mujoco_render_failed:
            return None
        try:
            with warnings.catch_warnings():  # GLFW warns before failing where there is no display
                warnings.simplefilter("ignore")
                if self._renderer is None:
                    height, width = self.render_size
                    self._renderer = mujoco.Renderer(self.model, height=height, width=width)
                self._renderer.update_scene(self.data, camera="topdown")
                return self._renderer.render().copy()
        except Exception:  # no OpenGL context available offscreen: fall back to the raster
            self._mujoco_render_failed = True
            self._renderer = None
            return None

    def close(self) -> None:
        """Release the renderer, if one was made."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


# --------------------------------------------------------------------------------------------------------------
# Pictures
# --------------------------------------------------------------------------------------------------------------

_WALL_RGB = (60, 60, 70)
_FREE_RGB = (235, 235, 225)
_BALL_RGB = (40, 80, 220)
_TARGET_RGB = (210, 50, 40)


def raster_maze(
    maze: str,
    ball_xy: Sequence[float] | np.ndarray | None = None,
    target_xy: Sequence[float] | np.ndarray | None = None,
    pixels_per_cell: int = 32,
) -> np.ndarray:
    """A top-down ``uint8`` RGB picture of ``maze`` (rows down, columns right, as the layout text reads), with
    walls drawn where the physics has them (shifted by -0.2 in observation coordinates)."""
    rows, cols = wall_mask(maze).shape
    ppc = int(pixels_per_cell)
    # pixel centre (p, q) -> observation coordinates; the picture spans cells' wall boxes exactly
    xs = (np.arange(rows * ppc) + 0.5) / ppc + WALL_SHIFT - 0.5
    ys = (np.arange(cols * ppc) + 0.5) / ppc + WALL_SHIFT - 0.5
    image = np.empty((rows * ppc, cols * ppc, 3), dtype=np.uint8)
    image[:] = _FREE_RGB
    image[np.repeat(np.repeat(wall_mask(maze), ppc, axis=0), ppc, axis=1)] = _WALL_RGB
    for xy, radius, rgb in ((target_xy, 0.2, _TARGET_RGB), (ball_xy, BALL_RADIUS, _BALL_RGB)):
        if xy is not None:
            inside = (xs[:, None] - float(xy[0])) ** 2 + (ys[None, :] - float(xy[1])) ** 2 <= radius**2
            image[inside] = rgb
    return image


def plot_maze(
    ax: Any,
    env_name: str,
    paths: Sequence[np.ndarray] | Mapping[str, np.ndarray] = (),
    start: Sequence[float] | np.ndarray | None = None,
    goal: Sequence[float] | np.ndarray | None = None,
    title: str | None = None,
    styles: Sequence[Mapping[str, Any]] | None = None,
) -> Any:
    """Draw ``env_name``'s maze on a Matplotlib ``ax`` with any number of paths (planned, executed, ...).

    Args:
        ax: a Matplotlib Axes.
        env_name: a Maze2D name (``maze2d-umaze-v1``, ``maze2d-large-dense-v1``, ...) or a layout (``umaze``).
        paths: arrays ``(T, >=2)`` of observations (``x``, ``y`` first); a mapping labels them in a legend.
        start: ``(x, y)`` marked with a circle. goal: ``(x, y)`` marked with a star and its 0.5 success radius.
        title: optional axes title.
        styles: optional per-path keyword dicts for ``ax.plot`` (colour, linestyle, ...).

    Returns ``ax``. Orientation matches the layout text: rows (``x``) downwards, columns (``y``) rightwards.
    """
    from matplotlib.patches import Circle, Rectangle

    maze = env_name if env_name in LAYOUTS else parse_env_name(env_name)[0]
    rows, cols = wall_mask(maze).shape
    low = WALL_SHIFT - 0.5
    ax.add_patch(Rectangle((low, low), cols, rows, facecolor="#ebebe1", edgecolor="none", zorder=0))
    for x_min, _, y_min, _ in wall_boxes(maze):
        ax.add_patch(Rectangle((y_min, x_min), 1.0, 1.0, facecolor="#3c3c46", edgecolor="none", zorder=1))
    labelled = isinstance(paths, Mapping)
    items = list(paths.items()) if isinstance(paths, Mapping) else [(None, p) for p in paths]
    for k, (label, path) in enumerate(items):
        points = np.asarray(path, dtype=np.float64)
        style = dict(styles[k]) if styles is not None and k < len(styles) else {}
        style.setdefault("linewidth", 1.5)
        ax.plot(points[:, 1], points[:, 0], label=label, zorder=3, **style)
    if goal is not None:
        ax.add_patch(Circle((goal[1], goal[0]), GOAL_RADIUS, fill=False, linestyle="--", color="#d23228", zorder=2))
        ax.plot([goal[1]], [goal[0]], marker="*", markersize=14, color="#d23228", linestyle="none", zorder=4)
    if start is not None:
        ax.plot([start[1]], [start[0]], marker="o", markersize=8, color="#2a9d3a", linestyle="none", zorder=4)
    ax.set_xlim(low, low + cols)
    ax.set_ylim(low + rows, low)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if labelled and items:
        ax.legend(loc="upper right", fontsize="small")
    if title:
        ax.set_title(title)
    return ax
