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


def test_the_quick_preset_plans_with_the_shipped_diffuser_unless_runs_holds_one(tmp_path):
    import shutil

    import torch

    from rediffuser.assets import shipped_checkpoint
    from rediffuser.experiments.maze2d import ensure_diffuser, experiment_preset

    quick, cpu = experiment_preset("quick"), torch.device("cpu")
    shipped = shipped_checkpoint("maze2d-umaze-quick-diffuser")
    assert ensure_diffuser("umaze", "quick", quick, tmp_path / "runs", cpu, False) == shipped  # nothing trained
    assert not (tmp_path / "runs").exists()
    own = tmp_path / "runs" / "maze2d-umaze-quick-diffuser"
    shutil.copytree(shipped, own / "checkpoint")  # a run of the maze in runs/: that one is used
    assert ensure_diffuser("umaze", "quick", quick, tmp_path / "runs", cpu, False) == own


def test_a_shipped_confidence_model_is_used_only_for_its_own_decisions(tmp_path, monkeypatch):
    from rediffuser import assets
    from rediffuser.confidence import confidence_preset, train_confidence
    from rediffuser.experiments._resume import shipped_confidence_if_same
    from tiny_models import straight_decisions

    decisions = straight_decisions(n_conditions=8, horizon=16, samples=2)
    train_confidence(decisions, confidence_preset("tiny"), tmp_path / "assets" / "conf", progress=False)
    monkeypatch.setattr(assets, "assets_root", lambda: tmp_path / "assets")
    monkeypatch.setitem(assets.SHIPPED, "maze2d-umaze-tiny-confidence", "conf/checkpoint")
    runs = tmp_path / "runs" / "maze2d-umaze-tiny-confidence"
    found = shipped_confidence_if_same(runs, decisions, "tiny", "maze2d-umaze-tiny-confidence")
    assert found == tmp_path / "assets" / "conf" / "checkpoint"
    other = straight_decisions(n_conditions=8, horizon=16, samples=2, seed=1)  # other decisions: not that model
    assert shipped_confidence_if_same(runs, other, "tiny", "maze2d-umaze-tiny-confidence") is None
    assert shipped_confidence_if_same(runs, decisions, "quick", "maze2d-umaze-tiny-confidence") is None  # settings
    (runs / "checkpoint").mkdir(parents=True)
    (runs / "checkpoint" / "meta.json").write_text("{}")  # a run of the experiment's own is there: it is kept
    assert shipped_confidence_if_same(runs, decisions, "tiny", "maze2d-umaze-tiny-confidence") is None
