"""The ``rediffuser train`` commands end to end, and their one-line errors."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from rediffuser.cli import main
from rediffuser.data.hdf5 import save_d4rl
from rediffuser.training.runs import load_diffusion_model, load_value_model

from synthetic import locomotion_like


def _exit_code(argv: list[str]) -> int:
    with pytest.raises(SystemExit) as info:
        main(argv)
    return int(info.value.code or 0)


@pytest.fixture
def dataset(tmp_path):
    return save_d4rl(tmp_path / "hopper_toy-v2.hdf5", locomotion_like())


def test_train_diffuser_tiny_produces_a_checkpoint_that_loads_and_samples(tmp_path, dataset, capsys):
    out = tmp_path / "run"
    main(
        [
            "train",
            "diffuser",
            "--dataset",
            str(dataset),
            "--preset",
            "tiny",
            "--steps",
            "30",
            "--out",
            str(out),
            "--no-progress",
            "--set",
            "train.save_every=10",
        ]
    )
    assert "trained to step 30" in capsys.readouterr().out
    model, meta = load_diffusion_model(out)
    assert meta["task"] == "hopper" and meta["dataset"]["name"] == "hopper_toy-v2.hdf5"
    plans = model.sample({0: torch.zeros(2, 11)}, torch.Generator().manual_seed(0)).trajectories
    assert plans.shape == (2, 8, 14) and torch.isfinite(plans).all()
    main(
        [
            "train",
            "value",
            "--dataset",
            str(dataset),
            "--preset",
            "tiny",
            "--steps",
            "10",
            "--out",
            str(tmp_path / "value"),
            "--diffuser",
            str(out),
            "--no-progress",
        ]
    )
    value, _ = load_value_model(tmp_path / "value")
    assert value(plans, torch.zeros(2, dtype=torch.long)).shape == (2, 1)


@pytest.mark.parametrize(
    "args,message",
    [
        (["--dataset", "MISSING.hdf5"], "dataset file not found"),
        (["--preset", "huge"], "unknown preset 'huge'"),
        (["--set", "diffusion.horizon=13"], "horizon 13 is not divisible by 2"),
        (["--set", "train.steps"], "must look like section.field=value"),
        (["--steps", "0"], "train.steps must be at least 1"),
        (["--task", "pong"], "unknown task 'pong'"),
        (["--device", "cuda:7"] if not torch.cuda.is_available() else ["--device", "tpu"], "device"),
    ],
)
def test_user_errors_are_one_line_and_exit_2(tmp_path, dataset, capsys, args, message):
    argv = [
        "train",
        "diffuser",
        "--dataset",
        str(dataset),
        "--preset",
        "tiny",
        "--out",
        str(tmp_path / "r"),
        "--no-progress",
    ]
    argv += args
    if args[0] == "--dataset":
        argv = ["train", "diffuser", *args, "--task", "hopper", "--preset", "tiny"]
    assert _exit_code(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "r" / "checkpoint").exists()


def test_unknown_task_name_in_the_dataset_is_explained(tmp_path, capsys):
    path = save_d4rl(tmp_path / "mystery.hdf5", locomotion_like())
    assert _exit_code(["train", "diffuser", "--dataset", str(path)]) == 2
    assert "for a file with --task one of" in capsys.readouterr().err


def test_console_script_help_lists_every_option():
    out = subprocess.run(
        [sys.executable, "-m", "rediffuser", "train", "diffuser", "--help"],
        capture_output=True,
        text=True,
        check=True,
        env={"COLUMNS": "200", "PATH": ""},
    ).stdout
    for option in ("--dataset", "--preset", "--steps", "--seed", "--out", "--set", "--device", "train.batch_size"):
        assert option in out


def test_multi_value_options_accept_space_separated_values():
    from rediffuser.cli import expand_multi_value_options

    assert expand_multi_value_options(["eval", "--seeds", "0", "1", "2", "--out", "x"]) == [
        "eval",
        "--seeds",
        "0",
        "--seeds",
        "1",
        "--seeds",
        "2",
        "--out",
        "x",
    ]
    assert expand_multi_value_options(["--seeds", "3", "--seeds", "4"]) == ["--seeds", "3", "--seeds", "4"]


def test_unknown_option_is_a_usage_error_with_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        main(["train", "diffuser", "--bogus"])
    assert info.value.code == 2 and "--bogus" in capsys.readouterr().err
