"""Maze2D dataset generation speed on one core, with the raw environment step rates measured in the same run.

Per maze it times, over ``--steps`` steps each:

* ``mj_step``: bare ``mujoco.mj_step`` calls on the compiled model (the physics floor);
* ``physics_step``: the environment's step core (action and velocity clipping, then ``mj_step``);
* ``env_step``: ``Maze2DEnv.step`` through the Gymnasium API (observation array, reward, info);
* ``generator``: :func:`rediffuser.data.maze2d_generator.generate_maze2d` (expert + noise + recording),

and reports the generator's rate as a ratio of each baseline. Results go to
``benchmarks/results/maze2d_generation_speed.json``.

    taskset -c 1 python benchmarks/maze2d_generation_speed.py
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from _common import RESULTS, pin_to_one_core, provenance  # the script's folder is on sys.path
from rediffuser._io import write_json_atomic
from rediffuser.data.maze2d_generator import generate_maze2d
from rediffuser.envs.maze2d import MAZES, Maze2DEnv, env_name_for, physics_step


def rate(steps: int, seconds: float) -> float:
    return steps / seconds


def time_mj_step(maze: str, steps: int) -> float:
    env = Maze2DEnv(maze)
    env.reset(seed=0)
    model, data = env.model, env.data
    start = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data)
    return rate(steps, time.perf_counter() - start)


def time_physics_step(maze: str, steps: int) -> float:
    env = Maze2DEnv(maze)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(steps, 2)).tolist()
    model, data = env.model, env.data
    start = time.perf_counter()
    for ax, ay in actions:
        physics_step(model, data, ax, ay)
    return rate(steps, time.perf_counter() - start)


def time_env_step(maze: str, steps: int) -> float:
    env = Maze2DEnv(maze)
    env.reset(seed=0)
    actions = np.random.default_rng(0).uniform(-1, 1, size=(steps, 2))
    start = time.perf_counter()
    for action in actions:
        env.step(action)
    return rate(steps, time.perf_counter() - start)


def time_generator(maze: str, steps: int) -> float:
    _, stats = generate_maze2d(env_name_for(maze), size=steps, seed=0, progress=False)
    return stats.steps_per_second


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=200_000, help="steps per measurement")
    parser.add_argument("--core", type=int, default=None, help="pin to this CPU core")
    parser.add_argument("--out", type=Path, default=RESULTS / "maze2d_generation_speed.json", help="result JSON")
    args = parser.parse_args()
    cores = pin_to_one_core(args.core)
    results: dict[str, Any] = {"settings": {"steps": args.steps}, "mazes": {}}
    print(
        f"{'maze':<7} {'mj_step/s':>11} {'physics/s':>11} {'env.step/s':>11} {'generator/s':>12} "
        f"{'gen/mj':>7} {'gen/env':>8} {'1M in':>7}"
    )
    for maze in MAZES:
        row = {
            "mj_step_per_s": round(time_mj_step(maze, args.steps)),
            "physics_step_per_s": round(time_physics_step(maze, args.steps)),
            "env_step_per_s": round(time_env_step(maze, args.steps)),
            "generator_per_s": round(time_generator(maze, args.steps)),
        }
        row["generator_vs_mj_step"] = round(row["generator_per_s"] / row["mj_step_per_s"], 3)
        row["generator_vs_physics_step"] = round(row["generator_per_s"] / row["physics_step_per_s"], 3)
        row["generator_vs_env_step"] = round(row["generator_per_s"] / row["env_step_per_s"], 3)
        row["seconds_per_million"] = round(1e6 / row["generator_per_s"], 1)
        results["mazes"][maze] = row
        print(
            f"{maze:<7} {row['mj_step_per_s']:>11,} {row['physics_step_per_s']:>11,} {row['env_step_per_s']:>11,} "
            f"{row['generator_per_s']:>12,} {row['generator_vs_mj_step']:>7.2f} {row['generator_vs_env_step']:>8.2f} "
            f"{row['seconds_per_million']:>6.1f}s"
        )
    results["provenance"] = provenance(cores)
    write_json_atomic(args.out, results)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
