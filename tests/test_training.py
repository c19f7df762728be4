"""Trainer, EMA, checkpoints and resume."""

from __future__ import annotations

import json
import os
import signal

import pytest
import torch

from rediffuser.config import apply_overrides
from rediffuser.errors import CheckpointError, ConfigError
from rediffuser.presets import diffuser_preset, value_preset
from rediffuser.training.checkpoint import load_checkpoint, require_compatible
from rediffuser.training.runs import load_diffusion_model, load_value_model, prepare_diffuser_run, prepare_value_run
from rediffuser.training.trainer import ExponentialMovingAverage, pick_device

from synthetic import locomotion_like, straight_paths


def _config(steps=60, **train):
    config = diffuser_preset("hopper", "tiny")
    overrides = [f"train.steps={steps}", "train.save_every=20", "train.log_every=10", "train.ema_start=10"]
    overrides += [f"train.{k}={v}" for k, v in train.items()]
    return apply_overrides(config, overrides)


def _run(tmp_path, name, config, data=None, task="hopper"):
    data = locomotion_like() if data is None else data
    return prepare_diffuser_run(data, "toy", task, config, tmp_path / name, torch.device("cpu"), progress=False)


def test_checkpoint_round_trip_gives_bit_identical_samples(tmp_path):
    run = _run(tmp_path, "a", _config())
    run.trainer.fit()
    model, meta = load_diffusion_model(tmp_path / "a")
    conditions = {0: torch.randn(3, 11, generator=torch.Generator().manual_seed(0))}
    ema = run.trainer.ema.module.eval()
    a = ema.sample(conditions, torch.Generator().manual_seed(1)).trajectories
    b = model.sample(conditions, torch.Generator().manual_seed(1)).trajectories
    assert torch.equal(a, b)
    assert meta["kind"] == "diffuser" and meta["step"] == 60
    assert meta["dataset"]["fingerprint"] == locomotion_like().fingerprint()
    assert meta["normalizer"]["kind"] == "gaussian"
    assert meta["version"] and "config" in meta
    folder = tmp_path / "a" / "checkpoint"
    assert sorted(p.name for p in folder.iterdir()) == [
        "meta.json",
        "trainer.json",
        "trainer.safetensors",
        "weights.safetensors",
    ]
    json.loads((folder / "meta.json").read_text())  # plain JSON, nothing to unpickle


