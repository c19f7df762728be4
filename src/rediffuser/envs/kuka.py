"""KUKA block stacking on pybullet: the scene, the 39-number state, plan execution, the stacking reward and score.

The scene (Diffuser's stacking benchmark, rebuilt from pybullet's own package data): a 7-joint KUKA iiwa arm with
a fixed base at the origin, a 2 x 2 x 0.1 m floor whose top is at z = 0, and four 0.2 x 0.2 x 0.06 m blocks of
0.068 kg on a circle of radius 0.6 m at random angles (yaw 0, bounding boxes not overlapping). Only the arm's last
link collides with the blocks (the reference arm has no other collision geometry near them).

State (39 numbers): 7 joint angles, then per block position (3), quaternion x y z w canonicalised to w >= 0 (4),
attached flag (1); the flags are at indices 14, 22, 30, 38.

Executing one plan step (:meth:`KukaScene.execute`): position-control the joints to the planned state's first 7
numbers (gain 1); for each block whose planned flag is > 0.5, fix it to the end-effector (0.045 m beyond the last
link's flange) at its current relative pose (no distance check, as the reference), else release it and zero its
velocity; then 10 physics steps of 1/240 s.

Reward (:class:`StackTracker`): block i is *on* block j when their horizontal distance is < 0.2, i is more than
0.05 higher and neither is attached; a pair once seen stays counted for the episode. The episode's value is the
largest number of blocks any one block has been on (0..3) and the reward is its increase, so the return is the
final value; the score is ``100 * return / 3``. The reference checked i's flag twice (j may be carried):
``reference_flag_bug=True`` reproduces that.
"""

from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from rediffuser.errors import ConfigError

ARM_JOINTS = 7
EE_LINK = 6
EE_OFFSET = 0.045  # the end-effector point beyond the last link's flange, along the link's z axis (m)
BLOCKS = 4
BLOCK_HALF_EXTENTS = (0.1, 0.1, 0.03)
BLOCK_HEIGHT = 2 * BLOCK_HALF_EXTENTS[2]
BLOCK_MASS = 0.068
RING_RADIUS = 0.6
PHYSICS_STEPS_PER_PLAN_STEP = 10
STATE_DIM = ARM_JOINTS + 8 * BLOCKS  # 39
FLAG_INDICES = tuple(ARM_JOINTS + 8 * i + 7 for i in range(BLOCKS))  # 14, 22, 30, 38
MAX_VALUE = BLOCKS - 1
ON_HORIZONTAL = 0.2
ON_VERTICAL = 0.05
STAGES = 3
PLAN_HORIZON = 128


def block_columns(i: int) -> tuple[slice, slice, int]:
    """Column slices of block ``i``'s position and quaternion in the state, and its flag's column."""
    start = ARM_JOINTS + 8 * i
    return slice(start, start + 3), slice(start + 3, start + 7), start + 7


def canonical_quaternion(quaternion: np.ndarray) -> np.ndarray:
    """``q`` or ``-q``, whichever has ``w >= 0`` (a rotation has two quaternions; signs flip in transport)."""
    quaternion = np.asarray(quaternion, dtype=np.float64)
    return -quaternion if quaternion[..., 3] < 0 else quaternion


def score(episode_return: float | np.ndarray) -> float | np.ndarray:
    """The stacking score ``100 * return / 3`` (partial credit, not a success rate)."""
    return 100.0 * np.asarray(episode_return, dtype=np.float64) / MAX_VALUE


class StackTracker:
    """The stacking reward: pairs ``(i on j)`` seen so far and the episode's value (the module docstring's rule)."""

    def __init__(self, reference_flag_bug: bool = False) -> None:
        self.reference_flag_bug = reference_flag_bug
        self.on = np.zeros((BLOCKS, BLOCKS), dtype=bool)

    @property
    def value(self) -> int:
        """The largest number of blocks one block has been on (0..3)."""
        return int(self.on.sum(axis=1).max())

    def update(self, state: np.ndarray) -> int:
        """Record the pairs ``state`` shows; return the reward (the increase of the value)."""
        before = self.value
        positions = np.stack([state[block_columns(i)[0]] for i in range(BLOCKS)])
        attached = np.array([state[block_columns(i)[2]] > 0.5 for i in range(BLOCKS)])
        for i in range(BLOCKS):
            for j in range(BLOCKS):
                if i == j:
                    continue
                free = not attached[i] and not (attached[i] if self.reference_flag_bug else attached[j])
                near = math.hypot(*(positions[i, :2] - positions[j, :2])) < ON_HORIZONTAL
                if free and near and positions[i, 2] - positions[j, 2] > ON_VERTICAL:
                    self.on[i, j] = True
        return self.value - before


