"""D4RL's waypoint controller for Maze2D, with vectorised Q-iteration (spec: The expert that generated the datasets).

The controller, on a new target cell:

1. rounds the start position and the target to grid cells (:func:`~rediffuser.envs.maze2d.xy_to_cell`);
2. solves the grid MDP over *all* cells of the layout (walls included, so a ball pressed into a wall's rounding
   region still plans): actions stay, up ``(0, -1)``, down ``(0, +1)``, left ``(-1, 0)``, right ``(+1, 0)`` on
   ``(row, col)``; a move into a wall or off the grid stays put; reward 1 for being in the target cell. Hard
   Q-iteration, ``Q(s, a) = r(s) + 0.99 * max_a' Q(s', a')``, 50 iterations from zero;
3. rolls out the greedy actions (first maximum on ties, as ``np.argmax``) for at most 100 steps; each visited
   cell is a waypoint minus ``U(0, 1) * 0.2`` per axis, except the target cell, which is exact.

Each step it aims at the current waypoint with ``clip(10 * (waypoint - position) - 1 * velocity, -1, 1)``,
advances when within 0.1 of the waypoint and the position moved less than 0.1 since the last call, and reports
``done`` when within 0.1 of the target cell and nearly still.

D4RL rebuilds the grid matrices and runs the 50 backups in Python loops at every goal switch. Here the
transition table is built once per maze and the Q-iteration runs for every possible target at once in numpy;
the greedy next cell for each (target, cell) pair is then a table lookup (:func:`greedy_next_cells`). The
values are bit-identical to the per-target loop (same float operations, same tie-breaking), which the tests
check against a direct transcription of D4RL's backup.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import cache

import numpy as np

from rediffuser.envs.maze2d import ACTION_LIMIT, check_maze, wall_mask

GRID_ACTIONS: tuple[tuple[int, int], ...] = ((0, 0), (0, -1), (0, 1), (-1, 0), (1, 0))  # stay, up, down, left, right
Q_ITERATIONS = 50
DISCOUNT = 0.99
MAX_ROLLOUT = 100
WAYPOINT_NOISE = 0.2
P_GAIN = 10.0
D_GAIN = -1.0
SOLVE_THRESHOLD = 0.1
VELOCITY_THRESHOLD = 0.1


def grid_transitions(walls: np.ndarray) -> np.ndarray:
    """Deterministic grid transition table ``(rows * cols, 5)``: next cell index for each cell and action.

    Cells are indexed row-major (``row * cols + col``). A move into a wall or off the grid stays put (D4RL's
    legal-move rule); wall cells are states too, with the same rule.
    """
    rows, cols = walls.shape
    r, c = np.meshgrid(np.arange(rows), np.arange(cols), indexing="ij")
    table = np.empty((rows * cols, len(GRID_ACTIONS)), dtype=np.int64)
    for a, (dr, dc) in enumerate(GRID_ACTIONS):
        nr, nc = r + dr, c + dc
        inside = (nr >= 0) & (nr < rows) & (nc >= 0) & (nc < cols)
        nr, nc = np.where(inside, nr, r), np.where(inside, nc, c)
        blocked = walls[nr, nc] & ((dr, dc) != (0, 0))
        table[:, a] = np.where(blocked, r * cols + c, nr * cols + nc).reshape(-1)
    return table


def q_iteration(
    transitions: np.ndarray,
    targets: np.ndarray,
    iterations: int = Q_ITERATIONS,
    discount: float = DISCOUNT,
) -> np.ndarray:
    """Hard Q-iteration for several targets at once: ``Q[k, s, a]`` for target cell ``targets[k]``.

    ``Q(s, a) = r(s) + discount * V(next(s, a))``, ``V = max_a Q``, ``r(s) = 1`` iff ``s`` is the target,
    starting from ``Q = 0``.
    """
    n_states = transitions.shape[0]
    targets = np.asarray(targets, dtype=np.int64).reshape(-1)
    rewards = np.zeros((len(targets), n_states))
    rewards[np.arange(len(targets)), targets] = 1.0
    values = np.zeros((len(targets), n_states))
    q = np.zeros((len(targets), n_states, transitions.shape[1]))
    for _ in range(iterations):
        q = rewards[:, :, None] + discount * values[:, transitions]
        values = q.max(axis=2)
    return q


@cache
def greedy_next_cells(maze: str) -> np.ndarray:
    """``table[target, cell]`` = the cell the greedy grid policy for ``target`` moves to from ``cell``.

    Computed once per maze for every target cell (read-only array).
    """
    walls = wall_mask(check_maze(maze))
    transitions = grid_transitions(walls)
    n_states = transitions.shape[0]
    q = q_iteration(transitions, np.arange(n_states))
    greedy = q.argmax(axis=2)  # first maximum on ties, like D4RL's np.argmax
    table = transitions[np.arange(n_states)[None, :], greedy]
    table.setflags(write=False)
    return table


def plan_cells(maze: str, start: tuple[int, int], target: tuple[int, int]) -> list[tuple[int, int]]:
    """The greedy grid rollout from ``start`` to ``target``: the cells visited after ``start``, at most 100,
    ending with ``target`` when it is reached (D4RL appends a cell per step, repeats included)."""
    walls = wall_mask(check_maze(maze))
    rows, cols = walls.shape
    for name, (r, c) in (("start", start), ("target", target)):
        if not (0 <= r < rows and 0 <= c < cols):
            raise ValueError(f"{name} cell {(r, c)} lies outside the {rows}x{cols} maze '{maze}'")
    table = greedy_next_cells(maze)
    goal = target[0] * cols + target[1]
    state = start[0] * cols + start[1]
    cells = []
    for _ in range(MAX_ROLLOUT):
        state = int(table[goal, state])
        cells.append(divmod(state, cols))
        if state == goal:
            break
    return cells


class WaypointExpert:
    """D4RL's ``WaypointController`` (p = 10, d = -1), see the module docstring.

    Args:
        maze: ``"umaze"``, ``"medium"`` or ``"large"``.
        rng: the generator for the waypoint noise (``U(0, 1) * 0.2``); a fresh unseeded one if omitted.

    It keeps its waypoints until the target *cell* changes. D4RL's reference score (``ref_max``) reused one
    controller across episodes with the same target, so it chased stale waypoints; call :meth:`reset` (or make
    a new expert) at every episode for the stronger re-created expert.
    """

    def __init__(self, maze: str, rng: np.random.Generator | None = None) -> None:
        self.maze = check_maze(maze)
        self.rng = rng if rng is not None else np.random.default_rng()
        greedy_next_cells(self.maze)  # warm the per-maze table
        self._target_cell: tuple[int, int] | None = None
        self._waypoints: list[tuple[float, float]] = []
        self._index = 0
        self._prev = (0.0, 0.0)

    def reset(self) -> None:
        """Forget the current target and waypoints; the next call plans afresh."""
        self._target_cell = None
        self._waypoints = []
        self._index = 0

    @property
    def waypoints(self) -> np.ndarray:
        """The current waypoints ``(n, 2)`` (the last one is the target cell)."""
        return np.array(self._waypoints, dtype=np.float64).reshape(-1, 2)

    @property
    def waypoint_index(self) -> int:
        """Index of the waypoint being chased."""
        return self._index

    def _new_target(self, x: float, y: float, cell: tuple[int, int]) -> None:
        start = (round(x), round(y))
        cells = plan_cells(self.maze, start, cell)
        noisy = [c != cell for c in cells]
        noise = self.rng.uniform(size=(sum(noisy), 2)) * WAYPOINT_NOISE
        waypoints, k = [], 0
        for (r, c), is_noisy in zip(cells, noisy, strict=True):
            if is_noisy:
                waypoints.append((r - float(noise[k, 0]), c - float(noise[k, 1])))
                k += 1
            else:
                waypoints.append((float(r), float(c)))
        self._waypoints = waypoints
        self._index = 0
        self._prev = (float(start[0]), float(start[1]))
        self._target_cell = cell

    def act_xy(self, x: float, y: float, vx: float, vy: float, tx: float, ty: float) -> tuple[float, float, bool]:
        """One control step on plain floats (the fast path); returns ``(ax, ay, done)``."""
        cell = (round(tx), round(ty))
        if cell != self._target_cell:
            self._new_target(x, y, cell)
        gx, gy = float(cell[0]), float(cell[1])
        moved = math.hypot(self._prev[0] - x, self._prev[1] - y)
        solved = math.hypot(x - gx, y - gy) < SOLVE_THRESHOLD and moved < VELOCITY_THRESHOLD
        wx, wy = (gx, gy) if solved else self._waypoints[self._index]
        ax = P_GAIN * (wx - x) + D_GAIN * vx
        ay = P_GAIN * (wy - y) + D_GAIN * vy
        if (
            not solved
            and math.hypot(x - wx, y - wy) < SOLVE_THRESHOLD
            and moved < VELOCITY_THRESHOLD
            and self._index < len(self._waypoints) - 1
        ):
            self._index += 1
        self._prev = (x, y)
        return min(max(ax, -ACTION_LIMIT), ACTION_LIMIT), min(max(ay, -ACTION_LIMIT), ACTION_LIMIT), solved

    def act(
        self,
        position: Sequence[float] | np.ndarray,
        velocity: Sequence[float] | np.ndarray,
        target: Sequence[float] | np.ndarray,
    ) -> tuple[np.ndarray, bool]:
        """D4RL's ``get_action(position, velocity, target)``: the action ``(2,)`` and whether the task is done."""
        ax, ay, done = self.act_xy(
            float(position[0]),
            float(position[1]),
            float(velocity[0]),
            float(velocity[1]),
            float(target[0]),
            float(target[1]),
        )
        return np.array([ax, ay]), done

    def __call__(self, observation: np.ndarray, target: Sequence[float] | np.ndarray) -> np.ndarray:
        """Policy form: the action for an observation ``(x, y, vx, vy)`` and a target ``(x, y)``."""
        return self.act(observation[:2], observation[2:4], target)[0]
