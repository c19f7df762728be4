"""The KUKA experiment (Table 1's KUKA row, Table 4's beta ablation) on the tiny preset: paired episodes, resume."""

from __future__ import annotations

import json

import pytest

from rediffuser.errors import ConfigError
from rediffuser.experiments.kuka import experiment_preset, output_suffix, run_experiment
from rediffuser.training.checkpoint import weights_digest


def test_tiny_kuka_experiment_pairs_betas_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path / "data"))
    out, runs = tmp_path / "out", tmp_path / "runs"
    summary = run_experiment("tiny", out, runs, "cpu", progress=False)
    assert summary["published"] == {"diffuser": 60.5, "rediffuser": 67.0}
    assert summary["beta=0"]["seeds"] == 2 and summary["beta=20"]["episodes"] == 4
    seed = json.loads((out / "seed0.json").read_text())
    diffuser, rediffuser = seed["variants"]["beta=0"], seed["variants"]["beta=20"]
    for variant in (diffuser, rediffuser):
        assert len(variant["normalized_scores"]) == 2 and len(variant["reference_rule_scores"]) == 2
        assert all(score in (0.0, 100 / 3, 200 / 3, 100.0) for score in variant["normalized_scores"])
        assert variant["timing"]["planner_calls"] == 3  # three plan-and-execute stages
        assert all(c is not None and c <= 0 for c in variant["confidences"])  # every first plan is scored
    assert summary["beta=0"]["gain"] == 0.0 and summary["beta=0"]["gain_sem"] == 0.0
    seeds = [json.loads((out / f"seed{s}.json").read_text())["variants"] for s in (0, 1)]
    differences = [
        a - b
        for v in seeds
        for a, b in zip(v["beta=20"]["normalized_scores"], v["beta=0"]["normalized_scores"], strict=True)
    ]
    assert summary["beta=20"]["gain"] == pytest.approx(sum(differences) / len(differences))  # paired per episode
    assert (out / "final-scenes.png").stat().st_size > 0  # renders of the first seed's final scenes
    decisions = (out / "decisions.safetensors").stat().st_size
    assert decisions > 0 and "| 20 | ReDiffuser (paper's beta) |" in (out / "tables.md").read_text()
    capsys.readouterr()
    again = run_experiment("tiny", out, runs, "cpu", progress=False)
    printed = capsys.readouterr().out
    assert "training" not in printed and "collecting" not in printed  # every model, decision and seed reused
    assert again == summary

    given = experiment_preset("tiny")
    given.diffuser = str(runs / "kuka-stacking-3-tiny-diffuser")
    other = run_experiment("tiny", tmp_path / "given", runs, "cpu", given, progress=False)
    printed = capsys.readouterr().out
    assert "training the tiny Diffuser" not in printed and "collecting" in printed  # the given model, its decisions
    digest = weights_digest(runs / "kuka-stacking-3-tiny-diffuser")
    assert (runs / f"kuka-stacking-3-tiny-confidence-{digest[:8]}" / "checkpoint" / "meta.json").exists()
    given_seed = json.loads((tmp_path / "given" / "seed0.json").read_text())
    assert given_seed["settings"]["diffuser"] == seed["settings"]["diffuser"] == digest[:16]
    for beta in ("beta=0", "beta=20"):  # the same Diffuser on the same paired episodes
        assert other[beta]["per_seed_means"] == summary[beta]["per_seed_means"]
    assert output_suffix("tiny", experiment_preset("tiny")) == ""  # the default folder of a given model is its own
    assert output_suffix("tiny", given) == f"-diffuser-{digest[:8]}"


def test_kuka_experiment_refuses_a_given_model_of_another_task(tmp_path):
    config = experiment_preset("tiny")
    config.diffuser = "shipped:maze2d-umaze-quick-diffuser"
    with pytest.raises(ConfigError, match="not a KUKA Diffuser"):
        run_experiment("tiny", tmp_path / "out", tmp_path / "runs", "cpu", config, progress=False)


def test_kuka_experiment_needs_the_diffuser_baseline_and_a_known_preset(tmp_path):
    config = experiment_preset("tiny")
    config.betas = (4.0, 20.0)
    with pytest.raises(ConfigError, match="needs beta 0"):
        run_experiment("tiny", tmp_path / "out", tmp_path / "runs", "cpu", config, progress=False)
    with pytest.raises(ConfigError, match="unknown experiment preset 'fast'"):
        experiment_preset("fast")
