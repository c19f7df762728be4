"""The confidence function: decision layouts, truncation, RND networks, training, checkpoints, decisions files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from safetensors.numpy import save_file

from rediffuser.cli import main
from rediffuser.confidence import (
    ConfidenceModel,
    DecisionSet,
    collect_decisions,
    confidence_preset,
    decision_inputs,
    diffuser_identity,
    horizon_set,
    load_confidence_model,
    pad_with_target,
    rnd_layout,
    train_confidence,
    truncate,
)
from rediffuser.confidence.decisions import augmentation_index
from rediffuser.confidence.rnd import ARCHITECTURES, rnd_distance
from rediffuser.config import apply_overrides
from rediffuser.errors import CheckpointError, ConfigError, DatasetError
from rediffuser.evaluation.loading import build_planner
from rediffuser.tasks import get_task
from rediffuser.training.runs import load_diffusion_model
from tiny_models import straight_decisions, train_tiny_umaze


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    return train_tiny_umaze(tmp_path_factory.mktemp("tiny") / "run")


@pytest.fixture(scope="module")
def tiny_decisions(tiny_run):
    planner = build_planner("diffuser", tiny_run, "maze2d-umaze-v1", torch.device("cpu"))
    _, meta = load_diffusion_model(tiny_run)
    generator = torch.Generator().manual_seed(0)
    return collect_decisions(planner, "maze2d-umaze", 128, 8, 8, generator, progress=False, source_meta=meta)


def _plans(n: int = 2, horizon: int = 8) -> np.ndarray:
    """Plans whose state t of plan i is (i, t, 10 i + t, -t): every entry says where it came from."""
    i, t = np.meshgrid(np.arange(n), np.arange(horizon), indexing="ij")
    return np.stack([i, t, 10 * i + t, -t], axis=-1).astype(np.float32)


def _reference_truncation(layout: np.ndarray, h: int, horizon: int) -> np.ndarray:
    """The reference rnd_train.py's cut, on the (target, s_0, ..., s_{H-2}) layout, time-major."""
    if h == horizon:
        return layout
    return np.concatenate([layout[:1], layout[-(h - 1) :], np.tile(layout[:1], (horizon - h, 1))])


# ------------------------------------------------------------------------------------------- layouts
def test_rnd_layout_moves_the_target_to_the_front():
    plans = _plans()
    layout = rnd_layout(plans)
    np.testing.assert_array_equal(layout[:, 0], plans[:, -1])
    np.testing.assert_array_equal(layout[:, 1:], plans[:, :-1])


def test_truncation_keeps_the_last_states_and_pads_with_the_target():
    plans = _plans(horizon=8)
    cut = truncate(plans, 3, 8)
    assert cut.shape == (2, 8, 4)
    np.testing.assert_array_equal(cut[:, :3], plans[:, 5:])  # s_5 (a midpoint) is the new start
    np.testing.assert_array_equal(cut[:, 3:], np.repeat(plans[:, -1:], 5, axis=1))  # then the target
    per_row = truncate(plans, np.array([8, 2]), 8)
    np.testing.assert_array_equal(per_row[0], plans[0])
    np.testing.assert_array_equal(per_row[1, :2], plans[1, 6:])


@pytest.mark.parametrize("h", [2, 4, 6, 8])
def test_truncation_in_the_rnd_layout_is_the_reference_codes(h):
    plans = _plans(horizon=8)
    ours = rnd_layout(truncate(plans, h, 8))
    for plan, row in zip(plans, ours, strict=True):
        np.testing.assert_array_equal(row, _reference_truncation(rnd_layout(plan), h, 8))


def test_a_sampled_short_plan_gets_the_layout_of_a_truncated_long_one():
    plans = _plans(horizon=8)
    short = plans[:, 4:]  # what the Diffuser would plan with horizon 4 from s_4
    np.testing.assert_array_equal(decision_inputs(short, 8), rnd_layout(truncate(plans, 4, 8)))
    np.testing.assert_array_equal(pad_with_target(short, 8)[:, 4:], np.repeat(short[:, -1:], 4, axis=1))