def test_resume_equals_an_uninterrupted_run(tmp_path):
    full = _run(tmp_path, "full", _config(steps=60))
    full.trainer.fit()
    partial = _run(tmp_path, "resumed", _config(steps=40))
    partial.trainer.fit()  # "interrupted" at step 40 (its last checkpoint)
    resumed = _run(tmp_path, "resumed", _config(steps=60))
    assert resumed.trainer.step == 40
    resumed.trainer.fit()
    for a, b in zip(full.model.state_dict().values(), resumed.model.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    for a, b in zip(
        full.trainer.ema.module.state_dict().values(), resumed.trainer.ema.module.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b)
    steps = [json.loads(line)["step"] for line in (tmp_path / "resumed" / "metrics.jsonl").read_text().splitlines()]
    assert steps == [10, 20, 30, 40, 50, 60]


def test_resume_between_log_rows_logs_the_same_losses(tmp_path):
    """A checkpoint that falls between two log rows keeps the losses since the last row (no short average)."""
    uneven = {"save_every": 15}
    full = _run(tmp_path, "full", _config(steps=40, **uneven))
    full.trainer.fit()
    killed = _run(tmp_path, "resumed", _config(steps=40, **uneven))
    step_once = killed.trainer.train_step

    def step_until_killed():
        if killed.trainer.step == 17:  # killed two steps after the checkpoint at 15, between log rows 10 and 20
            raise KeyboardInterrupt
        return step_once()

    killed.trainer.train_step = step_until_killed
    with pytest.raises(KeyboardInterrupt):
        killed.trainer.fit()
    resumed = _run(tmp_path, "resumed", _config(steps=40, **uneven))
    assert resumed.trainer.step == 15
    resumed.trainer.fit()

    def losses(name):
        rows = [json.loads(line) for line in (tmp_path / name / "metrics.jsonl").read_text().splitlines()]
        return [(row["step"], row["loss"]) for row in rows]

    assert losses("resumed") == losses("full") and [s for s, _ in losses("full")] == [10, 20, 30, 40]


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_saves_the_step_it_came_in_and_resumes_the_same(tmp_path, signum):
    """SIGTERM (a scheduler's preemption) or Ctrl-C finishes the step, checkpoints it and stops; a second signal
    stops at once; the run resumed from that step ends as an uninterrupted one."""
    previous = signal.getsignal(signal.SIGINT)
    if previous == signal.SIG_IGN:  # a background job (nohup, &) ignores SIGINT: run as from a terminal
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        _stop_signal_case(tmp_path, signum)
    finally:
        signal.signal(signal.SIGINT, previous)


def _stop_signal_case(tmp_path, signum):
    full = _run(tmp_path, "full", _config(steps=40))
    full.trainer.fit()
    stopped = _run(tmp_path, "stopped", _config(steps=40))  # periodic checkpoints at 20 and 40 only
    stopped.trainer.hooks.append(lambda trainer, metrics: os.kill(os.getpid(), signum) if trainer.step == 10 else None)
    handlers = [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)]
    with pytest.raises(KeyboardInterrupt):
        stopped.trainer.fit()
    assert [signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)] == handlers  # given back
    resumed = _run(tmp_path, "stopped", _config(steps=40))
    assert resumed.trainer.step == 10  # the step the signal came in, not the last periodic checkpoint (none yet)
    resumed.trainer.fit()
    for a, b in zip(full.model.state_dict().values(), resumed.model.state_dict().values(), strict=True):
        assert torch.equal(a, b)

    def losses(name):
        return [json.loads(line)["loss"] for line in (tmp_path / name / "metrics.jsonl").read_text().splitlines()]

    assert losses("stopped") == losses("full")
    twice = _run(tmp_path, "twice", _config(steps=40))

    def two_signals(trainer, metrics):
        if trainer.step == 10:
            os.kill(os.getpid(), signum)
            os.kill(os.getpid(), signum)  # the second one does not wait for the step

    twice.trainer.hooks.append(two_signals)
    with pytest.raises(KeyboardInterrupt):
        twice.trainer.fit()
    assert twice.trainer.step == 10 and not (tmp_path / "twice" / "checkpoint" / "meta.json").exists()
    last = _run(tmp_path, "last", _config(steps=20))  # a signal in the last step still stops (after its checkpoint)
    last.trainer.hooks.append(lambda trainer, metrics: os.kill(os.getpid(), signum) if trainer.step == 20 else None)
    with pytest.raises(KeyboardInterrupt):
        last.trainer.fit()
    assert load_checkpoint(tmp_path / "last").meta["step"] == 20


def test_a_signal_the_process_ignores_stays_ignored_during_training():
    from rediffuser.training.trainer import StopAfterTheStep

    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as a background job's SIGINT
    try:
        with StopAfterTheStep() as stop:
            assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
            os.kill(os.getpid(), signal.SIGINT)
            assert not stop.asked
            assert signal.getsignal(signal.SIGTERM) not in (signal.SIG_DFL, signal.SIG_IGN)  # deferred
    finally:
        signal.signal(signal.SIGINT, previous)


def test_training_loss_falls_with_the_trainer(tmp_path):
    config = _config(steps=300, learning_rate=2e-3)
    run = _run(tmp_path, "loss", config, data=straight_paths(n_paths=128), task="maze2d-umaze")
    losses = [metrics["loss"] for _, metrics in run.trainer.iterate()]
    assert losses[-1] < 0.4 * losses[0]


def _gradients(model: torch.nn.Module) -> list[torch.Tensor]:
    return [p.grad.detach().clone() for p in model.parameters() if p.grad is not None]


