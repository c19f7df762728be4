"""Every command against a table of hostile inputs: exit 2, one line on stderr, no traceback, nothing changed."""

from __future__ import annotations

import json

import pytest
import torch

from hostile_cases import CASES, Fixtures, run_case
from rediffuser.cli import main
from rediffuser.data.hdf5 import save_d4rl
from rediffuser.data.maze2d_generator import generate_maze2d
from rediffuser.training.runs import load_diffusion_model
from tiny_models import straight_decisions, train_tiny_umaze


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    root = tmp_path_factory.mktemp("fixtures")
    data, _ = generate_maze2d("maze2d-umaze-v1", size=30_000, seed=0, progress=False)
    dataset = save_d4rl(root / "maze2d-umaze-small.hdf5", data)
    decisions = straight_decisions().save(root / "decisions.safetensors")
    return Fixtures(run=train_tiny_umaze(root / "run", steps=40), dataset=dataset, decisions=decisions)


@pytest.fixture(autouse=True)
def _private_data_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path / "cache"))


@pytest.mark.parametrize("name", sorted(CASES))
def test_hostile_input_is_one_line_exit_2_and_changes_nothing(name, tmp_path, fixtures):
    workspace = tmp_path / "ws"
    workspace.mkdir()
    outcome = run_case(CASES[name], workspace, fixtures)
    assert outcome.problems() == [], outcome.stderr
    assert not (workspace / "pwned").exists()


@pytest.mark.parametrize(
    "name, cause",
    [
        ("collect_dataset_states_on_a_maze", "--states dataset is for locomotion"),
        ("decisions_dataset_without_dataset_states", "add --states dataset"),
        ("locomotion_experiment_unknown_decision_states", "unknown --decision-states 'goals'"),
        ("locomotion_experiment_into_another_confidence_presets_folder", "--confidence-preset tiny, not reference"),
    ],
)
def test_refusals_name_their_own_cause(name, cause, tmp_path, fixtures):
    # the table only checks the form of a refusal; these cases could be refused for another reason first
    outcome = run_case(CASES[name], tmp_path, fixtures)
    assert outcome.code == 2 and cause in outcome.stderr, outcome.stderr


def test_export_refusal_names_the_folder_and_keeps_the_users_files(tmp_path, fixtures, capsys):
    victim = tmp_path / "victim"
    (victim / "sub").mkdir(parents=True)
    (victim / "notes.txt").write_text("x\n")
    with pytest.raises(SystemExit) as done:
        main(["export", "--checkpoint", str(fixtures.run), "--out", str(victim)])
    assert done.value.code == 2
    assert "did not write" in capsys.readouterr().err
    assert (victim / "notes.txt").read_text() == "x\n" and (victim / "sub").is_dir()


def test_export_replaces_only_its_own_earlier_export_and_says_so(tmp_path, fixtures, capsys):
    out = tmp_path / "exported"
    main(["export", "--checkpoint", str(fixtures.run), "--out", str(out)])
    assert "replacing" not in capsys.readouterr().err
    main(["export", "--checkpoint", str(fixtures.run), "--out", str(out)])
    err = capsys.readouterr().err
    assert "replacing the earlier exported checkpoint" in err and str(out) in err
    assert sorted(p.name for p in out.iterdir()) == ["meta.json", "weights.safetensors"]
    model, meta = load_diffusion_model(out)
    assert meta["exported_from"] and isinstance(model, torch.nn.Module)


def test_resume_after_a_partial_metrics_line(tmp_path, fixtures):
    run = tmp_path / "run"
    args = ["train", "diffuser", "--dataset", str(fixtures.dataset), "--task", "maze2d-umaze", "--preset", "tiny",
            "--out", str(run), "--no-progress", "--set", "train.save_every=10",
            "--set", "train.log_every=5"]  # fmt: skip
    main([*args, "--steps", "10"])
    with (run / "metrics.jsonl").open("a") as handle:
        handle.write('{"step": 11, "lo')  # a kill in the middle of a write
    main([*args, "--steps", "20"])
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [row["step"] for row in rows] == [5, 10, 15, 20]


def test_every_case_has_a_distinct_name_and_there_are_many():
    assert len(CASES) >= 40


def test_ctrl_c_says_what_happened_and_exits_130(monkeypatch, capsys):
    from rediffuser.data import registry

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(registry, "dataset_info", interrupted)
    with pytest.raises(SystemExit) as done:
        main(["data", "info", __file__])
    assert done.value.code == 130
    err = capsys.readouterr().err.strip()
    assert err.startswith("interrupted:") and "run the same command again" in err and "\n" not in err


@pytest.mark.parametrize("qpos", [[float("nan"), 1.0], [0.0, 0.0], [1.0, 1.0, 1.0], [9.0, 9.0], [2.0, 1.0]], ids=str)
def test_maze2d_reset_refuses_impossible_starts(qpos):
    import gymnasium as gym

    import rediffuser.envs  # noqa: F401  (registers the ids)

    env = gym.make("rediffuser/maze2d-umaze-v1")
    with pytest.raises(ValueError, match="qpos"):
        env.reset(seed=0, options={"qpos": qpos, "qvel": [0.0, 0.0]})
    observation, _ = env.reset(seed=0, options={"qpos": [1.0, 1.0], "qvel": [0.0, 0.0]})
    assert observation[:2].tolist() == [1.0, 1.0]