def _pybullet():
    try:
        import pybullet
        import pybullet_data
    except ImportError:  # pragma: no cover - the kuka extra is part of the test install
        raise ConfigError("the KUKA stacking scene needs pybullet; install it with: pip install -e '.[kuka]'") from None
    return pybullet, pybullet_data


@dataclass(frozen=True)
class Camera:
    """A fixed camera for renders of the scene (pybullet's CPU renderer, headless)."""

    width: int = 320
    height: int = 240
    target: tuple[float, float, float] = (0.0, 0.0, 0.25)
    distance: float = 1.9
    yaw: float = 45.0
    pitch: float = -35.0


class KukaScene:
    """One stacking scene in its own headless pybullet client (DIRECT mode).

    Args:
        reference_flag_bug: count ``i on j`` while j is carried, as the reference's reward did.
    """

    def __init__(self, reference_flag_bug: bool = False) -> None:
        self.p, self._data = _pybullet()
        self.client = self.p.connect(self.p.DIRECT)
        self.reference_flag_bug = reference_flag_bug
        self.tracker = StackTracker(reference_flag_bug)
        self.constraints: list[int | None] = [None] * BLOCKS
        self.arm = -1
        self.blocks: list[int] = []

    # ------------------------------------------------------------------------------------------------ setup
    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        return getattr(self.p, name)(*args, physicsClientId=self.client, **kwargs)

    def reset(self, rng: np.random.Generator, angles: np.ndarray | None = None) -> np.ndarray:
        """Reload the scene (joints zero, blocks at random non-overlapping angles, or at ``angles``); return the
        state."""
        p = self.p
        self._call("resetSimulation")
        self._call("setGravity", 0.0, 0.0, -9.81)
        self._call("setAdditionalSearchPath", self._data.getDataPath())
        floor_shape = self._call("createCollisionShape", p.GEOM_BOX, halfExtents=[1.0, 1.0, 0.05])
        self._call("createMultiBody", 0.0, floor_shape, -1, [0.0, 0.0, -0.05])
        self.arm = self._call("loadURDF", "kuka_iiwa/model.urdf", [0.0, 0.0, 0.0], useFixedBase=True)
        angles = block_angles(rng) if angles is None else np.asarray(angles, dtype=np.float64)
        shape = self._call("createCollisionShape", p.GEOM_BOX, halfExtents=list(BLOCK_HALF_EXTENTS))
        visual = self._call("createVisualShape", p.GEOM_BOX, halfExtents=list(BLOCK_HALF_EXTENTS),
                            rgbaColor=[0.8, 0.5, 0.2, 1.0])  # fmt: skip
        self.blocks = []
        for angle in angles:
            position = [RING_RADIUS * math.cos(angle), RING_RADIUS * math.sin(angle), BLOCK_HALF_EXTENTS[2]]
            self.blocks.append(self._call("createMultiBody", BLOCK_MASS, shape, visual, position))
        for block in self.blocks:
            for link in range(-1, EE_LINK):
                self._call("setCollisionFilterPair", self.arm, block, link, -1, 0)
        for joint in range(ARM_JOINTS):
            self._call("resetJointState", self.arm, joint, 0.0)
        self.constraints = [None] * BLOCKS
        self.tracker = StackTracker(self.reference_flag_bug)
        return self.state()

    # ------------------------------------------------------------------------------------------------ state
    def joints(self) -> np.ndarray:
        return np.array([self._call("getJointState", self.arm, j)[0] for j in range(ARM_JOINTS)])

    def state(self, flags: bool = True) -> np.ndarray:
        """The 39-number state (``flags=False``: every attached flag 0, as a plan is conditioned)."""
        state = np.zeros(STATE_DIM)
        state[:ARM_JOINTS] = self.joints()
        for i, block in enumerate(self.blocks):
            position, quaternion = self._call("getBasePositionAndOrientation", block)
            pos_cols, quat_cols, flag_col = block_columns(i)
            state[pos_cols] = position
            state[quat_cols] = canonical_quaternion(np.asarray(quaternion))
            state[flag_col] = float(flags and self.constraints[i] is not None)
        return state

    def end_effector(self) -> tuple[np.ndarray, np.ndarray]:
        """The end-effector point (0.045 m beyond the last link's flange) and the last link's orientation."""
        link = self._call("getLinkState", self.arm, EE_LINK, computeForwardKinematics=True)
        position, orientation = self.p.multiplyTransforms(link[4], link[5], [0.0, 0.0, EE_OFFSET], [0, 0, 0, 1])
        return np.asarray(position), np.asarray(orientation)

    # ------------------------------------------------------------------------------------------------ control
    def execute(self, planned: np.ndarray) -> int:
        """One plan step toward the planned state ``planned`` (39 numbers); returns the stacking reward."""
        planned = np.asarray(planned, dtype=np.float64)
        self._call("setJointMotorControlArray", self.arm, list(range(ARM_JOINTS)), self.p.POSITION_CONTROL,
                   targetPositions=planned[:ARM_JOINTS].tolist(), positionGains=[1.0] * ARM_JOINTS)  # fmt: skip
        for i, flag_col in enumerate(FLAG_INDICES):
            if planned[flag_col] > 0.5:
                if self.constraints[i] is None:
                    self.constraints[i] = self._attach(self.blocks[i])
            else:
                if self.constraints[i] is not None:
                    self._call("removeConstraint", self.constraints[i])
                    self.constraints[i] = None
                self._call("resetBaseVelocity", self.blocks[i], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
        for _ in range(PHYSICS_STEPS_PER_PLAN_STEP):
            self._call("stepSimulation")
        return self.tracker.update(self.state())

    def _attach(self, block: int) -> int:
        """A fixed constraint holding ``block`` to the last link at their current relative pose."""
        link = self._call("getLinkState", self.arm, EE_LINK, computeForwardKinematics=True)
        block_pose = self._call("getBasePositionAndOrientation", block)
        inverse = self.p.invertTransform(link[0], link[1])
        relative_position, relative_orientation = self.p.multiplyTransforms(*inverse, *block_pose)
        return self._call(
            "createConstraint", self.arm, EE_LINK, block, -1, self.p.JOINT_FIXED, [0.0, 0.0, 0.0],
            parentFramePosition=relative_position, childFramePosition=[0.0, 0.0, 0.0],
            parentFrameOrientation=relative_orientation, childFrameOrientation=[0.0, 0.0, 0.0, 1.0],
        )  # fmt: skip

    def render(self, camera: Camera = Camera()) -> np.ndarray:
        """An ``[height, width, 3]`` uint8 image of the scene (pybullet's CPU renderer)."""
        view = self.p.computeViewMatrixFromYawPitchRoll(list(camera.target), camera.distance, camera.yaw,
                                                        camera.pitch, 0.0, 2)  # fmt: skip
        projection = self.p.computeProjectionMatrixFOV(50.0, camera.width / camera.height, 0.05, 10.0)
        _, _, rgba, _, _ = self._call("getCameraImage", camera.width, camera.height, view, projection,
                                      renderer=self.p.ER_TINY_RENDERER)  # fmt: skip
        return np.asarray(rgba, dtype=np.uint8).reshape(camera.height, camera.width, 4)[..., :3].copy()

    def close(self) -> None:
        if self.client >= 0:
            self.p.disconnect(physicsClientId=self.client)
            self.client = -1

    def __del__(self) -> None:  # pragma: no cover - best effort at interpreter exit
        with contextlib.suppress(Exception):
            self.close()


def block_angles(rng: np.random.Generator) -> np.ndarray:
    """Four angles on the ring whose blocks' axis-aligned bounding boxes do not overlap (rejection sampling)."""
    while True:
        angles = rng.uniform(0.0, 2.0 * math.pi, size=BLOCKS)
        xy = RING_RADIUS * np.stack([np.cos(angles), np.sin(angles)], axis=1)
        gaps = np.abs(xy[:, None, :] - xy[None, :, :])
        overlap = (gaps < 2 * BLOCK_HALF_EXTENTS[0]).all(axis=-1) & ~np.eye(BLOCKS, dtype=bool)
        if not overlap.any():
            return angles


class KukaStackingEnv(gym.Env):
    """``gymnasium.make("rediffuser/kuka-stacking-v0")``: the stacking scene as a Gymnasium environment.

    Observation: the 39-number state (flags = which blocks are attached now). Action: a planned next state (39
    numbers; only the 7 joint targets and the 4 attach flags are used), executed as one plan step. Reward: the
    increase of the stacking value; ``info["score"]`` is the episode's score so far. The time limit (3 plans of
    128 states) is set at registration. ``render_mode="rgb_array"`` renders with :class:`Camera`.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 24}

    def __init__(self, render_mode: str | None = None, reference_flag_bug: bool = False) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"unknown render_mode '{render_mode}'; the stacking scene renders 'rgb_array'")
        self.render_mode = render_mode
        self.scene = KukaScene(reference_flag_bug)
        low = np.full(STATE_DIM, -np.inf, dtype=np.float32)
        self.observation_space = gym.spaces.Box(low, -low, dtype=np.float32)
        self.action_space = gym.spaces.Box(low, -low, dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        state = self.scene.reset(self.np_random)
        return state.astype(np.float32), {"score": 0.0}

    def step(self, action: np.ndarray):
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (STATE_DIM,) or not np.isfinite(action).all():
            raise ConfigError(f"a stacking action is a finite planned state of {STATE_DIM} numbers")
        reward = self.scene.execute(action)
        info = {"score": float(score(self.scene.tracker.value)), "value": self.scene.tracker.value}
        return self.scene.state().astype(np.float32), float(reward), False, False, info

    def render(self) -> np.ndarray | None:
        return self.scene.render() if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        self.scene.close()


class KukaEpisodes:
    """``episodes`` stacking episodes in lockstep (an episode batch of the rollout harness, ``stages`` control).

    Episode ``k`` of evaluation seed ``seed`` draws its block angles from ``numpy``'s generator seeded with
    ``(seed, k)``. Each plan is conditioned on the current state with every flag 0 (:attr:`observations`); the
    harness executes plan states ``1 .. H - 1`` through :meth:`follow` and :meth:`step`.
    """

    def __init__(
        self, env_name: str, episodes: int, seed: int, multi_task: bool = False, reference_flag_bug: bool = False,
        first: int = 0,
    ) -> None:  # fmt: skip
        if multi_task:
            raise ConfigError("KUKA stacking has no multi-task mode; drop --multi-task")
        self.env_name = "kuka-stacking-v0"
        self.scenes = [KukaScene(reference_flag_bug) for _ in range(episodes)]
        for k, scene in enumerate(self.scenes, first):
            scene.reset(np.random.default_rng([seed, k]))
        self.goals = None
        self.running = np.ones(episodes, dtype=bool)
        self.max_steps = STAGES * PLAN_HORIZON
        self.returns = np.zeros(episodes)
        self.bug_returns = np.zeros(episodes)  # the reference's reward rule, kept beside the stated one
        self._bug_trackers = [StackTracker(reference_flag_bug=True) for _ in range(episodes)]
        self.steps = np.zeros(episodes, dtype=np.int64)

    @property
    def observations(self) -> np.ndarray:
        return np.stack([scene.state(flags=False) for scene in self.scenes]).astype(np.float32)

    def follow(self, plans: list, t: int) -> np.ndarray:
        """The planned states the scenes move to at plan step ``t`` (state ``t + 1`` of each plan)."""
        return np.stack([plan.observations[min(t + 1, len(plan.observations) - 1)] for plan in plans])

    def step(self, rows: np.ndarray, actions: np.ndarray) -> None:
        for row, planned in zip(rows, actions, strict=True):
            scene = self.scenes[row]
            self.returns[row] += scene.execute(planned)
            tracker = self._bug_trackers[row]
            tracker.update(scene.state())
            self.bug_returns[row] = tracker.value
            self.steps[row] += 1

    def results(self) -> dict[str, Any]:
        returns = self.returns
        return {
            "raw_returns": returns.tolist(),
            "normalized_scores": score(returns).tolist(),
            "success_rate": float(np.mean(returns >= MAX_VALUE)),
            "reference_rule_scores": score(self.bug_returns).tolist(),
            "lengths": self.steps.tolist(),
        }

    def close(self) -> None:
        for scene in self.scenes:
            scene.close()


def kuka_episodes(env_name: str, episodes: int, seed: int, multi_task: bool = False, first: int = 0) -> KukaEpisodes:
    """The task registry's entry point for evaluation episodes (``first``: the index of the batch's first episode)."""
    return KukaEpisodes(env_name, episodes, seed, multi_task, first=first)
