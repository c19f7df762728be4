"""SAC training throughput on Hopper-v4: stable-baselines3 (PyTorch) vs sbx-rl (JAX), one update per step.

    python benchmarks/sac_throughput.py [--steps 3000] [--core 0]

Each configuration warms up (random steps, the first updates and JIT compilation) and then times ``--steps``
environment steps with one gradient update each (batch 256, 2 x 256 networks). ``updates_every = k`` collects k
steps and then runs k updates in one call (sbx compiles them into one XLA program): the same update-to-data
ratio. The result decides the library and setting of ``rediffuser behaviour train``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, pin_to_one_core, provenance
from rediffuser._io import write_json_atomic


def measure(library: str, updates_every: int, steps: int) -> float:
    """Environment steps per second (with their updates) of one SAC configuration."""
    warnings.filterwarnings("ignore")
    import gymnasium as gym

    if library == "sb3":
        import torch
        from stable_baselines3 import SAC

        torch.set_num_threads(len(os.sched_getaffinity(0)))
    else:
        from sbx import SAC
    env = gym.make("Hopper-v4")
    model = SAC("MlpPolicy", env, learning_starts=1000, seed=0, verbose=0, train_freq=updates_every,
                gradient_steps=updates_every)  # fmt: skip
    model.learn(3000)
    began = time.perf_counter()
    model.learn(steps, reset_num_timesteps=False)
    return steps / (time.perf_counter() - began)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--core", type=int, default=None, help="pin to one core (default: all inherited cores)")
    parser.add_argument("--out", type=Path, default=RESULTS / "sac_throughput.json")
    args = parser.parse_args()
    cores = pin_to_one_core(args.core)
    if args.core is not None:  # one XLA thread as well, so the numbers are one core's
        os.environ["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    rows = []
    for library, updates_every in (("sb3", 1), ("sbx", 1), ("sbx", 8)):
        rate = measure(library, updates_every, args.steps)
        rows.append({"library": library, "updates_every": updates_every, "steps_per_second": round(rate, 1)})
        print(f"{library} updates_every={updates_every}: {rate:.1f} steps/s")
    baseline = rows[0]["steps_per_second"]
    for row in rows:
        row["vs_sb3"] = round(row["steps_per_second"] / baseline, 2)
    payload = {
        "command": "python benchmarks/sac_throughput.py " + " ".join(sys.argv[1:]),
        "provenance": provenance(cores),
        "cpu_model": _cpu_model(),
        "steps_timed": args.steps,
        "results": rows,
    }
    write_json_atomic(args.out, payload)


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


if __name__ == "__main__":
    main()
