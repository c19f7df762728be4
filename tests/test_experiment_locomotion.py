"""The locomotion experiment (Table 3) on the tiny preset: paired episodes, published planning settings, resume."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os

import numpy as np
import pytest

from rediffuser.cli.experiment import with_changes
from rediffuser.errors import CheckpointError, ConfigError
from rediffuser.experiments._resume import check_experiment_settings
from rediffuser.experiments.locomotion import (
    _confidence_suffix,
    _decisions_suffix,
    experiment_preset,
    output_suffix,
    run_experiment,
    spread_test_line,
    table3_totals,
    totals_row,
)


def test_tiny_locomotion_experiment_pairs_planners_and_resumes(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path / "data"))
    out, runs = tmp_path / "out", tmp_path / "runs"
    summary = run_experiment("tiny", out, runs, "cpu", progress=False, bc_dir=None)
    entry = summary["hopper-medium-v2"]
    assert entry["published"] == {"bc": 52.9, "diffuser": 92.9, "rediffuser": 100.2}
    assert entry["diffuser"]["seeds"] == 2 and entry["rediffuser"]["episodes"] == 4
    seed = json.loads((out / "hopper-medium-v2" / "seed0.json").read_text())
    assert seed["settings"]["rediffuser"]["top_k"] == 2  # hopper-medium's published k and scaling
    assert seed["settings"]["rediffuser"]["selection"] == {"rule": "guidance", "beta": 0.4}
    diffuser, rediffuser = seed["variants"]["diffuser"], seed["variants"]["rediffuser"]
    for variant in (diffuser, rediffuser):  # one executed decision per step, each with its value and confidence
        assert [len(c) for c in variant["executed_confidences"]] == variant["lengths"]
        assert [len(v) for v in variant["executed_values"]] == variant["lengths"]
        assert all(c <= 0 for episode in variant["executed_confidences"] for c in episode)
        assert max(variant["lengths"]) <= 6  # the tiny preset's episode cap
    table = (out / "tables.md").read_text()
    assert "| hopper-medium-v2 |" in table and "52.9 / 92.9 / 100.2" in table
    assert ", confidence preset tiny" in table.splitlines()[0]  # named even when it is the preset's own
    figure5 = json.loads((out / "hopper-medium-v2" / "figure5.json").read_text())
    assert figure5["steps"] == 8 and set(figure5["traces"]) == {"diffuser", "rediffuser"}  # the tiny horizon
    for trace in figure5["traces"].values():  # the plan made at t = 0 starts at the visited state of t = 0
        assert len(trace["planned"]) == 8 and 1 < len(trace["executed"]) <= 9
        assert trace["planned"][0] == pytest.approx(trace["executed"][0], abs=1e-4)
    assert (out / "hopper-medium-v2" / "figure5.png").stat().st_size > 0 and (out / "table3.png").stat().st_size > 0
    stored = json.loads((out / "summary.json").read_text())
    earlier_row = {**stored["summary"]["hopper-medium-v2"], "marker": 1}
    stored["summary"] = {"walker2d-medium-v2": earlier_row, **stored["summary"]}  # a row an earlier run wrote
    (out / "summary.json").write_text(json.dumps(stored))
    kept = run_experiment("tiny", out, runs, "cpu", progress=False, bc_dir=None)
    assert list(kept) == ["hopper-medium-v2", "walker2d-medium-v2"] and kept["walker2d-medium-v2"] == earlier_row
    assert "| walker2d-medium-v2 | 2 x 2 |" in (out / "tables.md").read_text()
    assert "| **average of 2** (Diffuser > BC on 0 of 0;" in (out / "tables.md").read_text()  # no BC rows here
    assert json.loads((out / "summary.json").read_text())["totals"]["datasets"] == 2
    legacy = {k: v for k, v in earlier_row.items() if k != "config"}  # written before rows carried their config
    stored["summary"]["walker2d-medium-v2"] = legacy
    (out / "summary.json").write_text(json.dumps(stored))
    assert run_experiment("tiny", out, runs, "cpu", progress=False, bc_dir=None)["walker2d-medium-v2"] == legacy
    stored["summary"]["walker2d-medium-v2"] = {**earlier_row, "config": {**earlier_row["config"], "candidates": 7}}
    (out / "summary.json").write_text(json.dumps(stored))
    assert "walker2d-medium-v2" not in run_experiment("tiny", out, runs, "cpu", progress=False, bc_dir=None)
    stored["summary"]["walker2d-medium-v2"] = {**earlier_row, "config": {**earlier_row["config"], "conv": "winograd"}}
    (out / "summary.json").write_text(json.dumps(stored))  # another convolution algorithm: float rounding only
    assert "walker2d-medium-v2" in run_experiment("tiny", out, runs, "cpu", progress=False, bc_dir=None)
    del stored["summary"]["walker2d-medium-v2"]
    (out / "summary.json").write_text(json.dumps(stored))
    capsys.readouterr()
    again = run_experiment("tiny", out, runs, "cpu", progress=False, bc_dir=None)
    printed = capsys.readouterr().out
    assert "training" not in printed and "Figure 5" not in printed  # every model, seed and figure reused
    assert again == summary
    weights = runs / "hopper-medium-v2-3000-tiny-confidence" / "checkpoint" / "weights.safetensors"
    digest = hashlib.sha256(weights.read_bytes()).hexdigest()
    weights.unlink()  # as results/locomotion/wip/ kept a large confidence model's meta only
    assert run_experiment("tiny", out, runs, "cpu", progress=False, bc_dir=None) == summary
    printed = capsys.readouterr().out
    assert "training the confidence model" in printed and "seed 0" not in printed  # retrained the same: seeds reused
    assert hashlib.sha256(weights.read_bytes()).hexdigest() == digest

    seed_path = out / "hopper-medium-v2" / "seed0.json"
    original = seed_path.read_text()
    seed = json.loads(original)
    assert "compile" not in seed["settings"] and seed["compiled"] is False  # recorded, not matched
    assert "short_kernels" not in seed  # the tiny hopper U-Net's innermost level has 4 steps: oneDNN's path
    assert summary["hopper-medium-v2"]["compiled_seeds"] == 0 and "compiled)" not in (out / "tables.md").read_text()
    seed["settings"]["compile"] = True  # a compiled seed stored before ``compiled`` replaced the settings key
    del seed["compiled"]
    seed["short_kernels"] = True  # as a HalfCheetah seed planned on the short-sequence kernels records
    seed_path.write_text(json.dumps(seed))
    mixed = run_experiment("tiny", out, runs, "cpu", progress=False, bc_dir=None)
    assert "seed 0" not in capsys.readouterr().out  # reused: compilation changes rounding, not what is planned
    assert mixed["hopper-medium-v2"]["compiled_seeds"] == 1 and mixed["hopper-medium-v2"]["short_kernel_seeds"] == 1
    assert "(1 of 2 seeds compiled) (1 of 2 seeds on the short kernels) |" in (out / "tables.md").read_text()
    seed_path.write_text(original)
    import fcntl

    import rediffuser.experiments.locomotion as experiment

    held = []  # whether another process could take the summary lock while the summary is written

    def write_summary_checking_the_lock(*args, **kwargs):
        with open(out / experiment.SUMMARY_LOCK, "a") as other:  # another open file: as another process's
            try:
                fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
                held.append(False)
            except BlockingIOError:
                held.append(True)
        return original_write_summary(*args, **kwargs)

    original_write_summary = experiment.write_summary
    monkeypatch.setattr(experiment, "write_summary", write_summary_checking_the_lock)
    run_experiment("tiny", out, runs, "cpu", progress=False, bc_dir=None)
    assert held == [True]  # merged with the folder's rows and written under the lock
    monkeypatch.setattr(experiment, "write_summary", original_write_summary)

    flat = with_changes(experiment_preset("tiny"), {"guide_scale": 0.0, "seeds": None})  # --guide-scale 0 is kept
    assert flat.guide_scale == 0.0 and flat.seeds == (0, 1)
    preset_model = runs / "hopper-medium-v2-3000-tiny-confidence" / "checkpoint" / "meta.json"
    preset_meta = preset_model.read_bytes()
    run_experiment("tiny", out, runs, "cpu", flat, progress=False, bc_dir=None)
    printed = capsys.readouterr().out
    assert "training the tiny" not in printed  # the same Diffuser and value function
    assert "decisions" in printed and "training the confidence model" in printed  # of the unguided planner
    assert preset_model.read_bytes() == preset_meta  # the guided decisions' model is left for the preset's runs
    assert (runs / "hopper-medium-v2-3000-tiny-confidence-guide-0" / "checkpoint" / "meta.json").exists()
    seed = json.loads((out / "hopper-medium-v2" / "seed0.json").read_text())
    assert seed["settings"]["guide_scale"] == 0.0  # recomputed, not the guided seed's result
    assert "no guidance (the candidates ranked by value)" in (out / "tables.md").read_text()
    assert "conv" not in seed["settings"]  # direct convolutions: the settings earlier results were stored with
    run_experiment("tiny", out, runs, "cpu", with_changes(flat, {"conv": "winograd"}), progress=False, bc_dir=None)
    assert "seed 0" in capsys.readouterr().out  # recomputed with the other convolutions
    assert json.loads((out / "hopper-medium-v2" / "seed0.json").read_text())["settings"]["conv"] == "winograd"

    given = with_changes(flat, {"diffuser": str(runs / "hopper-medium-v2-3000-tiny-diffuser")})
    given.value = str(runs / "hopper-medium-v2-3000-tiny-value" / "checkpoint")  # a run or a checkpoint folder
    assert run_experiment("tiny", out, runs, "cpu", given, progress=False, bc_dir=None)["hopper-medium-v2"]
    printed = capsys.readouterr().out
    assert "training the tiny" not in printed and "training the confidence model" in printed
    assert len(list(runs.glob("hopper-medium-v2-3000-tiny-confidence-guide-0-*"))) == 1  # its own, beside the others


def test_decisions_at_dataset_states_get_their_own_files(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path / "data"))
    out, runs = tmp_path / "out", tmp_path / "runs"
    config = with_changes(experiment_preset("tiny"), {"seeds": (0,)})
    run_experiment("tiny", out, runs, "cpu", config, progress=False, bc_dir=None)
    reset_decisions = (out / "hopper-medium-v2" / "decisions.safetensors").read_bytes()
    reset_seed = json.loads((out / "hopper-medium-v2" / "seed0.json").read_text())
    assert "decision_states" not in reset_seed["settings"]  # the settings earlier results were stored with
    dataset_states = with_changes(config, {"decision_states": "dataset"})
    with pytest.raises(ConfigError, match="holds the experiment with --decision-states reset, not dataset"):
        run_experiment("tiny", out, runs, "cpu", dataset_states, progress=False, bc_dir=None)  # its seeds stay
    assert output_suffix("tiny", dataset_states) == "-dataset-states"
    capsys.readouterr()
    other = tmp_path / "out-dataset-states"
    run_experiment("tiny", other, runs, "cpu", dataset_states, progress=True, bc_dir=None)
    printed, shown = capsys.readouterr()
    assert "hopper-medium-v2 seed 0 rediffuser" in shown and "running=" in shown  # the per-step bar
    assert "at dataset states" in printed and "training the tiny" not in printed  # the same Diffuser and value
    seed = json.loads((other / "hopper-medium-v2" / "seed0.json").read_text())
    assert seed["settings"]["decision_states"] == "dataset" and seed["settings"]["decisions"] != reset_seed[
        "settings"]["decisions"]  # fmt: skip
    assert seed["settings"]["confidence"] != reset_seed["settings"]["confidence"]
    assert (out / "hopper-medium-v2" / "decisions.safetensors").read_bytes() == reset_decisions  # left as it was
    assert json.loads((out / "hopper-medium-v2" / "seed0.json").read_text()) == reset_seed
    assert (other / "hopper-medium-v2" / "decisions-dataset-states.safetensors").exists()
    assert (runs / "hopper-medium-v2-3000-tiny-confidence").exists()
    assert (runs / "hopper-medium-v2-3000-tiny-confidence-dataset-states").exists()
    with pytest.raises(ConfigError, match="unknown --decision-states 'goals'"):
        run_experiment("tiny", out, runs, "cpu", with_changes(config, {"decision_states": "goals"}), progress=False)


def test_locomotion_experiment_refuses_unknown_datasets_and_presets(tmp_path):
    config = experiment_preset("tiny")
    config.datasets = ("maze2d-umaze-v1",)
    with pytest.raises(ConfigError, match="not one of the locomotion datasets"):
        run_experiment("tiny", tmp_path / "out", tmp_path / "runs", "cpu", config, progress=False)
    config = with_changes(experiment_preset("tiny"), {"guide_scale": -1.0})
    with pytest.raises(ConfigError, match="--guide-scale must be a number >= 0"):
        run_experiment("tiny", tmp_path / "out", tmp_path / "runs", "cpu", config, progress=False)
    config = with_changes(experiment_preset("tiny"), {"conv": "fft"})
    with pytest.raises(ConfigError, match="unknown --conv 'fft'"):
        run_experiment("tiny", tmp_path / "out", tmp_path / "runs", "cpu", config, progress=False)
    assert not (tmp_path / "runs").exists()  # refused before anything trained
    config = with_changes(experiment_preset("tiny"), {"diffuser": "shipped:hopper-medium-quick-diffuser"})
    config.datasets = ("hopper-medium-v2", "hopper-medium-replay-v2")
    with pytest.raises(ConfigError, match="pass exactly one --datasets"):
        run_experiment("tiny", tmp_path / "out", tmp_path / "runs", "cpu", config, progress=False)
    config.datasets = ("hopper-medium-replay-v2",)
    with pytest.raises(ConfigError, match="trained on hopper-medium-v2, not hopper-medium-replay-v2"):
        run_experiment("tiny", tmp_path / "out", tmp_path / "runs", "cpu", config, progress=False)
    config.diffuser = str(tmp_path / "nowhere")
    with pytest.raises(CheckpointError, match="no checkpoint at"):
        run_experiment("tiny", tmp_path / "out", tmp_path / "runs", "cpu", config, progress=False)
    with pytest.raises(ConfigError, match="unknown experiment preset 'fast'"):
        experiment_preset("fast")


def test_the_quick_experiment_plans_with_the_shipped_models_that_match_its_preset(tmp_path):
    """The shipped hopper-medium Diffuser is the quick preset's run (40k steps of batch 128), so the experiment plans
    with it instead of training it again; the shipped value (batch 32) is not the preset's, so it trains its own;
    a run already begun in ``--runs`` is resumed, never replaced by the shipped one."""
    from rediffuser.assets import shipped_checkpoint
    from rediffuser.config import to_dict
    from rediffuser.experiments._resume import shipped_if_preset
    from rediffuser.tasks import task_of_dataset

    hopper = task_of_dataset("hopper-medium-v2")
    diffuser, value = to_dict(hopper.diffuser_preset("quick")), to_dict(hopper.value_preset("quick"))
    own = tmp_path / "hopper-medium-v2-quick-diffuser"
    shipped = shipped_checkpoint("hopper-medium-quick-diffuser")
    assert shipped_if_preset(own, diffuser, "hopper-medium-quick-diffuser") == shipped
    longer = {**diffuser, "train": {**diffuser["train"], "steps": 50_000}}  # more steps than it was trained for
    assert shipped_if_preset(own, longer, "hopper-medium-quick-diffuser") == own
    own_value = tmp_path / "hopper-medium-v2-quick-value"
    assert shipped_if_preset(own_value, value, "hopper-medium-quick-value") == own_value
    assert shipped_if_preset(own, diffuser, "walker2d-medium-quick-diffuser") == own  # not shipped
    (own / "checkpoint").mkdir(parents=True)
    (own / "checkpoint" / "meta.json").write_text("{}")
    assert shipped_if_preset(own, diffuser, "hopper-medium-quick-diffuser") == own
    quick = experiment_preset("quick")
    assert (quick.guide_scale, quick.conv, quick.compile) == (0.0, "auto", False)  # ranked by value, Winograd


def test_a_seed_records_the_short_kernels_of_a_halfcheetah_diffuser():
    """Seeds record ``short_kernels`` when the Diffuser's U-Net takes them (HalfCheetah's H 4, the quick preset), not
    when its reference numerics are switched on, and never for a horizon-32 Diffuser."""
    from types import SimpleNamespace

    from rediffuser.diffusion.factory import build_diffusion
    from rediffuser.diffusion.networks import use_reference_kernels
    from rediffuser.experiments.locomotion import _takes_short_kernels
    from rediffuser.presets import diffuser_preset, task_dims

    def models_of(task: str) -> SimpleNamespace:
        diffusion = build_diffusion(diffuser_preset(task, "quick"), *task_dims(task))
        return SimpleNamespace(diffuser=SimpleNamespace(diffusion=diffusion))

    cheetah = models_of("halfcheetah")
    assert _takes_short_kernels(cheetah)
    use_reference_kernels(cheetah.diffuser.diffusion.model, True)
    assert not _takes_short_kernels(cheetah)
    assert not _takes_short_kernels(models_of("hopper"))


def test_table3_totals_count_the_targets_over_the_datasets_held():
    def row(diffuser, d_spread, rediffuser, r_spread, bc, published):
        return {
            "diffuser": {"mean": diffuser, "std_across_seeds": d_spread},
            "rediffuser": {"mean": rediffuser, "std_across_seeds": r_spread},
            "bc": {"mean": bc},
            "published": published,
        }

    paper = {"bc": 50.0, "diffuser": 80.0, "rediffuser": 90.0}
    summary = {
        "a": row(60.0, 4.0, 70.0, 2.0, 50.0, paper),  # beats BC; ReDiffuser better, smaller spread
        "b": row(30.0, 1.0, 30.0, 3.0, 40.0, {**paper, "bc": 30.0}),  # below BC; a tie counts as "at least"
        "c": row(45.0, 2.0, 40.0, 2.0, 44.0, paper),  # beats BC; ReDiffuser worse, same spread (not smaller)
    }
    totals = table3_totals(summary)
    assert totals["datasets"] == 3 and totals["datasets_with_bc"] == 3
    assert totals["diffuser_mean"] == pytest.approx(45.0) and totals["rediffuser_mean"] == pytest.approx(140 / 3)
    assert totals["bc_mean"] == pytest.approx(134 / 3)
    assert totals["published"] == pytest.approx({"bc": 130 / 3, "diffuser": 80.0, "rediffuser": 90.0})
    counts = ("diffuser_beats_bc", "rediffuser_at_least_diffuser", "rediffuser_smaller_spread")
    assert [totals[k] for k in counts] == [2, 2, 1]
    assert totals["diffuser_mean_spread"] == pytest.approx(7 / 3) and totals["rediffuser_mean_spread"] == pytest.approx(
        7 / 3
    )
    assert totals_row(totals).startswith(
        "| **average of 3** (Diffuser > BC on 2 of 3; ReDiffuser >= Diffuser on 2 of 3"
    )
    summary["a"]["diffuser"]["seeds"] = 1  # one seed has no spread: counted over the others
    assert table3_totals(summary)["datasets_with_several_seeds"] == 2
    assert table3_totals(summary)["rediffuser_smaller_spread"] == 0
    del summary["a"]["diffuser"]["seeds"]
    del summary["b"]["bc"]  # a dataset without BC: no BC average, the BC count over the others
    totals = table3_totals(summary)
    assert (
        totals["bc_mean"] is None and totals["datasets_with_bc"] == 2 and "| - | - | 45.0 ± 2.3 |" in totals_row(totals)
    )
    assert totals["spread_test"] is None  # rows without their episode scores (summarized before they kept them)


def test_table3_totals_test_the_spread_difference_over_the_rows_with_episodes():
    def row(diffuser_seeds, rediffuser_seeds):
        def stats(seeds):
            means = [sum(s) / len(s) for s in seeds]
            spread = float(np.std(means, ddof=1)) if len(means) > 1 else 0.0
            return {"mean": float(np.mean(means)), "std_across_seeds": spread, "seeds": len(seeds),
                    "per_seed_scores": seeds}  # fmt: skip

        return {"diffuser": stats(diffuser_seeds), "rediffuser": stats(rediffuser_seeds), "published": {}}

    summary = {
        "a": row([[10.0, 12.0], [30.0, 32.0], [50.0, 52.0]], [[30.0, 31.0], [31.0, 32.0], [30.0, 33.0]]),
        "b": row([[5.0, 6.0], [25.0, 26.0]], [[15.0, 16.0], [16.0, 15.0]]),
        "c": row([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], [[1.0, 2.0], [4.0, 5.0]]),  # episodes differ: not tested
        "d": row([[7.0, 8.0]], [[7.0, 9.0]]),  # one seed: no spread
    }
    test = table3_totals(summary)["spread_test"]
    assert test["tested"] == ["a", "b"] and test["datasets"] == 2
    expected = np.mean([summary[n]["rediffuser"]["std_across_seeds"] - summary[n]["diffuser"]["std_across_seeds"]
                        for n in ("a", "b")])  # fmt: skip
    assert test["difference"] == pytest.approx(expected) and test["difference"] < 0
    assert 0.0 <= test["p_smaller"] <= 1.0 and 0.0 <= test["p_two_sided"] <= 1.0
    line = spread_test_line(test)
    assert line.startswith("Spread across seeds, ReDiffuser - Diffuser, mean over 2 datasets: -")
    assert "two-sided p" in line


def test_an_interrupted_seed_resumes_from_the_planner_it_was_running(tmp_path, monkeypatch, capsys):
    import rediffuser.experiments.locomotion as experiment

    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path / "data"))
    out, runs = tmp_path / "out", tmp_path / "runs"
    config = with_changes(experiment_preset("tiny"), {"seeds": [0]})
    run_experiment("tiny", out, runs, "cpu", config, progress=False, bc_dir=None)
    seed_path = out / "hopper-medium-v2" / "seed0.json"
    uninterrupted = json.loads(seed_path.read_text())
    assert not list(seed_path.parent.glob("*.part.json"))  # the halves are gone once the seed is stored
    seed_path.unlink()

    rollouts, interrupt, original_rollout = [], [2], experiment.rollout_shard

    def interrupted_in_the_second_planner(*args, **kwargs):
        rollouts.append(args[0])
        if len(rollouts) in interrupt:
            raise KeyboardInterrupt
        return original_rollout(*args, **kwargs)

    monkeypatch.setattr(experiment, "rollout_shard", interrupted_in_the_second_planner)
    with pytest.raises(KeyboardInterrupt):
        run_experiment("tiny", out, runs, "cpu", config, progress=False, bc_dir=None)
    assert not seed_path.exists()
    assert [p.name for p in seed_path.parent.glob("*.part.json")] == ["seed0.diffuser.part.json"]

    rollouts.clear()
    interrupt.clear()
    run_experiment("tiny", out, runs, "cpu", config, progress=False, bc_dir=None)
    assert len(rollouts) == 1 and rollouts[0].options.beta != 0  # only ReDiffuser's episodes ran again
    resumed = json.loads(seed_path.read_text())
    for result in (uninterrupted, resumed):
        for variant in result["variants"].values():
            del variant["timing"]
    assert resumed == uninterrupted  # the kept half and the rerun half are what one run makes
    assert not list(seed_path.parent.glob("*.part.json"))

    part = seed_path.with_name("seed0.diffuser.part.json")  # a half of other settings is not reused
    part.write_text(json.dumps({"variant": {"normalized_scores": [1e9]}, "settings": {"episodes": 1}}))
    seed_path.unlink()
    rollouts.clear()
    run_experiment("tiny", out, runs, "cpu", config, progress=False, bc_dir=None)
    assert len(rollouts) == 2 and not part.exists()


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="two worker processes need two cores")
def test_jobs_run_the_seeds_in_pinned_workers_and_summarize_as_one_process(tmp_path, monkeypatch, capfd):
    import torch

    import rediffuser.experiments._parallel as parallel

    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path / "data"))
    monkeypatch.setattr(parallel, "available_cores", lambda: sorted(os.sched_getaffinity(0))[:2])  # any machine
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as each of the two workers runs: the same float rounding
    try:
        one = run_experiment("tiny", tmp_path / "one", tmp_path / "runs-one", "cpu", progress=False, bc_dir=None)
    finally:
        torch.set_num_threads(threads)
    capfd.readouterr()
    two = run_experiment("tiny", tmp_path / "two", tmp_path / "runs-two", "cpu", progress=False, bc_dir=None, jobs=2)
    printed = capfd.readouterr().out
    assert "2 units of work on 2 workers (1 core(s) each)" in printed
    assert "[hopper-medium-v2] seed 0: done" in printed and "[hopper-medium-v2] seed 1: done" in printed
    assert printed.count("training the tiny Diffuser") == 1  # once, by the first worker; the other waited

    def without_timing(entry):
        if isinstance(entry, dict):
            return {k: without_timing(v) for k, v in entry.items() if not k.startswith("ms_")}
        return entry

    assert without_timing(two) == without_timing(one)
    for seed in (0, 1):
        a, b = (
            json.loads((tmp_path / run / "hopper-medium-v2" / f"seed{seed}.json").read_text()) for run in ("one", "two")
        )
        for result in (a, b):
            for variant in result["variants"].values():
                del variant["timing"]
        assert a == b
    assert (tmp_path / "two" / "tables.md").exists()
    assert (tmp_path / "two" / "hopper-medium-v2" / "figure5.png").exists()


@pytest.mark.parametrize("jobs,message", [(0, "--jobs must be at least 1"), (10_000, "needs as many CPU cores")])
def test_impossible_jobs_are_refused_before_any_work(tmp_path, jobs, message):
    with pytest.raises(ConfigError, match=message):
        run_experiment("tiny", tmp_path / "out", tmp_path / "runs", "cpu", progress=False, bc_dir=None, jobs=jobs)
    assert not (tmp_path / "out").exists() and not (tmp_path / "runs").exists()


def test_a_confidence_preset_of_its_own_gets_its_own_confidence_model(tmp_path, monkeypatch):
    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path / "data"))
    runs = tmp_path / "runs"
    config = with_changes(experiment_preset("tiny"), {"seeds": [0], "confidence_preset": "reference"})
    run_experiment("tiny", tmp_path / "out", runs, "cpu", config, progress=False, bc_dir=None)
    assert not (runs / "hopper-medium-v2-3000-tiny-confidence").exists()  # the preset's own is left alone
    folder = runs / "hopper-medium-v2-3000-tiny-confidence-reference-preset"
    meta = json.loads((folder / "checkpoint" / "meta.json").read_text())
    assert meta["config"]["model"]["distance"] == "euclidean" and meta["config"]["model"]["normalization"] == "none"
    seed = json.loads((tmp_path / "out" / "hopper-medium-v2" / "seed0.json").read_text())
    executed = [c for episode in seed["variants"]["rediffuser"]["executed_confidences"] for c in episode]
    assert executed and all(c <= 0 for c in executed)
    with pytest.raises(ConfigError, match="holds the experiment with --confidence-preset reference, not tiny"):
        run_experiment("tiny", tmp_path / "out", runs, "cpu", with_changes(config, {"confidence_preset": "tiny"}))


def test_confidence_model_folders_and_default_experiment_folders_are_named_by_the_preset():
    quick = experiment_preset("quick")
    assert quick.confidence_preset == "reference" == experiment_preset("paper").confidence_preset
    assert output_suffix("quick", quick) == ""  # results/locomotion/experiment-quick
    assert _confidence_suffix("quick", quick) == "-reference-preset"  # the folder the model was trained in
    squared = with_changes(quick, {"confidence_preset": "quick"})
    assert _confidence_suffix("quick", squared) == ""
    assert output_suffix("quick", squared) == "-quick"  # results/locomotion/experiment-quick-quick
    both = with_changes(squared, {"decision_states": "dataset"})
    assert output_suffix("quick", both) == "-dataset-states-quick"
    assert _decisions_suffix("quick", quick) == ""  # the folders that the committed runs were trained in
    assert _decisions_suffix("quick", with_changes(quick, {"guide_scale": 0.1})) == "-guide-0.1"
    published = dataclasses.replace(quick, guide_scale=None, keep=1)  # the reference's scales, the paper's top 1
    assert _decisions_suffix("quick", published) == "-guide-published-keep-1"
    assert _decisions_suffix("paper", experiment_preset("paper")) == ""
    assert output_suffix("quick", with_changes(quick, {"top_k": 3, "scaling": 1e-9})) == "-top-k-3-scaling-1e-09"
    with pytest.raises(ConfigError, match="--scaling must be a number >= 0"):
        check_experiment_settings(with_changes(quick, {"scaling": -1.0}))
    # named by the experiment preset, not by its default: a switch of the default keeps every folder's name
    assert _confidence_suffix("quick", with_changes(experiment_preset("paper"), {"confidence_preset": "quick"})) == ""


def test_elite_changes_only_the_diffuser_half_in_its_own_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path / "data"))
    runs, tiny = tmp_path / "runs", experiment_preset("tiny")
    elite = with_changes(tiny, {"elite": 2})
    assert output_suffix("tiny", tiny) == "" and output_suffix("tiny", elite) == "-elite-2"
    for k, message in ((5, "--elite 5 exceeds --candidates 4"), (0, "--elite must be at least 1")):
        with pytest.raises(ConfigError, match=message):
            run_experiment("tiny", tmp_path / "bad", runs, "cpu", with_changes(tiny, {"elite": k}), progress=False)
    assert not (tmp_path / "bad").exists() and not runs.exists()  # refused before any model is trained
    tiny = dataclasses.replace(tiny, seeds=(0,))
    run_experiment("tiny", tmp_path / "best", runs, "cpu", tiny, progress=False, bc_dir=None)
    run_experiment("tiny", tmp_path / "mean", runs, "cpu", dataclasses.replace(elite, seeds=(0,)), progress=False)
    best, mean = (json.loads((tmp_path / f / "hopper-medium-v2" / "seed0.json").read_text()) for f in ("best", "mean"))
    assert "elite" not in best["settings"] and mean["settings"]["elite"] == 2  # the stored seeds keep their key
    for key in ("raw_returns", "lengths", "executed_confidences"):  # ReDiffuser plans and executes as before
        assert mean["variants"]["rediffuser"][key] == best["variants"]["rediffuser"][key]
    assert mean["variants"]["diffuser"]["raw_returns"] != best["variants"]["diffuser"]["raw_returns"]  # other actions
    assert "the Diffuser executing the mean first action of its 2 best" in (tmp_path / "mean" / "tables.md").read_text()
    with pytest.raises(ConfigError, match="elite"):  # another experiment: a folder of elite 1 is refused
        run_experiment("tiny", tmp_path / "best", runs, "cpu", dataclasses.replace(elite, seeds=(0,)), progress=False)


def test_expected_action_changes_only_the_rediffuser_half_in_its_own_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path / "data"))
    runs, tiny = tmp_path / "runs", dataclasses.replace(experiment_preset("tiny"), seeds=(0,))
    expected = with_changes(tiny, {"expected_action": True})
    assert output_suffix("tiny", expected) == "-expected-action"
    with pytest.raises(ConfigError, match="beta 0 is the plain Diffuser"):
        run_experiment("tiny", tmp_path / "bad", runs, "cpu", with_changes(expected, {"scaling": 0.0}), progress=False)
    assert not (tmp_path / "bad").exists() and not runs.exists()  # refused before any model is trained
    run_experiment("tiny", tmp_path / "drawn", runs, "cpu", tiny, progress=False, bc_dir=None)
    run_experiment("tiny", tmp_path / "expected", runs, "cpu", expected, progress=False, bc_dir=None)
    drawn, mean = (
        json.loads((tmp_path / f / "hopper-medium-v2" / "seed0.json").read_text()) for f in ("drawn", "expected")
    )
    assert "expected_action" not in drawn["settings"]["rediffuser"]  # the stored seeds keep their key
    assert mean["settings"]["rediffuser"]["expected_action"] is True
    for key in ("raw_returns", "lengths", "executed_confidences"):  # the Diffuser plans and executes as before
        assert mean["variants"]["diffuser"][key] == drawn["variants"]["diffuser"][key]
    assert mean["variants"]["rediffuser"]["raw_returns"] != drawn["variants"]["rediffuser"]["raw_returns"]
    assert "ReDiffuser executing its expected first action" in (tmp_path / "expected" / "tables.md").read_text()
    with pytest.raises(ConfigError, match="expected_action"):  # another experiment: a drawn-action folder refuses it
        run_experiment("tiny", tmp_path / "drawn", runs, "cpu", expected, progress=False)