def test_gradient_accumulation_averages_batches(tmp_path):
    """One optimizer step of accumulation 3 applies the mean gradient of the 3 batches it draws."""
    import copy

    run = _run(tmp_path, "accum", _config(steps=5, gradient_accumulation=3))
    trainer = run.trainer
    rng, generator_state = copy.deepcopy(trainer.rng), trainer.generator.get_state()
    reference = copy.deepcopy(trainer.model)
    generator = torch.Generator().manual_seed(0)
    generator.set_state(generator_state)
    total = sum(
        reference.loss(batch.trajectories, batch.conditions, generator)
        for batch in (trainer.dataset.sample(trainer.config.batch_size, rng) for _ in range(3))
    )
    (total / 3).backward()
    captured = []
    trainer.optimizer.step = lambda: captured.extend(_gradients(trainer.model))  # type: ignore[method-assign]
    trainer.train_step()
    expected = _gradients(reference)
    assert len(captured) == len(expected) > 0
    for got, want in zip(captured, expected, strict=True):
        torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-6)
    single = _run(tmp_path, "single", _config(steps=5, gradient_accumulation=1)).trainer
    single.optimizer.step = lambda: captured.extend(_gradients(single.model))  # type: ignore[method-assign]
    captured.clear()
    single.train_step()
    assert not all(torch.allclose(a, b) for a, b in zip(captured, expected, strict=True))  # one batch differs


def test_ema_copies_then_averages():
    model = torch.nn.Linear(2, 1)
    ema = ExponentialMovingAverage(model, decay=0.5)
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema.update(model, copy_only=True)
    assert torch.equal(ema.module.weight, model.weight)
    with torch.no_grad():
        model.weight.fill_(3.0)
    ema.update(model, copy_only=False)
    assert torch.allclose(ema.module.weight, torch.full_like(model.weight, 2.0))


def test_another_config_in_the_same_folder_is_refused(tmp_path):
    _run(tmp_path, "a", _config(steps=20)).trainer.fit()
    with pytest.raises(CheckpointError, match="another config"):
        _run(tmp_path, "a", apply_overrides(_config(steps=20), ["model.dim=24"]))
    with pytest.raises(CheckpointError, match="another dataset"):
        _run(tmp_path, "a", _config(steps=20), data=locomotion_like(seed=5))
    # the same data under another name (a cached file given by its path) resumes
    renamed = prepare_diffuser_run(
        locomotion_like(),
        "toy-copy.hdf5",
        "hopper",
        _config(steps=30),
        tmp_path / "a",
        torch.device("cpu"),
        progress=False,
    )
    assert renamed.trainer.step == 20


def test_checkpoint_used_with_the_wrong_dataset_is_refused(tmp_path):
    _run(tmp_path, "a", _config(steps=20)).trainer.fit()
    with pytest.raises(CheckpointError, match="trained on dataset 'toy'"):
        load_diffusion_model(tmp_path / "a", fingerprint=locomotion_like(seed=9).fingerprint())
    with pytest.raises(CheckpointError, match="'diffuser' checkpoint, but a 'value' one"):
        load_value_model(tmp_path / "a")


def test_value_model_must_pair_with_its_diffuser(tmp_path):
    _run(tmp_path, "d", _config(steps=20)).trainer.fit()
    value_config = apply_overrides(value_preset("hopper", "tiny"), ["train.steps=20"])
    other = locomotion_like(seed=3)
    with pytest.raises(CheckpointError, match="value model was trained on other data"):
        prepare_value_run(other, "other", "hopper", value_config, tmp_path / "v", "cpu", None, tmp_path / "d", False)
    run = prepare_value_run(
        locomotion_like(), "toy", "hopper", value_config, tmp_path / "v", "cpu", None, tmp_path / "d", False
    )
    run.trainer.fit()
    value, meta = load_value_model(tmp_path / "v")
    x = torch.randn(2, 8, 14)
    assert value(x, torch.zeros(2, dtype=torch.long)).shape == (2, 1)
    diffuser_meta = load_checkpoint(tmp_path / "d").meta
    require_compatible(diffuser_meta, meta)
    meta["normalizer"] = {**meta["normalizer"], "kind": "limits"}
    with pytest.raises(CheckpointError, match="another normalizer"):
        require_compatible(diffuser_meta, meta)