def test_horizon_sets_and_augmentation():
    assert horizon_set(4, 16, 4) == [4, 8, 12, 16]
    assert horizon_set(96, 128, 8) == [96, 104, 112, 120, 128]  # KUKA
    assert get_task("kuka").confidence.horizons(128) == [96, 104, 112, 120, 128]
    assert get_task("maze2d-large").confidence.horizons(384) == list(range(32, 385, 32))
    assert get_task("hopper").confidence.horizons(32) == [32]
    with pytest.raises(ConfigError, match="gap 5 does not divide the horizon 16"):
        horizon_set(5, 16, 5)
    with pytest.raises(ConfigError, match="do not end at 128"):
        horizon_set(96, 128, 7)
    generator = torch.Generator().manual_seed(0)
    source, horizons = augmentation_index(3, [4, 8, 12, 16], "paper", generator)
    assert source.tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2] and horizons.tolist() == [4, 8, 12, 16] * 3
    source, horizons = augmentation_index(100, [4, 8, 12, 16], "code", generator)
    assert len(source) == 500 and (horizons[:100] == 16).all()  # the full decisions, then 4 random copies
    assert set(horizons[100:].tolist()) == {4, 8, 12, 16}
    with pytest.raises(ConfigError, match="unknown augmentation"):
        augmentation_index(3, [4, 8, 12, 16], "magic", generator)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------- networks
def _linear_shapes(network: torch.nn.Module) -> list[tuple[int, int]]:
    return [(m.in_features, m.out_features) for m in network.modules() if isinstance(m, torch.nn.Linear)]


@pytest.mark.parametrize(
    "task,channels,length,target_heads,predictor_heads",
    [
        ("maze2d-umaze", 4, 128, [(1792, 240)], [(1792, 896), (896, 240), (240, 240)]),
        ("maze2d-large", 4, 384, [(1792, 384)], [(1792, 896), (896, 384), (384, 384)]),
        ("hopper", 11, 32, [(880, 150)], [(880, 440), (440, 150), (150, 150)]),
        ("walker2d", 17, 32, [(1360, 250)], [(1360, 680), (680, 250), (250, 250)]),
        ("kuka", 39, 128, [(1248, 510)], [(1248, 510), (510, 510), (510, 510)]),
    ],
)
def test_architectures_match_the_paper(task, channels, length, target_heads, predictor_heads):
    model = ConfidenceModel(task, channels, length)
    assert model.output_dim == get_task(task).confidence.output_dim
    assert _linear_shapes(model.target) == target_heads
    assert _linear_shapes(model.predictor) == predictor_heads
    assert not any(p.requires_grad for p in model.target.parameters())
    assert model.score(np.zeros((2, length, channels))).shape == (2,)


def test_halfcheetah_is_fully_connected_and_initialisation_is_orthogonal():
    model = ConfidenceModel("halfcheetah", 17, 4)
    assert _linear_shapes(model.target) == [(68, 800), (800, 800), (800, 800), (800, 30)]
    assert _linear_shapes(model.predictor)[3:] == [(800, 400), (400, 30), (30, 30)]
    for module in model.modules():
        if isinstance(module, torch.nn.Linear | torch.nn.Conv1d):
            weight = module.weight.reshape(module.weight.shape[0], -1)
            small = weight @ weight.T if weight.shape[0] <= weight.shape[1] else weight.T @ weight
            torch.testing.assert_close(small, 2.0 * torch.eye(len(small)), atol=1e-4, rtol=0)
            assert torch.count_nonzero(module.bias) == 0


def test_short_horizons_are_stretched_to_the_convolutions_minimum():
    assert ARCHITECTURES["maze2d"].min_length == 32 and ARCHITECTURES["maze2d"].conv_length(31) < 1
    model = ConfidenceModel("maze2d-umaze", 4, 16, 32)
    assert model.stretch == 2 and model.score(np.zeros((3, 16, 4))).shape == (3,)
    with pytest.raises(ConfigError, match=r"scores decisions \[B, 16, 4\], got \(3, 12, 4\)"):
        model.score(np.zeros((3, 12, 4)))


def test_distances_and_confidence_sign():
    a, b = torch.tensor([[0.0, 0.0], [1.0, 1.0]]), torch.tensor([[3.0, 4.0], [1.0, 1.0]])
    assert rnd_distance(a, b, "sq_euclidean").tolist() == [25.0, 0.0]
    assert rnd_distance(a, b, "euclidean").tolist() == [5.0, 0.0]
    model = ConfidenceModel("maze2d-umaze", 4, 16, 32, distance="euclidean")
    assert (model.score(np.random.default_rng(0).normal(size=(5, 16, 4))) <= 0).all()
    with pytest.raises(ConfigError, match="unknown distance"):
        ConfidenceModel("maze2d-umaze", 4, 16, distance="cosine")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="unknown task 'pong'"):
        ConfidenceModel("pong", 4, 16)


