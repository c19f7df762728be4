"""Locomotion datasets rolled out from behaviour actors: layout, flags, determinism, caching and the CLI."""

from __future__ import annotations

import numpy as np
import pytest

from rediffuser._fresh_interpreter import call_in_fresh_interpreter
from rediffuser.behaviour.actor import TanhGaussianActor, save_actor
from rediffuser.cli import main
from rediffuser.data import registry
from rediffuser.data.hdf5 import load_d4rl, save_d4rl
from rediffuser.data.locomotion_generator import (
    ROLLOUT_BLAS_CORE,
    ROLLOUT_BLAS_THREADS,
    concatenate_medium_expert,
    generate_policy_dataset,
    rollout_episodes,
    tanh_gaussian_log_prob,
    with_rollout_numerics,
)
from rediffuser.envs.locomotion import locomotion_spec
from rediffuser.errors import ConfigError, DatasetError
from rediffuser.hardware import cpu_flags, numpy_blas_core, numpy_blas_threads, numpy_blas_threads_set

from synthetic import locomotion_like


def constant_actor(env: str, log_std: float = -1.0, seed: int = 0) -> TanhGaussianActor:
    """A small random actor for ``env`` (its sizes), with a fixed exploration scale."""
    spec = locomotion_spec(env)
    rng = np.random.default_rng(seed)

    def layer(n_in, n_out, scale=0.1):
        return (scale * rng.normal(size=(n_in, n_out))).astype(np.float32), np.zeros(n_out, np.float32)

    weight, _ = layer(8, spec.action_dim)
    return TanhGaussianActor(
        [layer(spec.observation_dim, 8)],
        layer(8, spec.action_dim),
        (weight * 0, np.full(spec.action_dim, log_std, np.float32)),
        {"env": env, "step": 0},
    )


@pytest.fixture(scope="module")
def hopper_data():
    return generate_policy_dataset(constant_actor("hopper"), "hopper", "hopper-medium-v2", 1500, seed=3, progress=False)


def test_layout_dtypes_and_flags(hopper_data):
    data, stats = hopper_data
    assert len(data) == 1500 and data.observations.shape == (1500, 11) and data.actions.shape == (1500, 3)
    assert data.observations.dtype == np.float32 and data.terminals.dtype == bool
    assert data.infos["qpos"].shape == (1500, 6) and data.infos["qvel"].shape == (1500, 6)
    assert data.infos["action_log_probs"].shape == (1500,)
    ends = np.flatnonzero(data.terminals | data.timeouts)
    assert stats["episodes"] == len(ends) > 3 and data.terminals.sum() == len(ends)  # a weak hopper falls
    assert ends[-1] < 1499  # the trailing partial episode has neither flag
    assert data.attrs["env_id"] == "Hopper-v4" and data.attrs["complete"]
    assert np.all(np.abs(data.actions) <= 1)


def test_transitions_chain_within_episodes_and_match_the_simulator(hopper_data):
    data, _ = hopper_data
    ends = set(np.flatnonzero(data.terminals | data.timeouts).tolist())
    inside = np.array([t for t in range(len(data) - 1) if t not in ends])
    np.testing.assert_array_equal(data.next_observations[inside], data.observations[inside + 1])
    np.testing.assert_allclose(data.observations[:, :5], data.infos["qpos"][:, 1:], atol=1e-6)  # x is left out
    np.testing.assert_allclose(data.observations[:, 5:], np.clip(data.infos["qvel"], -10, 10), atol=1e-5)
    starts = np.array([0] + [t + 1 for t in sorted(ends)])
    assert np.all(np.abs(data.infos["qpos"][starts, 0]) < 0.01)  # every episode starts at a reset


def test_rollouts_are_deterministic_for_a_seed():
    actor = constant_actor("halfcheetah")
    first = generate_policy_dataset(actor, "halfcheetah", "x", 2100, seed=1, progress=False)[0]
    again = generate_policy_dataset(actor, "halfcheetah", "x", 2100, seed=1, progress=False)[0]
    other = generate_policy_dataset(actor, "halfcheetah", "x", 2100, seed=2, progress=False)[0]
    assert first.fingerprint() == again.fingerprint() != other.fingerprint()
    assert first.timeouts.sum() == 2 and first.terminals.sum() == 0  # halfcheetah never falls: cut at 1000


