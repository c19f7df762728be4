"""Robustness figures: hostile inputs, kill-and-resume, and the cost of the dataset checksum.

    python benchmarks/robustness.py [--trials 5] [--out benchmarks/results/robustness.json]

1. Every case of ``tests/hostile_cases.py`` (bad files, wrong shapes, NaN / inf, impossible options, hostile
   ``--out`` paths) must end with exit 2, one error line, no traceback and no file changed.
2. Kill-and-resume: a tiny Diffuser run is started as a real process and killed (SIGKILL or SIGINT) at a random
   moment, then the same command is run again until it finishes; its weights, EMA weights and metrics must equal
   those of an uninterrupted run bit for bit.
3. The SHA-256 check that guards every named dataset in the cache, timed on a 1M-transition umaze file.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _common import RESULTS, pin_to_one_core, provenance
from rediffuser._io import write_json_atomic


def hostile_inputs(root: Path) -> dict:
    from hostile_cases import CASES, Fixtures, run_case
    from rediffuser.data.hdf5 import save_d4rl
    from rediffuser.data.maze2d_generator import generate_maze2d
    from tiny_models import straight_decisions, train_tiny_umaze

    os.environ["REDIFFUSER_DATA"] = str(root / "cache")
    data, _ = generate_maze2d("maze2d-umaze-v1", size=30_000, seed=0, progress=False)
    fixtures = Fixtures(
        run=train_tiny_umaze(root / "fixture-run", steps=40),
        dataset=save_d4rl(root / "maze2d-umaze-small.hdf5", data),
        decisions=straight_decisions().save(root / "decisions.safetensors"),
    )
    rows = []
    for name, builder in CASES.items():
        workspace = root / "cases" / name
        workspace.mkdir(parents=True)
        outcome = run_case(builder, workspace, fixtures)
        error = [line for line in outcome.stderr.splitlines() if line.startswith("error:")]
        rows.append({"case": name, "passed": not outcome.problems(), "problems": outcome.problems(),
                     "message": error[0][:300] if error else outcome.stderr[-300:]})  # fmt: skip
        print(f"{'ok ' if rows[-1]['passed'] else 'BAD'} {name}: {rows[-1]['message'][:110]}")
    return {"tried": len(rows), "passed": sum(r["passed"] for r in rows), "cases": rows}


def _train_command(dataset: Path, out: Path, steps: int) -> list[str]:
    return [sys.executable, "-m", "rediffuser", "train", "diffuser", "--dataset", str(dataset), "--task",
            "maze2d-umaze", "--preset", "tiny", "--steps", str(steps), "--out", str(out), "--no-progress",
            "--set", "train.save_every=10", "--set", "train.log_every=5"]  # fmt: skip


def _state(run: Path) -> tuple[dict, str]:
    """The run's weights and its logged (step, loss) rows."""
    from safetensors.numpy import load_file

    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    losses = [(row["step"], row["loss"]) for row in rows]  # steps_per_s is a timing and may differ
    return load_file(str(run / "checkpoint" / "weights.safetensors")), json.dumps(losses)


def kill_and_resume(root: Path, trials: int, steps: int, seed: int) -> dict:
    from rediffuser.data.hdf5 import save_d4rl
    from rediffuser.data.maze2d_generator import generate_maze2d

    data, _ = generate_maze2d("maze2d-umaze-v1", size=30_000, seed=0, progress=False)
    dataset = save_d4rl(root / "resume-data.hdf5", data)
    began = time.perf_counter()
    subprocess.run(_train_command(dataset, root / "reference", steps), check=True, capture_output=True)
    reference_seconds = time.perf_counter() - began
    weights, metrics = _state(root / "reference")
    rng = np.random.default_rng(seed)
    rows = []
    for trial in range(trials):
        out = root / f"trial{trial}"
        kind = signal.SIGKILL if trial % 2 == 0 else signal.SIGINT
        kills, exit_codes = 0, []
        while True:
            process = subprocess.Popen(
                _train_command(dataset, out, steps), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
            )  # fmt: skip
            if kills < 2:
                try:
                    process.wait(timeout=float(rng.uniform(0.2, 0.8)) * reference_seconds)
                except subprocess.TimeoutExpired:
                    process.send_signal(kind)
                    kills += 1
            _, err = process.communicate()
            exit_codes.append(process.returncode)
            if process.returncode == 0:
                break
            if process.returncode not in (-signal.SIGKILL, -signal.SIGINT, 130):
                raise RuntimeError(f"trial {trial}: exit {process.returncode}: {err.decode()[-500:]}")
        got_weights, got_metrics = _state(out)
        identical = set(got_weights) == set(weights) and all(
            np.array_equal(got_weights[k], weights[k]) for k in weights
        )
        rows.append({"trial": trial, "signal": kind.name, "kills": kills, "exit_codes": exit_codes,
                     "weights_identical": identical, "metrics_identical": got_metrics == metrics})  # fmt: skip
        same = identical and rows[-1]["metrics_identical"]
        print(f"trial {trial}: {kind.name} x{kills}, exits {exit_codes}, identical {same}")
    same = all(r["weights_identical"] and r["metrics_identical"] for r in rows)
    return {"steps": steps, "trials": trials, "reference_seconds": round(reference_seconds, 1),
            "all_identical": same, "runs": rows}  # fmt: skip


def checksum_cost(root: Path) -> dict:
    from rediffuser.data.hdf5 import save_d4rl
    from rediffuser.data.maze2d_generator import generate_maze2d
    from rediffuser.data.registry import file_sha256

    data, _ = generate_maze2d("maze2d-umaze-v1", size=1_000_000, seed=0, progress=False)
    path = save_d4rl(root / "umaze-1m.hdf5", data)
    times = []
    for _ in range(3):
        began = time.perf_counter()
        file_sha256(path)
        times.append(time.perf_counter() - began)
    from rediffuser.data.hdf5 import load_d4rl

    began = time.perf_counter()
    load_d4rl(path)
    load_seconds = time.perf_counter() - began
    best = min(times)
    return {"file_mb": round(path.stat().st_size / 2**20, 1), "sha256_seconds": round(best, 3),
            "load_seconds": round(load_seconds, 3), "fraction_of_load": round(best / load_seconds, 3)}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=6)
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--core", type=int, default=None)
    parser.add_argument("--out", type=Path, default=RESULTS / "robustness.json")
    args = parser.parse_args()
    cores = pin_to_one_core(args.core)
    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        result = {
            "command": "python benchmarks/robustness.py " + " ".join(sys.argv[1:]),
            "provenance": provenance(cores),
            "hostile_inputs": hostile_inputs(root / "hostile"),
            "kill_and_resume": kill_and_resume(root / "resume", args.trials, args.steps, args.seed),
            "dataset_checksum": checksum_cost(root / "checksum"),
        }
    hostile, resume = result["hostile_inputs"], result["kill_and_resume"]
    print(f"hostile inputs: {hostile['passed']} / {hostile['tried']} pass; kill-and-resume: {resume['trials']} "
          f"trials, all identical: {resume['all_identical']}; checksum {result['dataset_checksum']}")  # fmt: skip
    write_json_atomic(args.out, result)


if __name__ == "__main__":
    main()
