"""A scripted inverse-kinematics expert that stacks the four blocks into one tower, one operation at a time.

A tower is built in a random block order in 3 pick-and-place operations, each recorded as its own demonstration
that starts where the previous ended, at all-zero joints (arm straight up). One operation:

1. a joint-space move to above the block at a safe height;
2. a straight descent, with inverse kinematics at every control step, until the end-effector touches the block's top;
3. attach, hold 4 steps; lift straight up to the safe height;
4. a joint-space move to above the target (the tower's top block), with an optional random yaw and offset;
5. a straight descent until the carried block is 5 mm above the target's top; release, hold 4 steps;
6. retreat straight up, a joint-space move home, an idle tail (at least 4 rows, and as many as make the
   operation 200 rows long, so that windows of 128 start anywhere up to row 72: before the grasp, while the block
   is carried, at the release).

The motions are fast enough (0.1 rad or 2.5 cm per plan step before the speed factor) that the block is released
within the first 128 states of an operation: a plan of the protocol's horizon holds a whole pick-and-place. At
half that speed (generator version 1) the release came at step 139 of 207 in the median operation, only a third
of operations released within 128, and even the expert cut to 128 states scored 50
(``results/kuka/probes/expert-h128.json``). Generator version 2 padded operations to only 136 rows: every window
then started within 9 rows of home, none while a block was carried, and a quick Diffuser trained on them never
raised an attached flag (0.0 at 6k-18k steps, ``results/kuka/curve-v2/``); version 3 pads to 200.

The safe height is ``max(source, target height) + 0.09 + U(0.12, 0.17)`` m so that a carried block clears the
tower; a random speed factor in ``[0.8, 1.25]`` scales every motion. The scene is driven by exactly the
evaluation controller and attach rule (:meth:`~rediffuser.envs.kuka.KukaScene.execute`), one recorded row per plan
step. An operation is kept only if the block lands within 2 cm horizontally of where it was placed, at
``0.06 +- 0.01`` m above the target, and no other block moved more than 1 cm (:func:`check_operation`); a failed
operation ends its tower.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from rediffuser.envs.kuka import (
    ARM_JOINTS,
    BLOCK_HEIGHT,
    BLOCKS,
    EE_LINK,
    EE_OFFSET,
    FLAG_INDICES,
    STATE_DIM,
    KukaScene,
    block_columns,
)

JOINT_STEP = 0.1  # largest joint change per plan step of a joint-space move (rad, before the speed factor)
CARTESIAN_STEP = 0.025  # end-effector travel per plan step of a straight move (m, before the speed factor)
HOLD_STEPS = 4
PLACE_CLEARANCE = 0.005
LAND_HORIZONTAL = 0.02
LAND_VERTICAL = 0.01
OTHERS_MOVED = 0.01
IK_TOLERANCE = 0.001


@dataclass(frozen=True)
class ExpertConfig:
    """The expert's randomisation."""

    speed_low: float = 0.8
    speed_high: float = 1.25
    safe_low: float = 0.12
    safe_high: float = 0.17
    place_offset: float = 0.02  # +- this (m) horizontally around the target's centre
    place_yaw: float = 0.3  # +- this (rad) of the gripper's yaw while placing
    idle_low: int = 4
    idle_high: int = 12
    min_length: int = 200  # the idle tail extends an operation to at least this many rows


@dataclass
class Operation:
    """One recorded pick-and-place: states ``[T, 39]`` (row 0 = the start), rewards ``[T]``, and its check."""

    states: np.ndarray
    rewards: np.ndarray
    block: int
    target: int
    kept: bool
    placement_error: float
    others_moved: float
    info: dict[str, float] = field(default_factory=dict)


def down_orientation(p, yaw: float) -> list[float]:
    """The last link's orientation with its z axis pointing down, turned by ``yaw`` about the vertical."""
    return list(p.getQuaternionFromEuler([math.pi, 0.0, yaw]))