# --------------------------------------------------------------------------------------------- training
def test_distance_falls_on_training_decisions_and_stays_high_out_of_distribution():
    decisions = straight_decisions(32, 16, 4)
    config = apply_overrides(
        confidence_preset("tiny"), ["train.epochs=12", "train.learning_rate=1e-3", "train.batch_size=32"]
    )
    model, history = train_confidence(decisions, config, progress=False)
    inputs = rnd_layout(decisions.states)
    rng = np.random.default_rng(1)
    shuffled = np.stack([row[rng.permutation(16)] for row in inputs])
    noised = inputs + rng.normal(0.0, 0.5, inputs.shape)
    trained = model.distance(inputs)
    assert history[-1] < 0.3 * history[0]
    assert model.distance(shuffled).mean() > 1.2 * trained.mean()
    assert (model.distance(shuffled) > trained).mean() > 0.7
    assert model.distance(noised).mean() > 10 * trained.mean()
    assert model.normalization == "standard"
    np.testing.assert_allclose(model.mean.numpy(), inputs.reshape(-1, 4).mean(0), rtol=1e-5, atol=1e-5)


def test_checkpoint_round_trip_gives_bit_identical_scores(tmp_path):
    decisions = straight_decisions(8, 16, 4)
    config = apply_overrides(confidence_preset("tiny"), ["train.epochs=1", "model.distance=euclidean"])
    model, _ = train_confidence(decisions, config, tmp_path / "run", progress=False)
    loaded = load_confidence_model(tmp_path / "run", task="maze2d-umaze", source=decisions.source)
    inputs = rnd_layout(decisions.states)
    assert np.array_equal(model.score(inputs), loaded.score(inputs))
    meta = json.loads((tmp_path / "run" / "checkpoint" / "meta.json").read_text())
    assert meta["kind"] == "confidence" and meta["task"] == "maze2d-umaze" and meta["output_dim"] == 32
    assert meta["distance"] == "euclidean" and meta["source"] == decisions.source
    assert meta["normalization"]["kind"] == "standard" and len(meta["normalization"]["mean"]) == 4
    assert meta["info"]["horizons"] == [4, 8, 12, 16] and meta["info"]["decisions"]["n"] == 32
    assert meta["config"]["train"]["epochs"] == 1 and len(meta["training"]["epoch_loss"]) == 1


def test_loader_refuses_another_task_diffuser_or_kind(tmp_path, tiny_run):
    decisions = straight_decisions(8, 16, 4)
    train_confidence(decisions, confidence_preset("tiny"), tmp_path / "run", progress=False)
    with pytest.raises(CheckpointError, match="trained for 'maze2d-umaze', not for 'maze2d-large'"):
        load_confidence_model(tmp_path / "run", task="maze2d-large")
    diffusion, meta = load_diffusion_model(tiny_run)
    with pytest.raises(CheckpointError, match="comes from another Diffuser"):
        load_confidence_model(tmp_path / "run", source=diffuser_identity(diffusion, meta))
    with pytest.raises(CheckpointError, match="is a 'diffuser' checkpoint, but a confidence model is needed"):
        load_confidence_model(tiny_run)


def test_bad_training_settings_are_refused():
    decisions = straight_decisions(8, 16, 4)
    for override, message in [
        ("data.horizon_gap=5", "gap 5 does not divide the horizon 16"),
        ("train.epochs=0", "train.epochs must be at least 1"),
        ("model.distance=cosine", "model.distance must be one of"),
        ("data.augmentation=magic", "data.augmentation must be one of"),
    ]:
        with pytest.raises(ConfigError, match=message):
            train_confidence(decisions, apply_overrides(confidence_preset("tiny"), [override]), progress=False)


