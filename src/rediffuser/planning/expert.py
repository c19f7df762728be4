"""The KUKA inverse-kinematics expert as a planner: the positive control of the stacking evaluation.

At every plan-and-execute stage it rebuilds the observed scene in a scratch pybullet client (joints and block
poses from the observation), lets :class:`~rediffuser.envs.kuka_expert.IKExpert` perform the next operation of a
tower there, and hands the recorded states over as the plan, which the evaluation controller then executes in
the real scene. Row ``k`` of a call stacks its blocks in the order drawn from ``(seed, k)``; the operation due is
read from the observation (as many as there are raised blocks are done). A score near 100 shows that the state
layout, the controller, the attach rule and the reward agree with the demonstrations. With ``horizon`` every plan
is cut to its first ``horizon`` states, as a Diffuser's are (128): what a perfect imitator of the demonstrations
can score under the protocol.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from rediffuser.envs.kuka import BLOCKS, KukaScene, block_columns
from rediffuser.envs.kuka_expert import IKExpert
from rediffuser.planning.base import Plan

RAISED = 0.05  # a block whose centre is this high (m) sits on another


class ExpertPlanner:
    """Plans the next pick-and-place of each episode's tower with the IK expert (one operation per stage)."""

    name = "expert"

    def __init__(self, seed: int = 0, horizon: int | None = None) -> None:
        if horizon is not None and horizon < 2:
            raise ValueError(f"horizon must be at least 2 states, got {horizon}")
        self.seed, self.horizon = seed, horizon

    def plan(self, observations: np.ndarray, goals: np.ndarray | None, generator: torch.Generator) -> list[Plan]:
        plans = []
        for row, observation in enumerate(np.asarray(observations, dtype=np.float64)):
            order = [int(i) for i in np.random.default_rng([self.seed, row]).permutation(BLOCKS)]
            raised = sum(observation[block_columns(i)[0]][2] > RAISED for i in range(BLOCKS))
            stage = min(int(raised), BLOCKS - 2)
            scene = KukaScene()
            try:
                scene.reset(np.random.default_rng(0))
                for i, block in enumerate(scene.blocks):
                    position, quaternion, _ = block_columns(i)
                    scene.p.resetBasePositionAndOrientation(
                        block, observation[position].tolist(), observation[quaternion].tolist(),
                        physicsClientId=scene.client,
                    )  # fmt: skip
                for joint in range(7):
                    scene.p.resetJointState(scene.arm, joint, float(observation[joint]), physicsClientId=scene.client)
                expert = IKExpert(scene, np.random.default_rng([self.seed, row, stage]))
                states = expert.operation(order[stage + 1], order[stage]).states[: self.horizon]
            finally:
                scene.close()
            plans.append(Plan(states, np.zeros((len(states), 0)), len(states), states[None]))
        return plans

    def describe(self) -> dict[str, Any]:
        return {"planner": self.name, "seed": self.seed, "horizon": self.horizon}