PINNABLE = numpy_blas_core() is not None and {"avx2", "fma"} <= cpu_flags()


@pytest.mark.skipif(not PINNABLE, reason="needs NumPy's OpenBLAS on an x86 CPU with AVX2 and FMA")
def test_rollouts_make_the_shipped_datasets_file_on_every_x86_cpu(tmp_path):
    """The first 400 steps of hopper-medium-v2 from the shipped actor: the fingerprint of the shipped models' data,
    whichever kernels and threads OpenBLAS chose here. Without the pin, an AVX-512 CPU's SkylakeX kernels, or two
    OpenBLAS threads, round the actor's products differently and the episodes (and the fingerprint) diverge."""
    assert with_rollout_numerics(numpy_blas_core) == ROLLOUT_BLAS_CORE  # in a child if not already so here
    assert with_rollout_numerics(numpy_blas_threads) == ROLLOUT_BLAS_THREADS == 1
    threaded = call_in_fresh_interpreter(with_rollout_numerics, (numpy_blas_threads,), env={"OMP_NUM_THREADS": "2"})
    assert threaded == 1  # a process with two BLAS threads rolls out with one
    path = tmp_path / "hopper.hdf5"
    registry.write_locomotion(path, registry.recipe("hopper-medium-v2"), size=400, progress=False)
    data = load_d4rl(path)
    assert data.attrs["rollout_blas_core"] == ROLLOUT_BLAS_CORE
    assert data.fingerprint() == "b05f92ba5572cedb", "the rollout no longer reproduces the shipped datasets"


def test_blas_threads_are_set_for_a_block_and_restored():
    before = numpy_blas_threads()
    with numpy_blas_threads_set(1) as done:
        assert done == (before is not None) and numpy_blas_threads() == (1 if done else before)
    assert numpy_blas_threads() == before


def test_a_call_in_a_fresh_interpreter_returns_its_value_or_raises_its_error():
    assert call_in_fresh_interpreter(divmod, (7, 2)) == (3, 1)
    with pytest.raises(ValueError, match="invalid literal"):
        call_in_fresh_interpreter(int, ("seven",))


def test_log_probs_are_the_tanh_gaussian_density():
    actor = constant_actor("hopper", log_std=-0.5)
    observations = np.random.default_rng(0).normal(size=(4, 11)).astype(np.float32)
    noise = np.random.default_rng(1).normal(size=(4, 3)).astype(np.float32)
    mean, std = actor.distribution(observations)
    pre = mean + std * noise
    expected = (-0.5 * noise**2 - np.log(std * np.sqrt(2 * np.pi)) - np.log(1 - np.tanh(pre) ** 2)).sum(-1)
    np.testing.assert_allclose(tanh_gaussian_log_prob(actor, observations, noise), expected, rtol=1e-4)


def test_medium_expert_cuts_medium_at_its_last_episode_end():
    medium, _ = generate_policy_dataset(constant_actor("hopper"), "hopper", "m", 700, seed=0, progress=False)
    expert, _ = generate_policy_dataset(constant_actor("hopper", seed=5), "hopper", "e", 600, seed=0, progress=False)
    joined = concatenate_medium_expert(medium, expert, "hopper-medium-expert-v2", cap=1000)
    cut = int(np.flatnonzero(medium.terminals | medium.timeouts)[-1]) + 1
    assert len(joined) == min(cut + 600, 1000) and joined.attrs["medium_rows"] == cut
    np.testing.assert_array_equal(joined.observations[cut : cut + 5], expert.observations[:5])


def test_an_actor_of_another_environment_is_refused():
    with pytest.raises(ConfigError, match="use an actor trained on walker2d"):
        rollout_episodes(constant_actor("hopper"), "walker2d", 100, 0, progress=False)


