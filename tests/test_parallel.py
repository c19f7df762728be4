"""Experiment work in pinned worker processes (``--jobs``): results, the first error, a worker that dies."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from rediffuser.errors import ConfigError
from rediffuser.experiments._parallel import core_shares, run_in_workers


def write_or_fail(unit: tuple[str, str]) -> str:
    """A unit of work: write its share of cores and threads to a file, or fail in one of the ways a unit can."""
    path, how = unit
    if how == "error":
        raise ConfigError("this unit was told to fail")
    if how == "crash":
        raise ValueError("a bug in the unit")
    if how == "die":
        os._exit(3)
    Path(path).write_text(f"{sorted(os.sched_getaffinity(0))} {os.environ['OMP_NUM_THREADS']}")
    return f"wrote {Path(path).name}"


def test_core_shares_split_the_cores_and_refuse_more_jobs_than_cores():
    assert core_shares(2, [0, 1, 2, 3, 4]) == [[0, 1], [2, 3]]
    assert core_shares(1, [5, 7]) == [[5, 7]]
    with pytest.raises(ConfigError, match="--jobs 3 needs as many CPU cores"):
        core_shares(3, [0, 1])
    with pytest.raises(ConfigError, match="--jobs must be at least 1"):
        core_shares(0, [0, 1])


def test_units_run_pinned_and_report_in_order_of_completion(tmp_path, monkeypatch):
    core = sorted(os.sched_getaffinity(0))[0]
    monkeypatch.setattr("rediffuser.experiments._parallel.available_cores", lambda: [core])
    lines, before = [], os.environ.get("OMP_NUM_THREADS")
    run_in_workers(write_or_fail, [(str(tmp_path / "a"), ""), (str(tmp_path / "b"), "")], 1, lines.append)
    assert lines == ["2 units of work on 1 workers (1 core(s) each)", "wrote a", "wrote b"]
    assert (tmp_path / "a").read_text() == f"[{core}] 1"  # pinned to its share, with as many threads
    assert os.environ.get("OMP_NUM_THREADS") == before  # the parent's own setting is given back


@pytest.mark.parametrize(
    "how,error,message",
    [
        ("error", ConfigError, "this unit was told to fail"),
        ("crash", RuntimeError, "ValueError: a bug in the unit"),
        ("die", RuntimeError, "died \\(exit code 3\\)"),
    ],
)
def test_the_first_failing_unit_stops_the_rest(tmp_path, monkeypatch, how, error, message):
    first_core = sorted(os.sched_getaffinity(0))[0]
    monkeypatch.setattr("rediffuser.experiments._parallel.available_cores", lambda: [first_core])
    units = [(str(tmp_path / "first"), ""), (str(tmp_path / "failing"), how), (str(tmp_path / "never"), "")]
    with pytest.raises(error, match=message):
        run_in_workers(write_or_fail, units, 1, lambda line: None)
    assert (tmp_path / "first").exists() and not (tmp_path / "never").exists()
