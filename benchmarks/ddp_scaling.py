"""Data-parallel scaling on this machine: training steps per second and evaluation episodes per second with 1 and
with N torchrun processes (gloo, one thread each), measured back to back in one run.

    python benchmarks/ddp_scaling.py --processes 1 2 --steps 200 --preset quick --episodes 40

Training: hopper's preset Diffuser (with ``--steps`` steps) on a synthetic dataset of hopper's sizes, the same
global batch; the rate is read from the run's ``metrics.jsonl`` (steps per second after the first logged row, so
start-up and the first steps do not count). Evaluation: the shipped quick umaze Diffuser (DDIM 16), ``--episodes``
episodes of one seed sharded over the ranks; the rate is episodes over the planning and rollout time that the
result JSON records (start-up excluded), and the per-episode scores are checked to equal the one-process run's.
The speed-up is each rate over the one-process rate.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _common import RESULTS, provenance
from rediffuser._io import write_json_atomic


def train_rate(dataset: Path, out: Path, processes: int, steps: int, preset: str) -> dict:
    """Steps per second of one torchrun training run (after its first logged row)."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    log_every = max(1, steps // 10)
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(processes),
        "-m", "rediffuser", "train", "diffuser", "--dataset", str(dataset), "--preset", preset, "--steps", str(steps),
        "--out", str(out), "--no-progress", "--device", "cpu", "--set", f"train.log_every={log_every}",
        "--set", f"train.save_every={steps}",
    ]  # fmt: skip
    began = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env=env)
    if done.returncode:
        raise SystemExit(f"torchrun with {processes} processes failed:\n{done.stderr[-3000:]}")
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    first, last = rows[0], rows[-1]
    return {
        "processes": processes,
        "steps": steps,
        "wall_seconds": round(time.perf_counter() - began, 1),
        "steps_per_second": round(last["steps_per_s"], 2),
        "loss_last": last["loss"],
        "rows_logged": len(rows),
        "first_logged_step": first["step"],
    }


def eval_rate(out: Path, processes: int, episodes: int) -> dict:
    """Episodes per second of one sharded torchrun evaluation (plan + rollout time, start-up excluded)."""
    from rediffuser.assets import shipped_checkpoint

    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(processes),
        "-m", "rediffuser", "eval", "--checkpoint", str(shipped_checkpoint("maze2d-umaze-quick-diffuser")),
        "--env", "maze2d-umaze-v1", "--episodes", str(episodes), "--seeds", "0", "--sampler", "ddim",
        "--sampling-steps", "16", "--out", str(out), "--no-plot", "--no-progress", "--device", "cpu",
    ]  # fmt: skip
    began = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env=env)
    if done.returncode:
        raise SystemExit(f"torchrun eval with {processes} processes failed:\n{done.stderr[-3000:]}")
    result = json.loads(out.read_text())
    seed = result["per_seed"][0]
    seconds = seed["timing"]["seconds_per_episode"] * episodes / processes  # each rank's share runs in parallel
    return {
        "processes": processes,
        "episodes": episodes,
        "wall_seconds": round(time.perf_counter() - began, 1),
        "episodes_per_second": round(episodes / seconds, 2),
        "normalized_scores": seed["normalized_scores"],
    }


def main() -> None:
    from rediffuser.data.hdf5 import save_d4rl

    from synthetic import locomotion_like

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--processes", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--preset", default="quick")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--out", type=Path, default=RESULTS / "ddp_scaling.json")
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="rediffuser-ddp-") as scratch:
        dataset = save_d4rl(Path(scratch) / "hopper_toy-v2.hdf5", locomotion_like(n_episodes=40, max_length=200))
        for processes in args.processes:
            rows.append(train_rate(dataset, Path(scratch) / f"run{processes}", processes, args.steps, args.preset))
            print(f"{processes} process(es): {rows[-1]['steps_per_second']:.2f} steps/s", flush=True)
        evals = []
        for processes in args.processes:
            evals.append(eval_rate(Path(scratch) / f"eval{processes}.json", processes, args.episodes))
            print(f"{processes} process(es): {evals[-1]['episodes_per_second']:.2f} episodes/s", flush=True)
    base = rows[0]["steps_per_second"]
    for row in rows:
        row["speedup_vs_first"] = round(row["steps_per_second"] / base, 3)
    first_scores, first_rate = evals[0]["normalized_scores"], evals[0]["episodes_per_second"]
    for row in evals:
        row["speedup_vs_first"] = round(row["episodes_per_second"] / first_rate, 3)
        row["same_scores_as_first"] = row.pop("normalized_scores") == first_scores
    payload = {
        "command": "python benchmarks/ddp_scaling.py " + " ".join(sys.argv[1:]),
        "provenance": provenance(",".join(map(str, sorted(os.sched_getaffinity(0))))),
        "note": "hopper's preset Diffuser on synthetic hopper-sized data; global batch = the preset's batch",
        "results": rows,
        "evaluation": evals,
    }
    write_json_atomic(args.out, payload)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