@pytest.fixture
def shipped(tmp_path, monkeypatch):
    """A tiny hopper recipe whose 'shipped' actors live in tmp_path."""
    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path / "cache"))
    for level, size in (("medium", 800), ("expert", 600), ("medium-expert", 2000)):
        name = f"hopper-{level}-v2"
        monkeypatch.setitem(
            registry.KNOWN_DATASETS, name, registry.DatasetRecipe(name, size, 0, "locomotion", "hopper", level)
        )
    actors = {lvl: save_actor(constant_actor("hopper", seed=i), tmp_path / f"{lvl}.sft") for i, lvl in enumerate(
        ("medium", "expert"))}  # fmt: skip
    import rediffuser.assets

    monkeypatch.setattr(rediffuser.assets, "shipped_actor", lambda env, level: actors[level])
    return tmp_path


def test_named_locomotion_datasets_are_generated_once_cached_and_checked(shipped, capsys):
    path = registry.resolve_dataset("hopper-medium-v2", progress=False)
    assert path.name == "hopper-medium-v2.hdf5" and len(load_d4rl(path)) == 800
    assert registry.resolve_dataset("hopper_medium", progress=False) == path  # D4RL's spelling, reused
    joined = load_d4rl(registry.resolve_dataset("hopper-medium-expert-v2", progress=False))
    assert len(joined) < 800 + 600 and joined.attrs["medium_rows"] < 800
    reference = load_d4rl(path).fingerprint()
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one byte flipped, same size
    path.write_bytes(bytes(data))
    capsys.readouterr()
    assert registry.resolve_dataset("hopper-medium-v2", progress=False) == path
    err = capsys.readouterr().err
    assert "unusable" in err and "regenerating" in err
    assert load_d4rl(path).fingerprint() == reference  # rebuilt deterministically


def test_cli_generate_with_a_user_actor(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path / "cache"))
    actor = save_actor(constant_actor("walker2d"), tmp_path / "actor.safetensors")
    out = tmp_path / "w.hdf5"
    main(["data", "generate", "walker2d-medium-v2", "--actor", str(actor), "--size", "300", "--out", str(out),
          "--no-progress"])  # fmt: skip
    assert "episodes" in capsys.readouterr().out
    data = load_d4rl(out)
    assert data.observation_dim == 17 and len(data) == 300
    assert (tmp_path / "w.hdf5.sha256").is_file()
    save_d4rl(tmp_path / "copy.hdf5", data)  # the written file round-trips through the D4RL loader
    monkeypatch.setattr("rediffuser.assets.assets_root", lambda: tmp_path / "no-assets")  # a version shipping none
    with pytest.raises(SystemExit) as done:
        main(["data", "generate", "halfcheetah-expert-v2", "--no-progress"])
    assert done.value.code == 2
    assert "ships no expert behaviour actor for halfcheetah" in capsys.readouterr().err


def d4rl_like_file(path, n=1200, partial=37):
    """A file shaped like D4RL's medium-replay: float64 arrays, (N, 1) rewards, a trailing partial episode."""
    import h5py

    rng = np.random.default_rng(0)
    terminals = np.zeros(n, bool)
    terminals[[299, 799]] = True
    timeouts = np.zeros(n, bool)
    timeouts[n - partial - 1] = True
    with h5py.File(path, "w") as handle:
        handle["observations"] = rng.normal(size=(n, 11))
        handle["next_observations"] = rng.normal(size=(n, 11))
        handle["actions"] = rng.uniform(-1, 1, (n, 3))
        handle["rewards"] = rng.normal(size=(n, 1))
        handle["terminals"], handle["timeouts"] = terminals, timeouts
        handle["infos/qpos"], handle["infos/qvel"] = rng.normal(size=(n, 6)), rng.normal(size=(n, 6))
        handle["metadata/algorithm"] = "SAC"
    return path