# ------------------------------------------------------------------------------------------ decisions
def test_collected_decisions_connect_random_starts_to_random_targets(tiny_decisions, tiny_run):
    decisions = tiny_decisions
    assert decisions.states.shape == (128, 16, 4) and decisions.samples_per_condition == 8
    (x0, x1), (y0, y1) = get_task("maze2d-umaze").confidence.box
    assert ((decisions.starts[:, 0] >= x0) & (decisions.starts[:, 0] <= x1)).all()
    assert ((decisions.targets[:, 1] >= y0) & (decisions.targets[:, 1] <= y1)).all()
    assert (np.abs(decisions.starts[:, 2:]) <= 1).all() and (decisions.targets[:, 2:] == 0).all()
    np.testing.assert_allclose(decisions.states[:, 0], np.repeat(decisions.starts, 8, axis=0), atol=1e-5)
    np.testing.assert_allclose(decisions.states[:, -1], np.repeat(decisions.targets, 8, axis=0), atol=1e-5)
    diffusion, meta = load_diffusion_model(tiny_run)
    assert decisions.source == diffuser_identity(diffusion, meta)
    assert decisions.source["dataset_fingerprint"] == meta["dataset"]["fingerprint"]


def test_collection_is_reproducible_and_checks_its_arguments(tiny_run, tiny_decisions):
    planner = build_planner("diffuser", tiny_run, "maze2d-umaze-v1", torch.device("cpu"))
    again = collect_decisions(planner, "maze2d-umaze", 128, 8, 8, torch.Generator().manual_seed(0), progress=False)
    assert np.array_equal(again.states, tiny_decisions.states)
    for kwargs, message in [
        ({"n": 100}, r"n \(100\) must be a multiple of the decisions kept per condition \(8\)"),
        ({"task": "hopper"}, "the Diffuser plans 4-dimensional states, not hopper's 11"),
        ({"keep": 2}, "keeping the top 2 of 8 decisions by value needs a value-guided planner"),
        ({"keep": 9}, r"keep \(9\) cannot exceed samples_per_condition \(8\)"),
        ({"samples_per_condition": 0}, "samples_per_condition must be at least 1"),
    ]:
        arguments = {"task": "maze2d-umaze", "n": 128, "samples_per_condition": 8, **kwargs}
        with pytest.raises(ConfigError, match=message):
            collect_decisions(planner, progress=False, **arguments)


