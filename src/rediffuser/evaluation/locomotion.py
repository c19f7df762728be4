"""Evaluating a policy on a locomotion environment: seeds x episodes in lockstep, D4RL-normalized scores.

The result has the same shape as the Maze2D evaluator's (``overall`` with mean, standard error and spread across
seeds; ``per_seed``; ``timing``), so tables and JSON files read alike. ``success_rate`` is the fraction of
episodes that reach the 1000-step limit without falling. Episode ``k`` of seed ``s`` resets with seed
``1000 * s + k``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from rediffuser.envs.locomotion import locomotion_spec, normalized_score, rollout_policy
from rediffuser.evaluation.results import check_protocol, summarize_seeds


def evaluate_locomotion(
    act: Callable[[np.ndarray], np.ndarray],
    env_name: str,
    episodes: int,
    seeds: list[int],
    planner: dict[str, Any],
    progress: bool = True,
) -> dict[str, Any]:
    """Roll ``act`` out for ``seeds`` x ``episodes``; ``planner`` describes it in the result."""
    check_protocol(episodes, seeds)
    spec = locomotion_spec(env_name)
    per_seed, decisions, policy_seconds = [], 0, 0.0
    began = time.perf_counter()
    for seed in tqdm(seeds, desc=f"eval {spec.env_id}", disable=not progress):
        rollouts = rollout_policy(act, spec.name, episodes, 1000 * seed)
        decisions += rollouts.decisions
        policy_seconds += rollouts.seconds_in_policy
        per_seed.append(
            {
                "seed": seed,
                "raw_returns": rollouts.returns.round(4).tolist(),
                "normalized_scores": np.asarray(normalized_score(spec.name, rollouts.returns)).round(4).tolist(),
                "lengths": rollouts.lengths.tolist(),
                "falls": int(rollouts.fell.sum()),
                "forward_speed": float(rollouts.forward_speed.mean()),
                "success_rate": float(np.mean(~rollouts.fell & (rollouts.lengths >= 1000))),
            }
        )
    overall = summarize_seeds([r["normalized_scores"] for r in per_seed])
    overall["success_rate"] = float(np.mean([r["success_rate"] for r in per_seed]))
    overall["raw_return_mean"] = float(np.mean([np.mean(r["raw_returns"]) for r in per_seed]))
    return {
        "env": spec.env_id,
        "multi_task": False,
        "episodes": episodes,
        "seeds": list(seeds),
        "planner": planner,
        "overall": overall,
        "per_seed": per_seed,
        "timing": {
            "seconds": time.perf_counter() - began,
            "decisions": decisions,
            "seconds_per_decision": policy_seconds / max(decisions, 1),
        },
    }