def test_users_d4rl_files_load_by_name_and_by_path(tmp_path, monkeypatch):
    from rediffuser.data.episodes import episode_bounds

    folder = tmp_path / "d4rl"
    folder.mkdir()
    monkeypatch.setenv("D4RL_DATASET_DIR", str(folder))
    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path / "cache"))
    path = d4rl_like_file(folder / "hopper_medium_replay-v2.hdf5")
    assert registry.resolve_dataset("hopper-medium-replay-v2", progress=False) == path
    data = load_d4rl(registry.resolve_dataset("hopper_medium_replay-v2", progress=False))
    assert data.observations.dtype == np.float32 and data.rewards.shape == (1200,)
    bounds = episode_bounds(data.terminals, data.timeouts)
    assert bounds[-1, 1] == 1200 - 37  # the trailing partial episode is not an episode
    assert not (tmp_path / "cache").exists()  # nothing generated


def test_a_d4rl_file_with_the_known_size_and_another_checksum_is_reported(tmp_path, monkeypatch, capsys):
    folder = tmp_path / "d4rl"
    folder.mkdir()
    monkeypatch.setenv("D4RL_DATASET_DIR", str(folder))
    path = d4rl_like_file(folder / "hopper_medium-v2.hdf5")
    monkeypatch.setitem(registry.D4RL_FILES, "hopper-medium-v2", (path.name, path.stat().st_size, "0" * 64))
    with pytest.raises(registry.DatasetError, match="SHA-256"):
        registry.resolve_dataset("hopper-medium-v2", progress=False)
    assert registry.resolve_dataset(path, progress=False) == path  # by path: used, with a warning
    assert "warning" in capsys.readouterr().err


def test_behaviour_cloning_trains_resumes_and_evaluates(tmp_path, hopper_data, capsys):
    from rediffuser.baselines.bc import load_bc_policy

    data, _ = hopper_data
    dataset = save_d4rl(tmp_path / "hopper-toy.hdf5", data)
    args = ["train", "bc", "--dataset", str(dataset), "--task", "hopper", "--preset", "tiny", "--out",
            str(tmp_path / "bc"), "--no-progress"]  # fmt: skip
    main([*args, "--steps", "30"])
    main([*args, "--steps", "60"])  # resumes from step 30
    rows = [line for line in (tmp_path / "bc" / "metrics.jsonl").read_text().splitlines()]
    losses = [float(__import__("json").loads(row)["loss"]) for row in rows]
    assert len(losses) == 6 and losses[-1] < losses[0]
    policy, meta = load_bc_policy(tmp_path / "bc")
    actions = policy.act(data.observations[:5])
    assert actions.shape == (5, 3) and np.all(np.abs(actions) < 1) and meta["kind"] == "bc"
    out = tmp_path / "bc.json"
    main(["eval", "--checkpoint", str(tmp_path / "bc"), "--planner", "bc", "--env", "hopper", "--episodes", "2",
          "--seeds", "0", "1", "--out", str(out), "--no-progress"])  # fmt: skip
    result = __import__("json").loads(out.read_text())
    assert result["env"] == "Hopper-v4" and result["overall"]["episodes"] == 4
    assert len(result["per_seed"][1]["raw_returns"]) == 2
    with pytest.raises(SystemExit) as done:
        main(["eval", "--checkpoint", str(tmp_path / "bc"), "--planner", "bc", "--env", "walker2d", "--out",
              str(tmp_path / "w.json"), "--no-progress"])  # fmt: skip
    assert done.value.code == 2 and "walker2d needs 17" in capsys.readouterr().err


def test_medium_replay_rolls_out_the_run_snapshots_in_one_stream():
    from rediffuser.data.locomotion_generator import generate_replay_dataset

    snapshots = []
    for k, step in enumerate((200, 400, 600)):
        actor = constant_actor("hopper", seed=k)
        actor.metadata["step"] = step
        snapshots.append(actor)
    data, stats = generate_replay_dataset(snapshots[::-1], "hopper", "hopper-medium-replay-v2", 200, 900, seed=0,
                                          progress=False)  # fmt: skip
    assert len(data) == 900 and data.attrs["snapshot_steps"] == "[200, 400, 600]"
    log_probs = data.infos["action_log_probs"]
    assert np.allclose(log_probs[:200], -3 * np.log(2.0))  # uniform warm-up actions
    assert not np.allclose(log_probs[200:], -3 * np.log(2.0))
    ends = np.flatnonzero(data.terminals | data.timeouts)
    assert stats["episodes"] == len(ends) and ends[-1] < 899
    again, _ = generate_replay_dataset(snapshots, "hopper", "x", 200, 900, seed=0, progress=False)
    assert again.fingerprint() == data.fingerprint()
    with pytest.raises(ConfigError, match="warm-up"):
        generate_replay_dataset(snapshots, "hopper", "x", 100, 900, progress=False)


