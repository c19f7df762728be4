"""Controllers that execute plans in the environment."""

from __future__ import annotations

import numpy as np


def maze2d_follow_actions(plans: np.ndarray, lengths: np.ndarray, t: int, states: np.ndarray) -> np.ndarray:
    """Diffuser's open-loop Maze2D controller, vectorised over episodes.

    At step ``t`` each episode aims at its plan's next state ``w = plan[t + 1]``:
    ``action = (w_xy - xy) + (w_v - v)``; once the plan is used up it aims at the plan's last position with zero
    velocity. The environment clips the action to [-1, 1].

    Args:
        plans: planned states ``[N, H, 4]``; rows past an episode's length are ignored.
        lengths: the number of valid planned states per episode ``[N]``.
        t: the current environment step.
        states: current observations ``[N, 4]``.
    """
    lengths = np.asarray(lengths)
    index = np.minimum(t + 1, lengths - 1)
    waypoints = plans[np.arange(len(plans)), index].copy()
    waypoints[t + 1 > lengths - 1, 2:] = 0.0
    return (waypoints[:, :2] - states[:, :2]) + (waypoints[:, 2:4] - states[:, 2:4])
