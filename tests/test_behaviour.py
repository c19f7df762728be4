"""Behaviour policies: the exported actor, the locomotion scores, and a tiny SAC run that resumes exactly."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from rediffuser.behaviour.actor import TanhGaussianActor, load_actor, save_actor
from rediffuser.envs.locomotion import LOCOMOTION_ENVS, locomotion_spec, make_locomotion_env, normalized_score
from rediffuser.errors import CheckpointError, ConfigError


def random_actor(obs: int = 11, act: int = 3, width: int = 8, seed: int = 0) -> TanhGaussianActor:
    rng = np.random.default_rng(seed)

    def layer(n_in: int, n_out: int) -> tuple[np.ndarray, np.ndarray]:
        weight = 0.3 * rng.normal(size=(n_in, n_out))
        return weight.astype(np.float32), (0.1 * rng.normal(size=n_out)).astype(np.float32)

    hidden = [layer(obs, width), layer(width, width)]
    return TanhGaussianActor(hidden, layer(width, act), layer(width, act), {"env": "hopper"})


def test_actor_round_trip_and_sampling(tmp_path):
    actor = random_actor()
    path = save_actor(actor, tmp_path / "actor.safetensors")
    loaded = load_actor(path)
    observations = np.random.default_rng(1).normal(size=(5, 11)).astype(np.float32)
    assert np.array_equal(actor.mode(observations), loaded.mode(observations))
    assert loaded.metadata == {"env": "hopper"}
    first = loaded.sample(observations, np.random.default_rng(7))
    second = loaded.sample(observations, np.random.default_rng(7))
    assert first.shape == (5, 3) and np.array_equal(first, second)
    assert np.all(np.abs(first) <= 1) and not np.array_equal(first, loaded.mode(observations))
    with pytest.raises(ValueError, match=r"\[N, 11\]"):
        loaded.mode(observations[:, :4])


def test_actor_std_is_clipped_like_sac():
    actor = random_actor()
    actor.log_std_head = (actor.log_std_head[0] * 0, np.full(3, 50.0, dtype=np.float32))
    _, std = actor.distribution(np.zeros((1, 11)))
    assert np.allclose(std, np.exp(2.0))


@pytest.mark.parametrize("damage", ["missing", "garbage", "nan", "no-head"])
def test_bad_actor_files_are_one_line_errors(tmp_path, damage):
    path = tmp_path / "actor.safetensors"
    if damage == "garbage":
        path.write_bytes(b"\x00" * 64)
    elif damage == "nan":
        actor = random_actor()
        actor.hidden[0][0][0, 0] = np.nan
        save_actor(actor, path)
    elif damage == "no-head":
        from safetensors.numpy import save_file

        save_file({k: v for k, v in random_actor().tensors().items() if not k.startswith("mean")}, str(path))
    with pytest.raises(CheckpointError) as error:
        load_actor(path)
    assert "\n" not in str(error.value) and str(path) in str(error.value)


def test_normalized_score_anchors_and_names():
    for name, spec in LOCOMOTION_ENVS.items():
        assert normalized_score(name, spec.random_score) == pytest.approx(0.0)
        assert normalized_score(name, spec.expert_score) == pytest.approx(100.0)
    assert locomotion_spec("hopper-medium-replay-v2").env_id == "Hopper-v4"
    assert locomotion_spec("Walker2d-v4").observation_dim == 17
    with pytest.raises(ConfigError, match="hopper, walker2d, halfcheetah"):
        locomotion_spec("ant")


@pytest.mark.parametrize("name", list(LOCOMOTION_ENVS))
def test_locomotion_envs_have_d4rl_sizes_and_time_limit(name):
    env = make_locomotion_env(name)
    spec = locomotion_spec(name)
    observation, _ = env.reset(seed=0)
    assert observation.shape == (spec.observation_dim,) and env.action_space.shape == (spec.action_dim,)
    assert env.spec.max_episode_steps == 1000


def tiny_config(steps: int):
    from rediffuser.behaviour.sac import BehaviourConfig

    return BehaviourConfig(
        env="hopper",
        steps=steps,
        seed=3,
        snapshot_every=32,
        eval_episodes=1,
        learning_starts=16,
        batch_size=16,
        hidden=16,
        updates_every=8,
    )


def test_tiny_behaviour_run_resumes_to_identical_weights(tmp_path):
    from rediffuser.behaviour.sac import BehaviourRun, read_curve

    straight = BehaviourRun(tiny_config(96), tmp_path / "straight")
    straight.train()
    interrupted = BehaviourRun(tiny_config(32), tmp_path / "split")
    interrupted.train()
    assert interrupted.completed_step() == 32
    resumed = BehaviourRun(tiny_config(96), tmp_path / "split")
    rows = resumed.train()
    assert [row["step"] for row in rows] == [64, 96]
    first = load_actor(straight.snapshot_path(96)).tensors()
    second = load_actor(resumed.snapshot_path(96)).tensors()
    assert all(np.array_equal(first[key], second[key]) for key in first)
    assert not np.array_equal(first["mean.weight"], load_actor(straight.snapshot_path(32)).tensors()["mean.weight"])
    curve = read_curve(tmp_path / "split" / "curve.jsonl")
    assert [row["step"] for row in curve] == [32, 64, 96]
    straight_curve = read_curve(tmp_path / "straight" / "curve.jsonl")
    assert [row["returns"] for row in curve] == [row["returns"] for row in straight_curve]
    meta = load_actor(resumed.snapshot_path(96)).metadata
    assert meta["env_id"] == "Hopper-v4" and meta["step"] == 96 and meta["seed"] == 3
    assert {"sbx-rl", "jax", "mujoco", "gymnasium"} <= set(meta["versions"])
    assert "return_mean" in meta["evaluation"]


def test_behaviour_run_refuses_other_settings_and_foreign_folders(tmp_path):
    from rediffuser.behaviour.sac import BehaviourRun

    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({**tiny_config(32).__dict__, "seed": 99}))
    with pytest.raises(ConfigError, match="other settings"):
        BehaviourRun(tiny_config(32), run).check_config()
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("keep me")
    with pytest.raises(ConfigError, match="not a behaviour run"):
        BehaviourRun(tiny_config(32), foreign).check_config()
    assert (foreign / "notes.txt").read_text() == "keep me"
    with pytest.raises(ConfigError, match="multiple of updates_every"):
        BehaviourRun(tiny_config(30).__class__(snapshot_every=30), tmp_path / "x")


def test_packed_run_resumes_elsewhere_on_a_rebuilt_buffer(tmp_path):
    from rediffuser.behaviour.sac import BehaviourRun, build_learner, pack_run, read_curve
    from rediffuser.data.locomotion_generator import generate_replay_dataset

    BehaviourRun(tiny_config(64), tmp_path / "run").train()
    summary = pack_run(tmp_path / "run", tmp_path / "pack", every=32)
    assert summary["step"] == 64 and summary["snapshots"] == [32, 64]
    packed = sorted(path.name for path in (tmp_path / "pack" / "snapshots").iterdir())
    assert packed == ["actor-step0000032.safetensors", "actor-step0000064.safetensors"]
    assert not (tmp_path / "pack" / "replay").exists()  # the buffer does not travel
    with pytest.raises(CheckpointError, match="--rebuild-replay"):
        BehaviourRun(tiny_config(96), tmp_path / "pack").train()
    rows = BehaviourRun(tiny_config(96), tmp_path / "pack").train(rebuild_replay=generate_replay_dataset)
    assert [row["step"] for row in rows] == [96]
    assert [row["step"] for row in read_curve(tmp_path / "pack" / "curve.jsonl")] == [32, 64, 96]
    rebuilds = json.loads((tmp_path / "pack" / "replay_rebuilds.json").read_text())
    assert rebuilds[0]["step"] == 64 and rebuilds[0]["snapshots"] == [32] and rebuilds[0]["transitions"] == 64
    learner = build_learner(tiny_config(96))  # the rebuilt chunks make later resumes exact again
    from rediffuser.behaviour.sac import _restore_replay

    _restore_replay(learner, tmp_path / "pack" / "replay", 96)
    assert learner.replay_buffer.full and (np.abs(learner.replay_buffer.observations[:96]).sum(axis=-1) > 0).all()
    with pytest.raises(ConfigError, match="multiple of snapshot_every"):
        pack_run(tmp_path / "run", tmp_path / "pack2", every=20)
    with pytest.raises(CheckpointError, match="snapshot at step 32"):
        (tmp_path / "pack" / "snapshots" / "actor-step0000032.safetensors").unlink()
        shutil.rmtree(tmp_path / "pack" / "replay")
        BehaviourRun(tiny_config(128), tmp_path / "pack").train(rebuild_replay=generate_replay_dataset)
