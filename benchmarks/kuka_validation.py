"""Validation of the KUKA stacking pipeline made here: the demonstrations and the evaluation controller.

    REDIFFUSER_DATA=... python benchmarks/kuka_validation.py [--dataset PATH] [--seeds 0 1 2] [--episodes 10]

Two checks, one JSON (``benchmarks/results/kuka_validation.json``):

* the demonstration set (``--dataset``, default the cached ``kuka-stacking-n4000-s0.hdf5``): demonstrations,
  rows, mean / longest length, expert success rate, placement error, generation speed, as recorded when it was
  made, plus the fraction of windows of 128 and the state ranges;
* the positive control: the IK expert as a planner (:class:`rediffuser.planning.expert.ExpertPlanner`) through the
  rollout harness, so its plans are executed by the evaluation controller and scored by the stated reward rule
  and by the reference's (flag bug); full towers everywhere mean the pieces agree. Twice: with whole operations,
  and with every plan cut to the Diffuser's 128 states, what a perfect imitator of the demonstrations can score
  under the protocol (the demonstrations of generator version 1 released their block after step 128 in two
  operations of three, and that control scored 50: ``results/kuka/probes/expert-h128.json``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, pin_to_one_core, provenance
from rediffuser._io import write_json_atomic


def dataset_summary(path: Path) -> dict:
    from rediffuser.data.hdf5 import load_d4rl

    data = load_d4rl(path)
    lengths = np.diff(np.flatnonzero(data.timeouts) + 1, prepend=0)
    keys = ("operations", "towers", "full_towers", "expert_success_rate", "mean_length", "max_length",
            "placement_error_mean_mm", "others_moved_max_mm", "seconds_per_operation_per_worker")  # fmt: skip
    return {
        "path": str(path),
        "rows": len(data),
        **{key: data.attrs.get(key) for key in keys},
        "windows_of_128": int(np.clip(lengths - 127, 0, None).sum()),
        "demonstrations_shorter_than_128": int((lengths < 128).sum()),
        "length_percentiles_5_50_95": np.percentile(lengths, [5, 50, 95]).tolist(),
        "joint_range_rad": [float(data.observations[:, :7].min()), float(data.observations[:, :7].max())],
        **release_steps(data.observations, lengths),
    }


def release_steps(observations: np.ndarray, lengths: np.ndarray) -> dict:
    """Where in its demonstration each operation attaches and releases its block (rows from its start)."""
    from rediffuser.envs.kuka import FLAG_INDICES

    attached = observations[:, list(FLAG_INDICES)].max(axis=1) > 0.5
    attach, release = [], []
    for start, length in zip(np.cumsum(lengths) - lengths, lengths, strict=True):
        rows = np.flatnonzero(attached[start : start + length])
        if len(rows):
            attach.append(rows[0])
            release.append(rows[-1] + 1)
    return {
        "attach_row_percentiles_5_50_95": np.percentile(attach, [5, 50, 95]).tolist(),
        "release_row_percentiles_5_50_95_100": np.percentile(release, [5, 50, 95, 100]).tolist(),
        "released_within_a_plan_of_128": float(np.mean(np.asarray(release) <= 127)),
    }


def expert_control(seeds: list[int], episodes: int, horizon: int | None = None) -> dict:
    from rediffuser.evaluation.harness import evaluate
    from rediffuser.planning.expert import ExpertPlanner

    began = time.perf_counter()
    result = evaluate(ExpertPlanner(horizon=horizon), "kuka-stacking-v0", episodes, seeds, progress=False)
    per_seed = result["per_seed"]
    return {
        "planner": "IK expert (ExpertPlanner), executed by the evaluation controller",
        "plan_states": horizon or "the whole operation",
        "seeds": seeds,
        "episodes": episodes,
        "score": result["overall"],
        "full_towers": float(np.mean([s["success_rate"] for s in per_seed])),
        "reference_rule_score": float(np.mean([np.mean(s["reference_rule_scores"]) for s in per_seed])),
        "seconds": time.perf_counter() - began,
    }


def main() -> None:
    from rediffuser.data.kuka_generator import GENERATOR_VERSION
    from rediffuser.data.registry import data_dir
    from rediffuser.hardware import cpu_model

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", type=Path, default=None)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--core", type=int, default=None)
    parser.add_argument("--out", type=Path, default=RESULTS / "kuka_validation.json")
    args = parser.parse_args()
    cores = pin_to_one_core(args.core)
    dataset = args.dataset or data_dir() / "kuka-stacking-n4000-s0.hdf5"
    payload = {
        "command": "python " + " ".join(sys.argv),
        "cpu_model": cpu_model(),
        **provenance(cores),
        "dataset": dataset_summary(dataset) if dataset.exists() else f"{dataset} not generated",
        "generator_version": GENERATOR_VERSION,
        "expert_through_the_evaluation_controller": expert_control(args.seeds, args.episodes),
        "expert_cut_to_plans_of_128": expert_control(args.seeds, args.episodes, horizon=128),
    }
    write_json_atomic(args.out, payload)
    for key in ("expert_through_the_evaluation_controller", "expert_cut_to_plans_of_128"):
        control = payload[key]
        print(f"{key.replace('_', ' ')}: score {control['score']['mean']:.1f}, full towers "
              f"{100 * control['full_towers']:.0f}% ({len(args.seeds)} seeds x {args.episodes} episodes)")  # fmt: skip
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
