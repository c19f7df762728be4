"""KUKA stacking: the scene's state and controller, the reward rule, the IK expert, the generator and its cache,
``ends`` windows and the L1 loss, the Gymnasium id and the evaluation batch (pybullet, headless)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from rediffuser.cli import main
from rediffuser.data.hdf5 import load_d4rl
from rediffuser.data.kuka_generator import build_tower, generate_kuka
from rediffuser.data.windows import WindowDataset
from rediffuser.diffusion.gaussian import apply_training_conditions
from rediffuser.envs.kuka import (
    BLOCKS,
    FLAG_INDICES,
    STATE_DIM,
    KukaEpisodes,
    KukaScene,
    StackTracker,
    block_angles,
    block_columns,
    canonical_quaternion,
    score,
)
from rediffuser.evaluation.harness import run_episodes
from rediffuser.planning.expert import ExpertPlanner
from rediffuser.tasks import get_task, task_of_dataset, task_of_env


def tower_state(heights: list[float], xy: list[tuple[float, float]], attached: list[int] = ()) -> np.ndarray:
    """A state with the blocks at ``xy`` and ``heights`` (block centres), flags set for ``attached``."""
    state = np.zeros(STATE_DIM)
    for i in range(BLOCKS):
        pos, quat, flag = block_columns(i)
        state[pos] = [*xy[i], heights[i]]
        state[quat] = [0, 0, 0, 1]
        state[flag] = float(i in attached)
    return state


FAR = [(0.6, 0.0), (-0.6, 0.0), (0.0, 0.6), (0.0, -0.6)]


def test_state_layout_and_quaternion_canonicalisation():
    assert STATE_DIM == 39 and FLAG_INDICES == (14, 22, 30, 38)
    assert np.allclose(canonical_quaternion(np.array([0.1, 0.2, 0.3, -0.9])), [-0.1, -0.2, -0.3, 0.9])
    scene = KukaScene()
    state = scene.reset(np.random.default_rng(0))
    assert state.shape == (39,) and np.allclose(state[:7], 0.0)
    for i in range(BLOCKS):
        pos, quat, flag = block_columns(i)
        assert np.hypot(*state[pos][:2]) == pytest.approx(0.6, abs=1e-3)
        assert state[pos][2] == pytest.approx(0.03, abs=2e-3)
        assert state[quat][3] >= 0 and state[flag] == 0.0
    scene.close()


def test_block_angles_never_overlap():
    for seed in range(50):
        angles = block_angles(np.random.default_rng(seed))
        xy = 0.6 * np.stack([np.cos(angles), np.sin(angles)], 1)
        for i in range(4):
            for j in range(i + 1, 4):
                assert (np.abs(xy[i] - xy[j]) >= 0.2).any()


def test_tracker_counts_pairs_once_and_ignores_carried_blocks():
    tracker = StackTracker()
    apart = tower_state([0.03] * 4, FAR)
    assert tracker.update(apart) == 0 and tracker.value == 0
    one_on_zero = tower_state([0.03, 0.09, 0.03, 0.03], [FAR[0], FAR[0], FAR[2], FAR[3]])
    assert tracker.update(one_on_zero) == 1
    assert tracker.update(apart) == 0 and tracker.value == 1  # a pair once seen stays counted
    three_high = tower_state([0.03, 0.09, 0.15, 0.21], [FAR[0]] * 4)
    assert tracker.update(three_high) == 2 and tracker.value == 3
    assert score(tracker.value) == pytest.approx(100.0)

    carried_below = tower_state([0.03, 0.09, 0.03, 0.03], [FAR[0], FAR[0], FAR[2], FAR[3]], attached=[0])
    stated, bug = StackTracker(), StackTracker(reference_flag_bug=True)
    assert stated.update(carried_below) == 0  # block 0 is carried: 1 is not on it
    assert bug.update(carried_below) == 1  # the reference checked block 1's flag twice
    carried_above = tower_state([0.03, 0.09, 0.03, 0.03], [FAR[0], FAR[0], FAR[2], FAR[3]], attached=[1])
    assert StackTracker().update(carried_above) == 0 and StackTracker(True).update(carried_above) == 0


def test_attach_flag_carries_a_block_and_release_drops_it():
    scene = KukaScene()
    state = scene.reset(np.random.default_rng(1))
    planned = state.copy()
    planned[FLAG_INDICES[2]] = 1.0  # attach block 2 wherever it is (the reference checks no distance)
    scene.execute(planned)
    before = scene.state()[block_columns(2)[0]].copy()
    assert scene.state()[FLAG_INDICES[2]] == 1.0
    planned[1] = 0.5  # swing joint 2: the carried block moves with the arm
    for _ in range(5):
        scene.execute(planned)
    moved = scene.state()[block_columns(2)[0]]
    assert np.linalg.norm(moved - before) > 0.05
    planned[FLAG_INDICES[2]] = 0.0
    for _ in range(40):
        scene.execute(planned)
    assert scene.state()[FLAG_INDICES[2]] == 0.0
    assert scene.state()[block_columns(2)[0]][2] < moved[2]  # released: it falls
    scene.close()


def test_expert_operation_places_the_block_and_is_deterministic():
    tower_a = build_tower(seed=0, index=0)
    tower_b = build_tower(seed=0, index=0)
    first = tower_a[0]
    assert first["kept"] and first["placement_error"] < 0.005 and first["others_moved"] < 0.01
    assert np.array_equal(first["states"], tower_b[0]["states"])
    states = first["states"]
    assert np.allclose(states[0, :7], 0.0) and np.abs(states[-1, :7]).max() < 0.05  # from and back home
    flags = states[:, FLAG_INDICES[first["block"]]]
    assert flags.max() == 1.0 and flags[0] == 0.0 and flags[-1] == 0.0  # attached once, then released
    assert first["rewards"].sum() == 1.0
    for operation in tower_a:  # releases within a plan of 128; windows of 128 start before, during and after
        flags = operation["states"][:, FLAG_INDICES[operation["block"]]]
        assert np.flatnonzero(flags)[-1] < 127 and len(operation["states"]) >= 200


def test_generator_is_independent_of_the_worker_count():
    one, stats = generate_kuka(4, seed=5, workers=1, progress=False)
    two, _ = generate_kuka(4, seed=5, workers=2, progress=False)
    assert one.fingerprint() == two.fingerprint()
    assert one.timeouts.sum() == 4 and one.action_dim == 0 and one.observation_dim == 39
    assert stats["operations"] == 4 and 0 < stats["expert_success_rate"] <= 1
    assert set(one.infos) == {"block", "target", "tower"}


def test_data_generate_cli_writes_the_file_validation_and_cache(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path))
    main(["data", "generate", "kuka-stacking", "--size", "3", "--workers", "1", "--no-progress"])
    path = tmp_path / "kuka-stacking-n3-s0.hdf5"
    data = load_d4rl(path)
    assert data.attrs["operations"] == 3 and data.attrs["complete"]
    assert (tmp_path / "kuka-stacking-n3-s0.validation.json").is_file()
    assert task_of_dataset(path).name == "kuka"
    with pytest.raises(SystemExit) as info:
        main(["data", "generate", "maze2d-umaze", "--workers", "2"])
    assert info.value.code == 2 and "--workers applies to kuka-stacking only" in capsys.readouterr().err


def test_ends_windows_condition_first_last_or_both_and_inpainting_skips_nan():
    data, _ = generate_kuka(2, seed=0, workers=1, progress=False)
    windows = WindowDataset(data, horizon=32, kind="ends", normalizer="limits", max_path_length=300)
    lengths = np.diff(np.flatnonzero(data.timeouts) + 1, prepend=0)
    assert len(windows) == int(sum(length - 32 + 1 for length in lengths))  # every window inside a demo
    batch = windows.sample(3000, np.random.default_rng(0))
    first, last = batch.conditions[0].isnan().any(1), batch.conditions[31].isnan().any(1)
    assert not (first & last).any()  # never unconditioned at both ends
    shares = [(~first & last).float().mean(), (first & ~last).float().mean(), (~first & ~last).float().mean()]
    assert all(abs(float(share) - 1 / 3) < 0.04 for share in shares)
    x = torch.zeros(3000, 32, 39)
    apply_training_conditions(x, batch.conditions, 0)
    assert torch.equal(x[~first, 0], batch.conditions[0][~first]) and (x[first, 0] == 0).all()
    assert torch.isfinite(x).all()


def test_l1_loss_is_the_mean_absolute_error(monkeypatch):
    from rediffuser.diffusion.factory import build_diffusion

    config = get_task("kuka").diffuser_preset("tiny")
    model = build_diffusion(config, 39, 0)
    assert model.loss_type == "l1"
    x0 = torch.randn(4, 16, 39)
    noise_target = {}

    def capture(module, x0_, conditions, generator, shard=(0, 1)):
        t = torch.zeros(4, dtype=torch.long)
        noise = torch.randn(x0_.shape, generator=torch.Generator().manual_seed(1))
        noise_target["eps"] = noise
        return x0_.clone(), t, noise

    monkeypatch.setattr("rediffuser.diffusion.gaussian.noisy_training_input", capture)
    loss = model.loss(x0, {}, torch.Generator())
    expected = (model.network(x0, torch.zeros(4, dtype=torch.long), {}) - noise_target["eps"]).abs().mean()
    assert float(loss.detach()) == pytest.approx(float(expected.detach()), rel=1e-5)


def test_gymnasium_id_steps_and_renders():
    env = gym.make("rediffuser/kuka-stacking-v0", render_mode="rgb_array")
    observation, info = env.reset(seed=0)
    assert observation.shape == (39,) and info["score"] == 0.0
    action = observation.copy()
    action[0] = 0.3
    observation, reward, terminated, _, info = env.step(action)
    assert observation[0] == pytest.approx(0.3, abs=0.02) and reward == 0.0 and not terminated
    assert env.render().shape == (240, 320, 3)
    with pytest.raises(Exception, match="39 numbers"):
        env.step(np.zeros(7))
    env.close()
    assert task_of_env("kuka-stacking-v0").name == "kuka"


@pytest.mark.parametrize("horizon", [None, 128])  # whole operations, and cut to the protocol's plans
def test_expert_plans_executed_by_the_evaluation_controller_build_full_towers(horizon, capsys):
    batch = KukaEpisodes("kuka-stacking-v0", 1, seed=0)
    assert (batch.observations[:, list(FLAG_INDICES)] == 0).all()
    task = get_task("kuka")
    run_episodes(ExpertPlanner(horizon=horizon), batch, task.control, torch.Generator(), progress="expert")
    shown = capsys.readouterr().err
    assert "expert: 100%" in shown and "3/3" in shown  # a bar of the three plan-and-execute rounds
    results = batch.results()
    assert results["raw_returns"] == [3.0]  # three stages, three operations, one tower of four
    assert results["normalized_scores"] == [100.0] and results["success_rate"] == 1.0
    assert results["reference_rule_scores"] == [100.0]
    with pytest.raises(Exception, match="no multi-task"):
        KukaEpisodes("kuka-stacking-v0", 1, seed=0, multi_task=True)


@pytest.fixture(scope="module")
def tiny_kuka_run(tmp_path_factory):
    """A tiny KUKA Diffuser (horizon 16) trained for a few steps on 3 generated demonstrations."""
    from rediffuser.config import apply_overrides
    from rediffuser.training.runs import prepare_diffuser_run

    folder = tmp_path_factory.mktemp("kuka-run")
    data, _ = generate_kuka(3, seed=0, workers=1, progress=False)
    config = apply_overrides(get_task("kuka").diffuser_preset("tiny"), ["train.steps=30", "train.save_every=30"])
    run = prepare_diffuser_run(data, "kuka-stacking", "kuka", config, folder, torch.device("cpu"), progress=False)
    run.trainer.fit()
    return folder


def test_chained_decisions_start_where_the_previous_plan_ended(tiny_kuka_run):
    from rediffuser.confidence import collect_decisions
    from rediffuser.data.normalizers import normalizer_from_dict
    from rediffuser.planning.diffuser import DiffuserPlanner
    from rediffuser.training.runs import load_diffusion_model

    diffusion, meta = load_diffusion_model(tiny_kuka_run)
    planner = DiffuserPlanner(diffusion, normalizer_from_dict(meta["normalizer"]), sampler="ddim", steps=2)
    decisions = collect_decisions(planner, "kuka", 6, samples_per_condition=1, batch_conditions=2,
                                  generator=torch.Generator().manual_seed(0), progress=False)  # fmt: skip
    assert decisions.states.shape == (6, 16, 39) and decisions.info["chain_rounds"] == 3
    starts, states = decisions.starts, decisions.states
    handed_over = states[:4, -1].copy()
    handed_over[:, list(FLAG_INDICES)] = 0.0
    assert np.allclose(starts[2:], handed_over, atol=1e-5)  # rounds 2 and 3 start where 1 and 2 ended
    assert np.allclose(states[:, 0], starts, atol=1e-4)  # every plan is conditioned on its start
    assert (starts[:, list(FLAG_INDICES)] == 0).all()
    with pytest.raises(Exception, match="multiple of 3"):
        collect_decisions(planner, "kuka", 4, samples_per_condition=1, progress=False)
