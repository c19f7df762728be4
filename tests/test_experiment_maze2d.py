"""The Maze2D experiment pipeline end to end on the tiny preset (and its resumption)."""

from __future__ import annotations

import json

import pytest

from rediffuser.cli import main
from rediffuser.errors import ConfigError


def test_tiny_experiment_writes_tables_figures_and_resumes(tmp_path, capsys, monkeypatch):
    out, runs = tmp_path / "results", tmp_path / "runs"
    argv = ["experiment", "maze2d", "--preset", "tiny", "--out", str(out), "--runs", str(runs), "--no-progress"]
    main(argv)
    summary = json.loads((out / "summary.json").read_text())["summary"]
    assert set(summary) == {"umaze/single", "umaze/multi"}
    variants = summary["umaze/single"]["variants"]
    assert {"diffuser", "rediffuser", "beta=20", "p=0.2", "p=1", "fallback"} <= set(variants)
    seed = json.loads((out / "umaze" / "single" / "seed0.json").read_text())
    assert len(seed["variants"]["rediffuser"]["normalized_scores"]) == 3
    assert all(c <= 0 for c in seed["variants"]["diffuser"]["confidences"])  # Diffuser decisions scored too
    crossing = seed["variants"]["rediffuser"]["plan_crosses_wall"]  # the wall check, beside every score
    assert len(crossing) == 3 and 0.0 <= variants["rediffuser"]["plans_crossing_walls"] <= 1.0
    assert (out / "umaze" / "figure4-single.png").stat().st_size > 10_000
    assert (out / "umaze" / "reliability-single.png").exists()
    tables = (out / "tables.md").read_text()
    assert "Table 2" in tables and "Table 4" in tables and "Table 5" in tables and "AUROC" in tables
    assert "Acting on confidence" in tables
    escalation = summary["umaze/single"]["escalation"]
    assert list(escalation) == ["p10", "p25", "p50", "p75"]
    assert all(0.0 <= row["escalated"] <= 1.0 for row in escalation.values())
    # a second run reuses every stage's output instead of recomputing it
    import rediffuser.experiments.maze2d as experiment

    def fail(*args, **kwargs):
        raise AssertionError("recomputed a finished seed")

    monkeypatch.setattr(experiment, "run_seed", fail)
    main(argv)
    assert "Table 2" in capsys.readouterr().out
    # a Diffuser run trained with other settings is refused, not silently reused
    meta_path = runs / "maze2d-umaze-tiny-diffuser" / "checkpoint" / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["config"]["train"]["learning_rate"] *= 2
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2 and "other settings" in capsys.readouterr().err


def test_a_confidence_model_of_other_settings_is_retrained(tmp_path, monkeypatch):
    import rediffuser.experiments._resume as resume

    out, runs = tmp_path / "results", tmp_path / "runs"
    argv = ["experiment", "maze2d", "--preset", "tiny", "--out", str(out), "--runs", str(runs), "--no-progress",
            "--modes", "single", "--seeds", "0"]  # fmt: skip
    main(argv)
    meta_path = runs / "maze2d-umaze-tiny-confidence" / "checkpoint" / "meta.json"
    meta = json.loads(meta_path.read_text())
    meta["config"]["train"] = {**meta["config"]["train"], "epochs": 999}
    meta_path.write_text(json.dumps(meta))
    trained = []
    original = resume.train_confidence
    monkeypatch.setattr(resume, "train_confidence", lambda *a, **k: trained.append(1) or original(*a, **k))
    main(argv)
    assert trained == [1]


def test_bad_experiment_options(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["experiment", "maze2d", "--preset", "tiny", "--mazes", "moon", "--out", str(tmp_path)])
    assert info.value.code == 2 and "unknown maze 'moon'" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["maze2d", "--episodes", "0"], "--episodes must be at least 1, got 0"),
        (["maze2d", "--sampler", "euler"], "unknown sampler 'euler'"),
        (["locomotion", "--datasets", "hopper-medium-v2", "--candidates", "0"], "--candidates must be at least 1"),
        (["locomotion", "--datasets", "hopper-medium-v2", "--sampling-steps", "0"], "--sampling-steps must be at"),
        (["kuka", "--decisions", "0"], "--decisions must be at least 1, got 0"),
        (["maze2d", "--decisions", "30"], "--decisions 30 is not a multiple of the 4 decisions kept"),
    ],
)
def test_impossible_experiment_settings_are_refused_before_any_training(tmp_path, capsys, argv, message):
    out, runs = tmp_path / "results", tmp_path / "runs"
    with pytest.raises(SystemExit) as info:
        main(["experiment", *argv, "--preset", "tiny", "--out", str(out), "--runs", str(runs), "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert info.value.code == 2 and message in err and len(err.splitlines()) == 1
    assert not out.exists() and not runs.exists()  # nothing trained, nothing written


def test_every_preset_passes_the_settings_check_and_bad_ones_name_their_fix():
    import dataclasses

    from rediffuser.experiments import kuka, locomotion, maze2d
    from rediffuser.experiments._resume import check_experiment_settings

    for module in (maze2d, kuka, locomotion):
        for preset in ("tiny", "quick", "paper"):
            check_experiment_settings(module.experiment_preset(preset))
    tiny = locomotion.experiment_preset("tiny")  # 8 decisions, the top 2 of 4 candidates kept per state
    with pytest.raises(ConfigError, match=r"--decisions 9 is not a multiple of the 2 decisions kept .*; use 8"):
        check_experiment_settings(dataclasses.replace(tiny, decisions=9))
    with pytest.raises(ConfigError, match="--keep 5 exceeds --candidates 4"):
        check_experiment_settings(dataclasses.replace(tiny, keep=5, decisions=10))
    with pytest.raises(ConfigError, match="--datasets names nothing"):
        check_experiment_settings(dataclasses.replace(tiny, datasets=()))
