"""``torchrun ... experiment``: the models train data-parallel, and the paired episodes of every seed sharded over
2 gloo processes give the files of one process (the Maze2D pipeline, whose variants are planned outside the shared
harness; the locomotion and KUKA pipelines shard through the harness that ``tests/test_sharded_eval.py`` checks)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

RUNS = ("one", "two")  # the output folders of the single-process and the 2-process experiment


def _experiment(tmp_path, processes, out):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "REDIFFUSER_DIST_TIMEOUT": "120", "MPLBACKEND": "Agg"}
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(processes)]
    command = [*launcher, "-m", "rediffuser", "experiment", "maze2d", "--preset", "tiny", "--out", str(out),
               "--runs", str(tmp_path / "runs"), "--no-progress", "--device", "cpu"]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=600, cwd=tmp_path)
    assert done.returncode == 0, done.stderr[-2500:]
    return done


def _without_timing(value):
    if isinstance(value, dict):
        timing = ("seconds", "fraction_of_decision", "ms_per")
        return {k: _without_timing(v) for k, v in value.items() if not any(t in k for t in timing) and k != "settings"}
    return value


def _assert_same(sharded, single, where=""):
    """Equal, floats up to float32 rounding: the networks see batches of 2 + 1 rows instead of 3, which changes
    the rounding of their outputs and nothing else; every count, flag, horizon and name exactly."""
    if isinstance(single, dict):
        assert sharded.keys() == single.keys(), where
        for key in single:
            _assert_same(sharded[key], single[key], f"{where}/{key}")
    elif isinstance(single, list):
        assert len(sharded) == len(single), where
        for k, (a, b) in enumerate(zip(sharded, single, strict=True)):
            _assert_same(a, b, f"{where}[{k}]")
    elif isinstance(single, float):
        assert sharded == pytest.approx(single, rel=1e-5, abs=1e-6), where
    else:
        assert sharded == single and type(sharded) is type(single), where


def test_torchrun_experiment_shards_each_seed_into_the_single_process_files(tmp_path):
    two = _experiment(tmp_path, 2, tmp_path / "two")  # trains the tiny models data-parallel into runs/
    assert two.stdout.count("wrote") == 1 and two.stdout.count("training the confidence") == 1  # rank 0 reports
    one = _experiment(tmp_path, 1, tmp_path / "one")  # reuses them
    assert "training" not in one.stdout
    for mode in ("single", "multi"):
        single, sharded = (json.loads((tmp_path / n / "umaze" / mode / "seed0.json").read_text()) for n in RUNS)
        assert sharded["settings"] == single["settings"] and sharded["episodes"] == single["episodes"] == 3
        _assert_same(_without_timing(sharded), _without_timing(single), mode)
    single, sharded = (json.loads((tmp_path / n / "summary.json").read_text())["summary"] for n in RUNS)
    _assert_same(_without_timing(sharded), _without_timing(single))
    assert (tmp_path / "two" / "umaze" / "figure4-single.png").exists()
    one, two = (sorted(p.relative_to(tmp_path / n) for p in (tmp_path / n).rglob("*")) for n in RUNS)
    assert two == one  # the same files, no rank's leftovers