@pytest.mark.parametrize("damage", ["missing", "meta", "weights", "shape"])
def test_corrupt_checkpoints_give_clear_errors(tmp_path, damage):
    _run(tmp_path, "a", _config(steps=20)).trainer.fit()
    folder = tmp_path / "a" / "checkpoint"
    if damage == "missing":
        path, expected = tmp_path / "nothing", "no checkpoint"
    elif damage == "meta":
        (folder / "meta.json").write_text("{not json")
        path, expected = folder, "unreadable"
    elif damage == "weights":
        blob = (folder / "weights.safetensors").read_bytes()
        (folder / "weights.safetensors").write_bytes(blob[:100])
        path, expected = folder, "corrupt"
    else:
        meta = json.loads((folder / "meta.json").read_text())
        meta["config"]["model"]["dim"] = 8
        (folder / "meta.json").write_text(json.dumps(meta))
        path, expected = folder, "does not fit"
    with pytest.raises(CheckpointError, match=expected):
        load_diffusion_model(path)


def test_bad_train_options_are_clear_errors(tmp_path):
    with pytest.raises(ConfigError, match="batch_size must be at least 1"):
        _run(tmp_path, "a", _config(batch_size=0))
    with pytest.raises(ConfigError, match="unknown config field"):
        apply_overrides(_config(), ["train.nope=1"])
    with pytest.raises(ConfigError, match="cannot read"):
        apply_overrides(_config(), ["train.steps=many"])
    assert pick_device("cpu").type == "cpu"


def test_an_optional_field_takes_a_number_or_none_from_the_command_line():
    config = apply_overrides(_config(), ["data.max_start=8"])
    assert config.data.max_start == 8
    assert apply_overrides(config, ["data.max_start=none"]).data.max_start is None
    with pytest.raises(ConfigError, match=r"cannot read 'soon' as the value of data\.max_start"):
        apply_overrides(config, ["data.max_start=soon"])


def test_maze2d_windows_need_a_goal(tmp_path):
    config = apply_overrides(diffuser_preset("maze2d-umaze", "tiny"), ["train.steps=2"])
    with pytest.raises(ConfigError, match="goal position"):
        prepare_diffuser_run(straight_paths(), "toy", "maze2d-umaze", config, tmp_path / "m", "cpu", progress=False)


def test_bf16_autocast_training_runs_and_old_checkpoints_without_the_field_resume(tmp_path):
    runs = {flag: _run(tmp_path, f"bf16-{flag}", _config(steps=10, bf16=flag)).trainer for flag in (True, False)}
    first = {flag: trainer.train_step() for flag, trainer in runs.items()}  # same weights, batch and noise
    assert first[True] != first[False] and first[True] == pytest.approx(first[False], rel=5e-2)  # bf16 is on
    runs[True].fit()
    assert runs[True].step == 10 and torch.isfinite(torch.tensor(runs[True].logged("loss"))).all()
    folder = tmp_path / "plain" / "checkpoint"
    _run(tmp_path, "plain", _config(steps=10)).trainer.fit()
    meta = json.loads((folder / "meta.json").read_text())
    del meta["config"]["train"]["bf16"]  # as written by a version without the field
    (folder / "meta.json").write_text(json.dumps(meta))
    assert _run(tmp_path, "plain", _config(steps=20)).trainer.step == 10


def test_a_run_resumes_in_another_precision_and_records_each_switch(tmp_path):
    """bf16 is how steps are computed, not what is trained: a bf16 run goes on in fp32 (a CPU without bf16) and
    back, the meta keeps every switch, and the resumed run's steps and logs continue where they stopped."""
    _run(tmp_path, "mixed", _config(steps=10, bf16=True)).trainer.fit()
    meta_path = tmp_path / "mixed" / "checkpoint" / "meta.json"
    assert "precision_history" not in json.loads(meta_path.read_text())  # one precision: nothing to record
    resumed = _run(tmp_path, "mixed", _config(steps=20)).trainer
    assert resumed.step == 10
    resumed.fit()
    again = _run(tmp_path, "mixed", _config(steps=30, bf16=True)).trainer
    again.fit()
    meta = json.loads(meta_path.read_text())
    assert meta["step"] == 30 and meta["config"]["train"]["bf16"] is True
    assert meta["precision_history"] == [
        {"from_step": 0, "bf16": True},
        {"from_step": 10, "bf16": False},
        {"from_step": 20, "bf16": True},
    ]
    steps = [json.loads(line)["step"] for line in (tmp_path / "mixed" / "metrics.jsonl").read_text().splitlines()]
    assert steps == [10, 20, 30]