def test_decisions_file_round_trip_and_bad_files(tmp_path, tiny_decisions):
    path = tiny_decisions.save(tmp_path / "d.safetensors")
    loaded = DecisionSet.load(path, task="maze2d-umaze", horizon=16)
    assert np.array_equal(loaded.states, tiny_decisions.states) and loaded.source == tiny_decisions.source
    assert loaded.fingerprint() == tiny_decisions.fingerprint()
    with pytest.raises(DatasetError, match="holds decisions for 'maze2d-umaze', not for 'maze2d-large'"):
        DecisionSet.load(path, task="maze2d-large")
    with pytest.raises(DatasetError, match="decisions of horizon 16, not 32"):
        DecisionSet.load(path, horizon=32)
    with pytest.raises(DatasetError, match="decisions file not found"):
        DecisionSet.load(tmp_path / "missing.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"not a safetensors file at all")
    with pytest.raises(DatasetError, match="is not a decisions file"):
        DecisionSet.load(tmp_path / "junk.safetensors")
    _write_raw(tmp_path / "bad.safetensors", np.zeros((8, 16, 3), np.float32), tiny_decisions)
    with pytest.raises(DatasetError, match=r"states have shape \(8, 16, 3\), expected \[n, H, 4\]"):
        DecisionSet.load(tmp_path / "bad.safetensors")


def _write_raw(path, states: np.ndarray, like: DecisionSet, task: str | None = None) -> None:
    header = {**like.header(), "task": task or like.task}
    arrays = {"states": states, "starts": like.starts[:1], "targets": like.targets[:1]}
    save_file(arrays, str(path), metadata={"rediffuser": json.dumps(header)})


# --------------------------------------------------------------------------------------------------- CLI
def test_cli_collect_train_and_probe(tmp_path, tiny_run, capsys):
    out = tmp_path / "d.safetensors"
    main(
        [
            "decisions",
            "collect",
            "--checkpoint",
            str(tiny_run),
            "--n",
            "64",
            "--samples-per-condition",
            "8",
            "--out",
            str(out),
            "--no-progress",
            "--device",
            "cpu",
        ]
    )
    assert "collected 64 decisions of horizon 16 for maze2d-umaze" in capsys.readouterr().out
    main(
        [
            "train",
            "confidence",
            "--decisions",
            str(out),
            "--out",
            str(tmp_path / "conf"),
            "--preset",
            "tiny",
            "--set",
            "train.epochs=1",
            "--diffuser",
            str(tiny_run),
            "--no-progress",
            "--device",
            "cpu",
        ]
    )
    assert "trained for 1 epochs" in capsys.readouterr().out
    main(
        [
            "decisions",
            "probe",
            "--checkpoint",
            str(tiny_run),
            "--confidence",
            str(tmp_path / "conf"),
            "--episodes",
            "2",
            "--samples-per-horizon",
            "2",
            "--device",
            "cpu",
        ]
    )
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3 and "[16, 12, 8, 4]" in lines[0]


@pytest.fixture(scope="module")
def cli_models(tmp_path_factory, tiny_run, tiny_decisions):
    """A decisions file and a confidence model of the tiny Diffuser, plus another Diffuser."""
    folder = tmp_path_factory.mktemp("cli")
    tiny_decisions.save(folder / "d.safetensors")
    train_confidence(tiny_decisions, confidence_preset("tiny"), folder / "conf", progress=False)
    _write_raw(folder / "bad.safetensors", np.zeros((8, 16, 2), np.float32), tiny_decisions)
    return folder, train_tiny_umaze(folder / "other", steps=2, seed=1)


@pytest.mark.parametrize(
    "argv,message",
    [
        (["train", "confidence", "--decisions", "{bad}"], "expected [n, H, 4] plans of maze2d-umaze"),
        (["train", "confidence", "--decisions", "{d}", "--task", "maze2d-medium"], "not for 'maze2d-medium'"),
        (["train", "confidence", "--decisions", "{d}", "--diffuser", "{other}"], "comes from another Diffuser"),
        (["train", "confidence", "--decisions", "{d}", "--set", "data.horizon_gap=5"], "gap 5 does not divide"),
        (["decisions", "probe", "--checkpoint", "{other}", "--confidence", "{conf}"], "comes from another Diffuser"),
        (["decisions", "probe", "--checkpoint", "{run}", "--confidence", "{run}"], "is a 'diffuser' checkpoint"),
        (["decisions", "probe", "--checkpoint", "{run}", "--confidence", "{conf}", "--beta", "-1"], "beta"),
        (["decisions", "probe", "--checkpoint", "{run}", "--confidence", "{conf}", "--p", "1.5"], "must be in [0, 1]"),
        (
            ["decisions", "probe", "--checkpoint", "{run}", "--confidence", "{conf}", "--horizon-gap", "5"],
            "gap 5 does not divide the horizon 16",
        ),
        (["decisions", "collect", "--checkpoint", "{run}", "--n", "10", "--out", "{tmp}/x"], "multiple of"),
    ],
)
def test_cli_bad_input_is_one_line_and_exit_2(cli_models, tiny_run, tmp_path, capsys, argv, message):
    folder, other = cli_models
    paths = {
        "bad": folder / "bad.safetensors",
        "d": folder / "d.safetensors",
        "other": other,
        "conf": folder / "conf",
        "run": tiny_run,
        "tmp": tmp_path,
    }
    argv = [arg.format(**paths) for arg in argv] + ["--device", "cpu"]
    if argv[0] == "train" or argv[1] == "collect":
        argv += ["--no-progress", "--out", str(tmp_path / "out")] if "--out" not in argv else ["--no-progress"]
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_train_confidence_in_bf16_records_it_and_learns_as_fp32_does(tmp_path):
    """``train confidence --precision bf16``: the run's config says bf16 and its losses track the fp32 run's."""
    from rediffuser.cli import main

    straight_decisions(16, 16, 4).save(tmp_path / "d.safetensors")
    histories = {}
    for precision in ("fp32", "bf16"):
        out = tmp_path / precision
        main(["train", "confidence", "--decisions", str(tmp_path / "d.safetensors"), "--preset", "tiny",
              "--precision", precision, "--out", str(out), "--no-progress"])  # fmt: skip
        meta = json.loads((out / "checkpoint" / "meta.json").read_text())
        assert meta["config"]["train"]["bf16"] is (precision == "bf16")
        histories[precision] = np.asarray(meta["training"]["epoch_loss"])
    assert histories["bf16"][-1] < histories["bf16"][0]  # it learns
    np.testing.assert_allclose(histories["bf16"], histories["fp32"], rtol=0.05)