class IKExpert:
    """Drives one :class:`KukaScene` through pick-and-place operations and records them."""

    def __init__(self, scene: KukaScene, rng: np.random.Generator, config: ExpertConfig = ExpertConfig()) -> None:
        self.scene, self.rng, self.config = scene, rng, config
        self.p = scene.p
        self.rows: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.flags = np.zeros(BLOCKS)
        self.commanded = np.zeros(ARM_JOINTS)
        limits = [self.p.getJointInfo(scene.arm, j, physicsClientId=scene.client)[8:10] for j in range(ARM_JOINTS)]
        self.lower = [low for low, _ in limits]
        self.upper = [high for _, high in limits]
        self.ranges = [high - low for low, high in limits]

    # ------------------------------------------------------------------------------------------------ kinematics
    def solve_ik(self, ee_position: np.ndarray, yaw: float, seed: np.ndarray | None = None) -> np.ndarray:
        """Joint angles that put the end-effector at ``ee_position`` pointing down with ``yaw`` (the arm is
        restored afterwards; iterated from ``seed`` or the current joints, within the joint limits)."""
        return self._solve(ee_position, yaw, seed, rounds=1)[0]

    def reach(self, ee_position: np.ndarray, yaw: float, then: np.ndarray) -> tuple[np.ndarray, float]:
        """Joint angles that reach ``ee_position`` pointing down with a yaw ``yaw + k pi / 2`` (a block is square,
        so every quarter turn grips it alike), from which the straight move to ``then`` stays solvable: of the
        exact solutions, the one closest to the commanded joints. Returns the angles and the yaw used."""
        solutions = []
        for k in range(4):
            candidate = _wrap(yaw + k * math.pi / 2)
            joints, error = self._solve(ee_position, candidate, _reach_seed(ee_position, candidate))
            _, error_then = self._solve(then, candidate, joints)
            travel = float(np.abs(joints - self.commanded).max())
            solutions.append((max(error, error_then) >= IK_TOLERANCE, travel, k, joints, candidate))
        _, _, _, joints, chosen = min(solutions, key=lambda item: item[:3])
        return joints, chosen

    def _solve(
        self, ee_position: np.ndarray, yaw: float, seed: np.ndarray | None, rounds: int = 3
    ) -> tuple[np.ndarray, float]:
        """``rounds`` of null-space inverse kinematics from ``seed`` (which keep the posture near it and inside the
        limits, about 2 mm off), then two plain rounds that remove the residual; each angle the turn nearest the
        seed's.
        Returns the angles and the end-effector's distance to the target (infinite outside the joint limits)."""
        scene, p = self.scene, self.p
        current = scene.joints()
        start = np.asarray(current if seed is None else seed, dtype=np.float64)
        orientation = down_orientation(p, yaw)
        link_target = (np.asarray(ee_position) + np.array([0.0, 0.0, EE_OFFSET])).tolist()
        solution = start.copy()
        for round_ in range(rounds + 2):
            self._set_joints(solution)
            limits = (
                {"lowerLimits": self.lower, "upperLimits": self.upper, "jointRanges": self.ranges,
                 "restPoses": start.tolist()} if round_ < rounds else {}
            )  # fmt: skip
            solution = np.asarray(
                p.calculateInverseKinematics(scene.arm, EE_LINK, link_target, orientation, maxNumIterations=200,
                                             residualThreshold=1e-7, physicsClientId=scene.client, **limits)
            )[:ARM_JOINTS]  # fmt: skip
        solution = start + np.vectorize(_wrap)(solution - start)  # the turn of each joint nearest the seed
        self._set_joints(solution)
        error = float(np.linalg.norm(scene.end_effector()[0] - np.asarray(ee_position)))
        self._set_joints(current)
        if (solution < np.asarray(self.lower)).any() or (solution > np.asarray(self.upper)).any():
            error = math.inf
        return solution, error

    def _set_joints(self, joints: np.ndarray) -> None:
        for joint in range(ARM_JOINTS):
            self.p.resetJointState(self.scene.arm, joint, float(joints[joint]), physicsClientId=self.scene.client)

    # ------------------------------------------------------------------------------------------------ motions
    def _command(self, joints: np.ndarray) -> None:
        planned = np.zeros(STATE_DIM)
        planned[:ARM_JOINTS] = joints
        planned[list(FLAG_INDICES)] = self.flags
        self.commanded = np.asarray(joints, dtype=np.float64)
        self.rewards.append(float(self.scene.execute(planned)))
        self.rows.append(self.scene.state())

    def joint_move(self, target: np.ndarray, speed: float) -> None:
        """Move in joint space from the commanded joints to ``target`` with a smooth (cosine) profile."""
        start = self.commanded.copy()
        steps = max(2, math.ceil(np.abs(target - start).max() / (JOINT_STEP * speed)))
        for k in range(1, steps + 1):
            fraction = 0.5 - 0.5 * math.cos(math.pi * k / steps)
            self._command(start + fraction * (target - start))

    def straight_move(self, start: np.ndarray, end: np.ndarray, yaw: float, speed: float) -> None:
        """Move the end-effector along the segment ``start -> end``, inverse kinematics at every step."""
        steps = max(2, math.ceil(np.linalg.norm(end - start) / (CARTESIAN_STEP * speed)))
        for k in range(1, steps + 1):
            self._command(self.solve_ik(start + (end - start) * k / steps, yaw, seed=self.commanded))

    def hold(self, steps: int) -> None:
        for _ in range(steps):
            self._command(self.commanded)

    # ------------------------------------------------------------------------------------------------ operation
    def operation(self, block: int, target: int) -> Operation:
        """Put ``block`` on ``target`` (from and back to all-zero joints); returns the recorded operation."""
        scene, config, rng = self.scene, self.config, self.rng
        start_state = scene.state()
        self.rows, self.rewards = [start_state], [0.0]
        self.flags = np.zeros(BLOCKS)
        self.commanded = start_state[:ARM_JOINTS].copy()
        speed = float(rng.uniform(config.speed_low, config.speed_high))
        source = start_state[block_columns(block)[0]]
        goal = start_state[block_columns(target)[0]]
        safe = max(source[2], goal[2]) + BLOCK_HEIGHT / 2 + 0.09 + float(rng.uniform(config.safe_low, config.safe_high))
        grasp = source + np.array([0.0, 0.0, BLOCK_HEIGHT / 2])
        offset = rng.uniform(-config.place_offset, config.place_offset, size=2)
        yaw = float(rng.uniform(-config.place_yaw, config.place_yaw))
        place_xy = goal[:2] + offset
        place = np.array([*place_xy, goal[2] + BLOCK_HEIGHT / 2 + PLACE_CLEARANCE + BLOCK_HEIGHT])

        above_source = np.array([*grasp[:2], safe])
        joints, grasp_yaw = self.reach(above_source, 0.0, grasp)
        self.joint_move(joints, speed)
        self.straight_move(above_source, grasp, grasp_yaw, speed)
        self.flags[block] = 1.0
        self.hold(HOLD_STEPS)
        self.straight_move(grasp, above_source, grasp_yaw, speed)
        above_target = np.array([*place_xy, safe])
        joints, yaw = self.reach(above_target, yaw, place)
        self.joint_move(joints, speed)
        self.straight_move(above_target, place, yaw, speed)
        self.flags[block] = 0.0
        self.hold(HOLD_STEPS)
        self.straight_move(place, np.array([*place_xy, safe]), yaw, speed)
        self.joint_move(np.zeros(ARM_JOINTS), speed)
        idle = int(rng.integers(config.idle_low, config.idle_high + 1))
        self.hold(max(idle, config.min_length - len(self.rows)))

        states = np.stack(self.rows)
        kept, error, moved = check_operation(start_state, states[-1], block, target, place_xy)
        return Operation(states, np.asarray(self.rewards), block, target, kept, error, moved, {"speed": speed})

    def tower(self) -> list[Operation]:
        """Stack all blocks in a random order (block order[k + 1] on order[k]); stops at the first failure."""
        order = self.rng.permutation(BLOCKS)
        done: list[Operation] = []
        for below, above in itertools.pairwise(order):
            op = self.operation(int(above), int(below))
            done.append(op)
            if not op.kept:
                break
        return done