def test_hooks_see_every_log_row_and_add_metrics(tmp_path):
    seen = []

    def evaluate_during_training(trainer, metrics):
        seen.append(trainer.step)
        metrics["probe"] = float(trainer.step) / 10

    run = _run(tmp_path, "hooks", _config(steps=30))
    run.trainer.hooks.append(evaluate_during_training)
    run.trainer.fit()
    assert seen == [10, 20, 30] and run.trainer.logged("probe") == [1.0, 2.0, 3.0]


def test_sharded_batches_rebuild_the_global_batch_and_weigh_uneven_slices():
    from rediffuser.data.windows import Batch
    from rediffuser.training.trainer import shard_batch

    batch = Batch(torch.arange(6.0)[:, None, None], {0: torch.arange(6.0)[:, None]}, torch.arange(6.0)[:, None])
    parts = [shard_batch(batch, rank, 2) for rank in range(2)]
    assert torch.equal(torch.cat([p.trajectories for p, _ in parts]), batch.trajectories)
    assert torch.equal(torch.cat([p.conditions[0] for p, _ in parts]), batch.conditions[0])
    assert [p.shard for p, _ in parts] == [(0, 2), (1, 2)] and [w for _, w in parts] == [1.0, 1.0]
    uneven = [shard_batch(Batch(torch.zeros(5, 1, 1), {}), rank, 2)[1] for rank in range(2)]
    assert uneven == pytest.approx([0.8, 1.2])  # 2 and 3 rows of 5: the ranks' mean is the global mean
    assert shard_batch(batch, 0, 1) == (batch, 1.0)
    with pytest.raises(ConfigError, match="cannot be split over 8 processes"):
        shard_batch(batch, 0, 8)


def test_sharded_noise_is_the_global_batch_noise():
    from rediffuser.diffusion.gaussian import noisy_training_input

    diffusion = _run_model()
    x0 = torch.randn(8, 8, 14)
    whole = noisy_training_input(diffusion, x0, {}, torch.Generator().manual_seed(3))
    halves = [noisy_training_input(diffusion, x0[r * 4 : (r + 1) * 4], {}, torch.Generator().manual_seed(3), (r, 2))
              for r in range(2)]  # fmt: skip
    for index in range(3):  # x_t, t and eps of the two slices are the global batch's
        torch.testing.assert_close(torch.cat([h[index] for h in halves]), whole[index])


def _run_model():
    from rediffuser.config import DiffuserConfig, DiffusionConfig, ModelConfig
    from rediffuser.diffusion.factory import build_diffusion

    config = DiffuserConfig(ModelConfig(dim=8, dim_mults=(1, 2)), DiffusionConfig(8, 8))
    return build_diffusion(config, 11, 3)


def _torchrun(tmp_path, dataset, out, processes, steps, *extra):
    import os
    import subprocess
    import sys

    env = {**os.environ, "OMP_NUM_THREADS": "1", "REDIFFUSER_DIST_TIMEOUT": "60"}
    command = [
        sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(processes),
        "-m", "rediffuser", "train", "diffuser", "--dataset", str(dataset), "--preset", "tiny", "--steps",
        str(steps), "--out", str(out), "--no-progress", "--set", "train.log_every=5", "--set", "train.save_every=10",
        "--device", "cpu", *extra,
    ]  # fmt: skip
    return subprocess.run(command, capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)


