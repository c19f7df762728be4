"""Batched evaluation: planning for every episode of a seed in one model call vs. one episode at a time.

Both sides run the full Maze2D umaze protocol (plan once, 300 controller steps) with the same planner, in the
same process; the ratio is per-episode wall time single / batched. The weights do not change the cost, so the
quick-preset architecture is used with its initial weights unless --checkpoint is given.

    python benchmarks/eval_batching.py --episodes 100 --single 20 --out benchmarks/results/eval_batching.json
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from rediffuser.evaluation.harness import rollout_seed
from rediffuser.evaluation.loading import build_planner
from rediffuser.hardware import machine
from rediffuser.planning.diffuser import DiffuserPlanner
from rediffuser.presets import diffuser_preset
from rediffuser.tasks import task_of_env

ENV = "maze2d-umaze-v1"


def make_planner(checkpoint: str | None) -> DiffuserPlanner:
    if checkpoint:
        return build_planner("diffuser", checkpoint, ENV, torch.device("cpu"))
    import numpy as np

    from rediffuser.data.normalizers import LimitsNormalizer
    from rediffuser.diffusion.factory import build_diffusion

    config = diffuser_preset("maze2d-umaze", "quick")
    diffusion = build_diffusion(config, 4, 2).eval()
    normalizer = LimitsNormalizer(shift=np.array([0, 0, 2.0, 2.0, 0, 0]), scale=np.array([1, 1, 1.6, 1.6, 5, 5.0]))
    return DiffuserPlanner(diffusion, normalizer)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=100, help="episodes in the batched run")
    parser.add_argument("--single", type=int, default=20, help="episodes run one at a time")
    parser.add_argument("--checkpoint", default=None)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/eval_batching.json"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    planner = make_planner(args.checkpoint)
    rollout_seed(planner, task_of_env(ENV), ENV, 2, seed=99)  # warm-up

    start = time.perf_counter()
    batched, *_ = rollout_seed(planner, task_of_env(ENV), ENV, args.episodes, seed=0)
    batched_s = (time.perf_counter() - start) / args.episodes

    start = time.perf_counter()
    plan_s = 0.0
    for episode in range(args.single):
        single, *_ = rollout_seed(planner, task_of_env(ENV), ENV, 1, seed=1000 + episode)
        plan_s += single["timing"]["plan_seconds"]
    single_s = (time.perf_counter() - start) / args.single
    result = {
        "command": f"python benchmarks/eval_batching.py --episodes {args.episodes} --single {args.single}"
        + (f" --checkpoint {args.checkpoint}" if args.checkpoint else ""),
        "planner": planner.describe(),
        "batched": {
            "episodes": args.episodes,
            "seconds_per_episode": batched_s,
            "seconds_per_decision": batched["timing"]["seconds_per_decision"],
        },
        "single": {
            "episodes": args.single,
            "seconds_per_episode": single_s,
            "seconds_per_decision": plan_s / args.single,
        },
        "speedup_per_episode": single_s / batched_s,
        "speedup_per_decision": (plan_s / args.single) / batched["timing"]["seconds_per_decision"],
        "machine": machine(),
    }
    print(
        f"per episode: single {1000 * single_s:.0f} ms, batched x{args.episodes} {1000 * batched_s:.0f} ms "
        f"-> {result['speedup_per_episode']:.1f}x; per decision {result['speedup_per_decision']:.1f}x"
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
