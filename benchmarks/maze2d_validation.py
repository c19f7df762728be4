"""Validate the rebuilt Maze2D against D4RL's anchors (spec: shared/specs/maze2d.md, Normalized score and Physics).

Measures, per maze, over ``--episodes`` single-task episodes of the full 300 / 600 / 800 steps:

* the random policy's raw return (anchors about 29 / 17 / 10);
* the waypoint expert re-created every episode (about 218 / 426 / 554 raw);
* one expert reused across all episodes, D4RL's reference protocol for ``ref_max`` (about 162 / 277 / 274);

and the coverage of generated datasets (real ``maze2d-large-v1``: x in [0.396, 7.216], y in [0.442, 10.220],
``|v| <= 5.2263``). Each figure is stored beside its anchor, with its standard error, in
``benchmarks/results/maze2d_validation.json``, and printed as a table.

    python benchmarks/maze2d_validation.py                 # 100 episodes, D4RL dataset sizes (about 2 min)
    python benchmarks/maze2d_validation.py --dataset-scale 0.1 --episodes 20   # quick look
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from _common import RESULTS, pin_to_one_core, provenance  # the script's folder is on sys.path
from rediffuser._io import write_json_atomic
from rediffuser.data.maze2d_generator import DEFAULT_SIZES, generate_maze2d
from rediffuser.envs.maze2d import MAZES, Maze2DEnv, env_name_for, normalized_score
from rediffuser.envs.waypoint_expert import WaypointExpert

ANCHORS: dict[str, dict[str, float]] = {
    "random": {"umaze": 29.0, "medium": 17.0, "large": 10.0},
    "expert_fresh": {"umaze": 218.0, "medium": 426.0, "large": 554.0},
    "expert_reused": {"umaze": 161.86, "medium": 277.39, "large": 273.99},  # = D4RL's ref_max
}
LARGE_COVERAGE = {"x_min": 0.396, "x_max": 7.216, "y_min": 0.442, "y_max": 10.220, "velocity_abs_max": 5.2263}

Policy = Callable[[np.ndarray, np.ndarray], np.ndarray]


def episode_returns(
    maze: str, episodes: int, seed: int, make_policy: Callable[[int], Policy], fresh: bool
) -> list[float]:
    """Raw returns of ``episodes`` full single-task episodes; ``make_policy(k)`` builds the policy, once or
    (``fresh``) at every episode."""
    env = Maze2DEnv(maze)
    env.reset(seed=seed)
    policy = make_policy(0)
    returns = []
    for k in range(episodes):
        obs, _ = env.reset()
        if fresh and k > 0:
            policy = make_policy(k)
        total = 0.0
        for _ in range(env.max_episode_steps):
            obs, reward, *_ = env.step(policy(obs, env.target))
            total += reward
        returns.append(total)
    return returns


def policies(maze: str, seed: int) -> dict[str, tuple[Callable[[int], Policy], bool]]:
    """The three protocols: (policy factory, re-create every episode)."""
    rng = np.random.default_rng(seed + 1)

    def random_policy(_: int) -> Policy:
        return lambda obs, target: rng.uniform(-1.0, 1.0, size=2)

    def expert(_: int) -> Policy:
        return WaypointExpert(maze, rng)

    return {"random": (random_policy, False), "expert_fresh": (expert, True), "expert_reused": (expert, False)}


def summarise(values: list[float], anchor: float, env_name: str) -> dict[str, Any]:
    """Mean, standard error and normalised score of returns, beside the anchor (z = distance in SEs)."""
    array = np.asarray(values)
    mean = float(array.mean())
    sem = float(array.std(ddof=1) / math.sqrt(len(array))) if len(array) > 1 else float("nan")
    return {
        "measured": round(mean, 2),
        "sem": round(sem, 2),
        "anchor": anchor,
        "z": round((mean - anchor) / sem, 2) if sem > 0 else None,
        "normalized": round(float(normalized_score(env_name, mean)), 1),
        "anchor_normalized": round(float(normalized_score(env_name, anchor)), 1),
        "episodes": len(array),
    }


def coverage(maze: str, size: int, seed: int) -> dict[str, Any]:
    """Position ranges and the largest velocity component of a generated dataset."""
    start = time.perf_counter()
    data, stats = generate_maze2d(env_name_for(maze), size=size, seed=seed, progress=False)
    obs = data.observations
    measured = {
        "x_min": float(obs[:, 0].min()),
        "x_max": float(obs[:, 0].max()),
        "y_min": float(obs[:, 1].min()),
        "y_max": float(obs[:, 1].max()),
        "velocity_abs_max": float(np.abs(obs[:, 2:]).max()),
    }
    result: dict[str, Any] = {
        "size": size,
        "seconds": round(time.perf_counter() - start, 1),
        "steps_per_second": round(stats.steps_per_second),
        "goal_switches": int(data.timeouts.sum()),
        "reward_mean": round(float(data.rewards.mean()), 4),
    }
    for key, value in measured.items():
        result[key] = {"measured": round(value, 4), "anchor": LARGE_COVERAGE[key] if maze == "large" else None}
    return result


def print_table(report: dict[str, Any]) -> None:
    print(f"\n{'maze':<7} {'protocol':<14} {'raw return':>16} {'anchor':>8} {'z':>6} {'normalized':>11} {'anchor':>7}")
    for maze in MAZES:
        for protocol in ANCHORS:
            row = report["returns"][maze][protocol]
            measured = f"{row['measured']:.1f} ± {row['sem']:.1f}"
            print(
                f"{maze:<7} {protocol:<14} {measured:>16} {row['anchor']:>8.1f} {row['z']!s:>6} "
                f"{row['normalized']:>11.1f} {row['anchor_normalized']:>7.1f}"
            )
    print(f"\n{'maze':<7} {'size':>10} {'x range':>18} {'y range':>18} {'|v| max':>8}   (anchor: large)")
    for maze, cov in report["coverage"].items():
        x = f"[{cov['x_min']['measured']:.3f}, {cov['x_max']['measured']:.3f}]"
        y = f"[{cov['y_min']['measured']:.3f}, {cov['y_max']['measured']:.3f}]"
        print(f"{maze:<7} {cov['size']:>10,} {x:>18} {y:>18} {cov['velocity_abs_max']['measured']:>8.4f}")
    print(f"{'anchor':<7} {'4,000,000':>10} {'[0.396, 7.216]':>18} {'[0.442, 10.220]':>18} {5.2263:>8.4f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=100, help="episodes per protocol and maze")
    parser.add_argument("--seed", type=int, default=0, help="seed of the environments, policies and datasets")
    parser.add_argument("--dataset-scale", type=float, default=1.0, help="dataset sizes as a fraction of D4RL's")
    parser.add_argument("--core", type=int, default=None, help="pin to this CPU core")
    parser.add_argument("--out", type=Path, default=RESULTS / "maze2d_validation.json", help="result JSON")
    args = parser.parse_args()
    cores = pin_to_one_core(args.core)
    start = time.perf_counter()
    report: dict[str, Any] = {
        "settings": {"episodes": args.episodes, "seed": args.seed, "dataset_scale": args.dataset_scale},
        "returns": {},
        "coverage": {},
    }
    for maze in MAZES:
        env_name = env_name_for(maze)
        report["returns"][maze] = {}
        for protocol, (factory, fresh) in policies(maze, args.seed).items():
            returns = episode_returns(maze, args.episodes, args.seed, factory, fresh)
            report["returns"][maze][protocol] = summarise(returns, ANCHORS[protocol][maze], env_name)
            print(f"{maze} {protocol}: {report['returns'][maze][protocol]['measured']}", file=sys.stderr)
    for maze in MAZES:
        size = max(1, round(DEFAULT_SIZES[maze] * args.dataset_scale))
        report["coverage"][maze] = coverage(maze, size, args.seed)
        print(f"{maze} dataset: {report['coverage'][maze]['seconds']} s", file=sys.stderr)
    report["seconds"] = round(time.perf_counter() - start, 1)
    report["provenance"] = provenance(cores)
    write_json_atomic(args.out, report)
    print_table(report)
    print(f"\nwrote {args.out} ({report['seconds']} s)")


if __name__ == "__main__":
    main()