def test_torchrun_two_processes_follow_one_process_and_resume_under_another_world_size(tmp_path):
    from rediffuser.data.hdf5 import save_d4rl
    from rediffuser.training.runs import load_diffusion_model

    from synthetic import locomotion_like

    dataset = save_d4rl(tmp_path / "hopper_toy-v2.hdf5", locomotion_like())
    single = _torchrun(tmp_path, dataset, tmp_path / "one", 1, 20)
    double = _torchrun(tmp_path, dataset, tmp_path / "two", 2, 20)
    assert single.returncode == 0 and double.returncode == 0, single.stderr[-2000:] + double.stderr[-2000:]
    assert double.stdout.count("trained to step 20") == 1  # rank 0 alone reports
    losses = [[json.loads(line)["loss"] for line in (tmp_path / run / "metrics.jsonl").read_text().splitlines()]
              for run in ("one", "two")]  # fmt: skip
    assert len(losses[0]) == 4 and losses[0] == pytest.approx(losses[1], rel=1e-4)  # the same global batches
    one, _ = load_diffusion_model(tmp_path / "one")
    two, _ = load_diffusion_model(tmp_path / "two")  # a data-parallel checkpoint loads in one process
    for a, b in zip(one.state_dict().values(), two.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-5)
    resumed = _torchrun(tmp_path, dataset, tmp_path / "two", 1, 30)  # the 2-process run, finished by 1 process
    straight = _torchrun(tmp_path, dataset, tmp_path / "one", 2, 30)  # and the other way round
    assert resumed.returncode == 0 and straight.returncode == 0, resumed.stderr[-2000:] + straight.stderr[-2000:]
    tail = [[json.loads(line)["loss"] for line in (tmp_path / run / "metrics.jsonl").read_text().splitlines()][-2:]
            for run in ("one", "two")]  # fmt: skip
    assert tail[0] == pytest.approx(tail[1], rel=1e-3)
    odd = _torchrun(tmp_path, dataset, tmp_path / "odd", 2, 5, "--set", "train.batch_size=5")
    assert odd.returncode != 0 and "must be divisible by the 2 processes" in odd.stderr


def test_commands_other_than_train_eval_and_experiment_refuse_torchrun(monkeypatch, capsys):
    from rediffuser.cli import main

    monkeypatch.setenv("WORLD_SIZE", "2")
    with pytest.raises(SystemExit) as info:
        main(["decisions", "collect", "--checkpoint", "x", "--out", "d.safetensors"])
    assert info.value.code == 2 and "launch it without torchrun" in capsys.readouterr().err


def copy_rng(rng):
    import copy

    return copy.deepcopy(rng)


def test_checkpoint_keys_do_not_depend_on_a_data_parallel_wrapper(tmp_path):
    plain = _run(tmp_path, "plain", _config(steps=10))
    plain.trainer.fit()
    wrapped = _run(tmp_path, "wrapped", _config(steps=10))
    wrapped.trainer.model = torch.nn.DataParallel(wrapped.trainer.model)
    wrapped.trainer.fit()
    keys = set(load_checkpoint(tmp_path / "plain").weights)
    assert keys == set(load_checkpoint(tmp_path / "wrapped").weights) and not any("module." in k for k in keys)
    for key, value in load_checkpoint(tmp_path / "plain").weights.items():  # same seed, same weights
        torch.testing.assert_close(value, load_checkpoint(tmp_path / "wrapped").weights[key])


def test_a_run_made_before_a_field_existed_matches_only_that_fields_former_behaviour():
    from rediffuser.training.trainer import same_run_setting

    stored = {"train": {"steps": 10, "learning_rate": 2e-4}, "diffusion": {"n_timesteps": 64}}
    current = {"train": {"steps": 20, "learning_rate": 2e-4, "compile": False}, "diffusion": {"n_timesteps": 64}}
    assert same_run_setting(stored, current)  # more steps, an added field left off
    assert same_run_setting(stored, {**current, "diffusion": {"n_timesteps": 64, "loss": "l2"}})  # the old loss
    assert not same_run_setting(stored, {**current, "diffusion": {"n_timesteps": 64, "loss": "l1"}})
    assert not same_run_setting(stored, {**current, "train": {"learning_rate": 2e-4, "ema_every": 5}})
    # how the steps are computed may change on resume (a bf16 run going on where bf16 is emulated)
    assert same_run_setting(stored, {**current, "train": {"learning_rate": 2e-4, "compile": True, "bf16": True}})
    assert not same_run_setting(stored, {**current, "train": {"learning_rate": 1e-4}})
    every_episode = {**current, "data": {"min_episode_length": 1}}  # the windows of every episode, as before
    assert same_run_setting({**stored, "data": {}}, every_episode)
    assert not same_run_setting({**stored, "data": {}}, {**current, "data": {"min_episode_length": 32}})