@pytest.mark.parametrize(
    ("env", "env_id", "step", "sizes"),
    [("hopper", "Hopper-v4", 260_000, (11, 3)), ("walker2d", "Walker2d-v4", 360_000, (17, 6))],
)
def test_shipped_actors_load_and_match_their_manifest(env, env_id, step, sizes):
    from rediffuser.assets import shipped_actor, shipped_replay
    from rediffuser.behaviour.actor import load_actor

    medium = load_actor(shipped_actor(env, "medium"))
    assert medium.metadata["env_id"] == env_id and medium.metadata["step"] == step
    assert (medium.observation_dim, medium.action_dim) == sizes
    paths, manifest = shipped_replay(env)
    assert manifest["env"] == env
    steps = [load_actor(path).metadata["step"] for path in paths]
    assert steps[0] == manifest["random_steps"] and steps == sorted(steps) and steps[-1] < manifest["until_step"]
    assert manifest["until_step"] == medium.metadata["step"]
    if env != "hopper":
        return  # only hopper ships an expert so far
    expert = load_actor(shipped_actor("hopper", "expert"))
    assert expert.metadata["step"] > medium.metadata["step"] and expert.metadata["env_id"] == "Hopper-v4"


def test_minari_export_and_load_round_trip(tmp_path, monkeypatch):
    """Our D4RL-layout data -> Minari's format -> back: the complete episodes, their flags and observations."""
    pytest.importorskip("minari")
    from rediffuser.cli._common import open_dataset
    from rediffuser.data.minari_io import export_minari, load_minari

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    data = locomotion_like(n_episodes=6, max_length=20)
    complete = int(np.flatnonzero(data.terminals | data.timeouts)[-1]) + 1  # the trailing partial episode is left out
    export_minari(data, "rediffuser/hopper/tiny-v0", "Hopper-v4")
    loaded = load_minari("rediffuser/hopper/tiny-v0")
    assert len(loaded) == complete
    np.testing.assert_allclose(loaded.observations, data.observations[:complete])
    np.testing.assert_allclose(loaded.actions, data.actions[:complete], atol=1e-6)
    np.testing.assert_allclose(loaded.rewards, data.rewards[:complete], rtol=1e-6)
    np.testing.assert_array_equal(loaded.terminals, data.terminals[:complete])
    np.testing.assert_array_equal(loaded.timeouts, data.timeouts[:complete])
    by_name, name = open_dataset("minari:rediffuser/hopper/tiny-v0")
    assert name == "minari:rediffuser/hopper/tiny-v0" and len(by_name) == complete
    with pytest.raises(ConfigError, match="exists already"):
        export_minari(data, "rediffuser/hopper/tiny-v0", "Hopper-v4")
    with pytest.raises(DatasetError, match="is not on this machine"):
        load_minari("rediffuser/hopper/missing-v0")


def test_known_mujoco_model_notices_are_dropped_and_others_pass_through(capfd):
    import mujoco

    from rediffuser.envs.locomotion import known_model_notices_dropped, make_locomotion_env

    make_locomotion_env("halfcheetah").close()  # Gymnasium's half_cheetah.xml sets the deprecated settotalmass
    assert "settotalmass" not in "".join(capfd.readouterr())
    received = []
    mujoco.set_mju_user_warning(received.append)
    try:
        with known_model_notices_dropped():
            handler = mujoco.get_mju_user_warning()
            handler("compiler attribute 'settotalmass' is deprecated and will be removed")
            handler("a notice of another kind")
        assert mujoco.get_mju_user_warning() == received.append  # the earlier handler is back
    finally:
        mujoco.set_mju_user_warning(None)
    assert received == ["a notice of another kind"]