def _reach_seed(ee_position: np.ndarray, yaw: float = 0.0) -> np.ndarray:
    """An elbow-up starting guess for the inverse kinematics of a point in front of the arm (the base joint turned
    toward it), so that every solution comes from the same branch."""
    azimuth = math.atan2(float(ee_position[1]), float(ee_position[0]))
    return np.array([azimuth, 0.7, 0.0, -1.3, 0.0, 1.1, azimuth - yaw])


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def check_operation(
    before: np.ndarray, after: np.ndarray, block: int, target: int, place_xy: np.ndarray
) -> tuple[bool, float, float]:
    """Whether an operation succeeded: the block within 2 cm of ``place_xy`` horizontally and 0.06 +- 0.01 m
    above the target, no other block moved more than 1 cm. Returns ``(kept, placement error, others' largest
    move)``."""
    position = after[block_columns(block)[0]]
    target_position = after[block_columns(target)[0]]
    error = float(np.linalg.norm(position[:2] - place_xy))
    height = float(position[2] - target_position[2])
    others = [i for i in range(BLOCKS) if i != block]
    moved = max(float(np.linalg.norm(after[block_columns(i)[0]] - before[block_columns(i)[0]])) for i in others)
    kept = error <= LAND_HORIZONTAL and abs(height - BLOCK_HEIGHT) <= LAND_VERTICAL and moved <= OTHERS_MOVED
    return kept, error, moved