def test_warm_start_begins_from_the_sources_ema_and_refuses_other_models(tmp_path):
    source = _run(tmp_path, "source", _config(steps=40))
    source.trainer.fit()
    exported = tmp_path / "planning-copy"
    from rediffuser.training.checkpoint import export_checkpoint

    export_checkpoint(tmp_path / "source", exported)
    warm = _run(tmp_path, "warm", _config(steps=20))
    assert warm.trainer.warm_start(exported)
    for a, b in zip(warm.model.state_dict().values(), source.trainer.ema.module.state_dict().values(), strict=True):
        assert torch.equal(a, b)  # the model and its EMA both start at the source's EMA weights
    fresh = _run(tmp_path, "fresh", _config(steps=20))
    warm_loss, fresh_loss = warm.trainer.fit()["loss"], fresh.trainer.fit()["loss"]
    assert warm_loss < fresh_loss  # 40 steps ahead
    meta = load_checkpoint(tmp_path / "warm").meta
    assert meta["initialized_from"]["total_steps"] == 40 and meta["step"] == 20
    again = _run(tmp_path, "again", _config(steps=20))
    assert again.trainer.warm_start(tmp_path / "warm")  # a chain of warm starts adds up
    assert again.trainer.meta["initialized_from"]["total_steps"] == 60
    resumed = _run(tmp_path, "warm", _config(steps=30))
    assert not resumed.trainer.warm_start(exported) and resumed.trainer.step == 20  # a resume keeps its own state
    resumed.trainer.fit()
    meta = load_checkpoint(tmp_path / "warm").meta
    assert meta["step"] == 30 and meta["initialized_from"]["total_steps"] == 40  # the provenance survives a resume
    meta_path = exported / "meta.json"  # a copy made before the diffusion config gained its `loss` field
    meta = json.loads(meta_path.read_text())
    del meta["config"]["diffusion"]["loss"]
    meta_path.write_text(json.dumps(meta))
    older = _run(tmp_path, "from-older", _config(steps=20))
    assert older.trainer.warm_start(exported)  # the added field's default is the former behaviour
    wider = _run(tmp_path, "wider", apply_overrides(_config(steps=20), ["model.dim=24"]))
    with pytest.raises(CheckpointError, match="another model configuration"):
        wider.trainer.warm_start(exported)
    # which steps are trained on may change (fine-tuning at step 0); what the model computes may not
    clean = _run(tmp_path, "clean", apply_overrides(_config(steps=20), ["diffusion.clean_step_fraction=0.5"]))
    assert clean.trainer.warm_start(exported)
    velocity = _run(tmp_path, "velocity", apply_overrides(_config(steps=20), ["diffusion.predict_velocity=true"]))
    with pytest.raises(CheckpointError, match="another diffusion configuration"):
        velocity.trainer.warm_start(exported)
    other_data = _run(tmp_path, "other", _config(steps=20), data=locomotion_like(seed=5))
    with pytest.raises(CheckpointError, match="other data"):
        other_data.trainer.warm_start(exported)
    value = prepare_value_run(
        locomotion_like(), "toy", "hopper", apply_overrides(value_preset("hopper", "tiny"), ["train.steps=2"]),
        tmp_path / "value", torch.device("cpu"), progress=False,
    )  # fmt: skip
    with pytest.raises(CheckpointError, match="holds a diffuser model"):
        value.trainer.warm_start(exported)
