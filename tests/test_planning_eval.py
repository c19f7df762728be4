"""Diffuser planner, Maze2D controller and the evaluation harness (with a tiny model trained here)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from rediffuser.cli import main
from rediffuser.config import apply_overrides
from rediffuser.data.hdf5 import save_d4rl
from rediffuser.data.maze2d_generator import generate_maze2d
from rediffuser.envs.maze2d import Maze2DEnv, goal_xy, normalized_score
from rediffuser.envs.maze2d_control import maze2d_follow_actions
from rediffuser.errors import ConfigError
from rediffuser.evaluation.loading import build_planner
from rediffuser.evaluation.maze2d import evaluate_maze2d
from rediffuser.evaluation.results import spread_difference_test, strip_timing, summarize_seeds
from rediffuser.planning.options import PlannerOptions
from rediffuser.presets import diffuser_preset
from rediffuser.training.runs import prepare_diffuser_run


@pytest.fixture(scope="module")
def umaze_run(tmp_path_factory):
    """A tiny Diffuser trained for a few steps on a small generated umaze dataset."""
    folder = tmp_path_factory.mktemp("umaze")
    data, _ = generate_maze2d("maze2d-umaze-v1", size=30_000, seed=0, progress=False)
    save_d4rl(folder / "maze2d-umaze-v1.hdf5", data)
    config = apply_overrides(diffuser_preset("maze2d-umaze", "tiny"), ["train.steps=40", "train.save_every=40"])
    run = prepare_diffuser_run(
        data, "maze2d-umaze-v1", "maze2d-umaze", config, folder / "run", "cpu", goal_xy("umaze"), progress=False
    )
    run.trainer.fit()
    return folder


def test_controller_follows_a_straight_plan_to_the_goal():
    env = Maze2DEnv("umaze")
    env.reset(seed=0, options={"qpos": [1.0, 3.0], "qvel": [0.0, 0.0]})
    steps = 128
    ys = np.linspace(3.0, 1.0, steps)
    plan = np.stack([np.ones(steps), ys, np.zeros(steps), np.gradient(ys) / 0.01], axis=1)[None]
    state = env.observation()[None]
    total = 0.0
    for t in range(env.max_episode_steps):
        action = maze2d_follow_actions(plan, np.array([steps]), t, state)[0]
        obs, reward, *_ = env.step(action)
        state = obs[None]
        total += reward
    assert np.linalg.norm(state[0, :2] - goal_xy("umaze")) < 0.1
    assert total > 200  # in the goal region for most of the 300 steps


def test_controller_aims_at_the_last_state_with_zero_velocity_after_the_plan():
    plan = np.array([[[0.0, 0.0, 0.0, 0.0], [1.0, 2.0, 3.0, 4.0]]])
    action = maze2d_follow_actions(plan, np.array([2]), 5, np.array([[0.5, 0.5, 1.0, 1.0]]))
    np.testing.assert_allclose(action, [[0.5 - 1.0, 1.5 - 1.0]])


def test_plans_respect_start_and_goal_exactly(umaze_run):
    planner = build_planner("diffuser", umaze_run / "run", "maze2d-umaze-v1", torch.device("cpu"))
    starts = np.array([[3.0, 1.0, 0.5, -0.5], [1.0, 3.0, 0.0, 0.0], [3.0, 3.0, -1.0, 0.2]])
    goals = np.array([[1.0, 1.0, 0.0, 0.0]] * 3)
    plans = planner.plan(starts, goals, torch.Generator().manual_seed(0))
    assert len(plans) == 3
    for plan, start, goal in zip(plans, starts, goals, strict=True):
        assert plan.observations.shape == (16, 4) and plan.actions.shape == (16, 2)
        np.testing.assert_allclose(plan.observations[0], start, atol=1e-5)
        np.testing.assert_allclose(plan.observations[-1], goal, atol=1e-5)
        assert plan.candidates.shape == (1, 16, 6) and plan.seconds > 0


def test_harness_is_deterministic_and_scores_with_d4rl_constants(umaze_run):
    planner = build_planner("diffuser", umaze_run / "run", "maze2d-umaze-v1", torch.device("cpu"))
    a = evaluate_maze2d(planner, "maze2d-umaze-v1", episodes=4, seeds=[0, 1], progress=False)
    b = evaluate_maze2d(planner, "maze2d-umaze-v1", episodes=4, seeds=[0, 1], progress=False)
    assert json.dumps(strip_timing(a)) == json.dumps(strip_timing(b))
    for seed in a["per_seed"]:
        raw = np.array(seed["raw_returns"])
        np.testing.assert_allclose(seed["normalized_scores"], 100 * (raw - 23.85) / (161.86 - 23.85), atol=1e-3)
        assert seed["targets"] == [[1.0, 1.0]] * 4  # single task: the G cell exactly
    assert a["overall"]["episodes"] == 8 and a["timing"]["seconds_per_decision"] > 0
    crossing = [flag for seed in a["per_seed"] for flag in seed["plan_crosses_wall"]]  # every followed plan checked
    assert len(crossing) == 8 and a["overall"]["plans_crossing_walls"] == pytest.approx(np.mean(crossing))
    assert normalized_score("maze2d-umaze-v1", 161.86) == pytest.approx(100.0)


def test_a_compiled_planner_compiles_once_more_as_the_batch_shrinks(umaze_run, monkeypatch):
    """``--compile`` planning through build_planner: the first batch compiles statically, the first smaller one
    once more with a symbolic batch, and later sizes reuse it; the plans equal the eager planner's."""
    graphs, dynamic_arguments = [], []
    real_compile = torch.compile

    def counting_backend(graph, example_inputs):
        graphs.append(graph)
        return graph.forward

    def recording_compile(function, *, dynamic, backend):
        dynamic_arguments.append(dynamic)
        return real_compile(function, dynamic=dynamic, backend=counting_backend)

    monkeypatch.setattr(torch, "compile", recording_compile)
    cpu = torch.device("cpu")
    eager = build_planner("diffuser", umaze_run / "run", "maze2d-umaze-v1", cpu)
    compiled = build_planner("diffuser", umaze_run / "run", "maze2d-umaze-v1", cpu, PlannerOptions(compile=True))
    assert dynamic_arguments == [None]  # the denoiser (no value model), planned with a batch left free to change
    starts = np.array([[3.0, 1.0, 0.5, -0.5], [1.0, 3.0, 0.0, 0.0], [3.0, 3.0, -1.0, 0.2], [2.0, 1.0, 0.0, 0.3]])
    goals = np.array([[1.0, 1.0, 0.0, 0.0]] * 4)
    counts = []
    torch._dynamo.reset()
    try:
        for n in (4, 3, 2):
            plans = compiled.plan(starts[:n], goals[:n], torch.Generator().manual_seed(0))
            expected = eager.plan(starts[:n], goals[:n], torch.Generator().manual_seed(0))
            for plan, reference in zip(plans, expected, strict=True):
                np.testing.assert_allclose(plan.observations, reference.observations, atol=1e-4)
            counts.append(len(graphs))
    finally:
        torch._dynamo.reset()
    assert counts[0] >= 1 and counts[1:] == [2 * counts[0]] * 2


def test_multi_task_draws_different_targets(umaze_run):
    planner = build_planner("diffuser", umaze_run / "run", "maze2d-umaze-v1", torch.device("cpu"))
    result = evaluate_maze2d(planner, "maze2d-umaze-v1", episodes=5, seeds=[0], multi_task=True, progress=False)
    targets = np.array(result["per_seed"][0]["targets"])
    assert len({tuple(t) for t in targets.round(6)}) == 5
    assert result["multi_task"] is True


def test_summary_statistics():
    summary = summarize_seeds([[100.0, 120.0], [140.0, 160.0]])
    assert summary["mean"] == 130.0
    assert summary["std_across_seeds"] == pytest.approx(np.std([110.0, 150.0], ddof=1))
    assert summary["sem"] == pytest.approx(np.std([100, 120, 140, 160], ddof=1) / 2)


def test_the_spread_test_resolves_a_real_difference_and_not_a_tie():
    rng = np.random.default_rng(0)
    base = rng.normal(50.0, 2.0, size=(3, 5, 10))  # 3 datasets, 5 seeds x 10 paired episodes
    offsets = np.array([-12.0, -6.0, 0.0, 6.0, 12.0])[:, None]  # planner A's seeds differ; B's do not
    pairs = [np.stack([b + offsets, b + rng.normal(0.0, 0.1, size=b.shape)]) for b in base]
    spread_a, spread_b = np.std(offsets.ravel(), ddof=1), 0.0
    test = spread_difference_test(pairs, rounds=500, seed=1)
    assert test["datasets"] == 3 and test["rounds"] == 500
    assert test["difference"] == pytest.approx(spread_b - spread_a, abs=1.5)  # B the more reliable
    assert test["p_smaller"] < 0.01 and test["p_two_sided"] < 0.01
    assert test["null_sd"] > 0
    assert spread_difference_test(pairs, rounds=500, seed=1) == test  # determined by its seed
    reversed_pairs = [p[::-1] for p in pairs]  # A the more reliable: the claim's one-sided p is large
    assert spread_difference_test(reversed_pairs, rounds=500, seed=1)["p_smaller"] > 0.99
    tie = [np.stack([b, b]) for b in base]  # the same scores: no difference, and no flip can make one
    tied = spread_difference_test(tie, rounds=100)
    assert tied["difference"] == 0.0 and tied["null_sd"] == 0.0 and tied["p_two_sided"] == 1.0
    with pytest.raises(ValueError, match=r"\[2, seeds >= 2, episodes\]"):
        spread_difference_test([base[0][None]])  # one planner only
    with pytest.raises(ValueError, match="seeds >= 2"):
        spread_difference_test([np.zeros((2, 1, 10))])  # one seed has no spread


def test_eval_cli_writes_json_table_and_plot(umaze_run, tmp_path, capsys):
    out = tmp_path / "res.json"
    main(
        [
            "eval",
            "--checkpoint",
            str(umaze_run / "run"),
            "--env",
            "maze2d-umaze-v1",
            "--episodes",
            "3",
            "--seeds",
            "0",
            "1",
            "--out",
            str(out),
            "--no-progress",
        ]
    )
    result = json.loads(out.read_text())
    assert result["episodes"] == 3 and result["planner"]["planner"] == "diffuser"
    assert result["seeds"] == [0, 1] and len(result["per_seed"]) == 2
    assert out.with_suffix(".png").stat().st_size > 10_000
    assert "maze2d-umaze-v1" in capsys.readouterr().out


@pytest.mark.parametrize(
    "extra,message",
    [
        (["--env", "maze2d-large-v1"], "trained for 'maze2d-umaze', not for maze2d-large-v1"),
        (["--env", "maze2d-huge-v1"], "unknown environment 'maze2d-huge-v1'"),
        (["--episodes", "0"], "--episodes must be at least 1"),
        (["--checkpoint", "/nonexistent/run"], "no checkpoint at"),
        (["--planner", "magic"], "unknown planner 'magic'"),
        (["--candidates", "4", "--elite", "2"], "--elite averages the best candidates by value"),
        (["--elite", "2"], "--elite must be in [1, --candidates = 1], got 2"),
        (["--planner", "rediffuser", "--candidates", "4", "--value", "v", "--elite", "2"], "--elite applies to the"),
        (["--expected-action"], "which the diffuser planner does not make"),
        (["--planner", "rediffuser", "--expected-action", "--beta", "0"], "beta 0 is the plain Diffuser"),
    ],
)
def test_eval_bad_input_is_one_line_and_exit_2(umaze_run, tmp_path, capsys, extra, message):
    argv = [
        "eval",
        "--checkpoint",
        str(umaze_run / "run"),
        "--env",
        "maze2d-umaze-v1",
        "--episodes",
        "2",
        "--out",
        str(tmp_path / "r.json"),
        "--no-progress",
        *extra,
    ]
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "r.json").exists()


def test_the_committed_umaze_ddim16_result_reproduces_with_the_shipped_checkpoint():
    """Seed 0 of results/maze2d/diffuser-quick-umaze-single-ddim16.json, re-run through today's harness."""
    from pathlib import Path

    from rediffuser.assets import shipped_checkpoint

    committed = json.loads(
        (Path(__file__).parents[1] / "results" / "maze2d" / "diffuser-quick-umaze-single-ddim16.json").read_text()
    )
    options = PlannerOptions(sampler="ddim", steps=16)
    planner = build_planner(
        "diffuser", shipped_checkpoint("maze2d-umaze-quick-diffuser"), "maze2d-umaze-v1", torch.device("cpu"), options
    )
    result = evaluate_maze2d(planner, "maze2d-umaze-v1", committed["episodes"], [0], progress=False)
    assert result["per_seed"][0]["raw_returns"] == committed["per_seed"][0]["raw_returns"]
    assert result["per_seed"][0]["normalized_mean"] == pytest.approx(committed["per_seed"][0]["normalized_mean"])


def test_fall_warning_ranks_the_steps_before_a_fall():
    from rediffuser.evaluation.calibration import fall_warning

    confidences = [[-1.0, -1.0, -5.0, -6.0], [-1.0, -1.2, -0.9, -1.1]]  # episode 0 falls after its 4th step
    report = fall_warning(confidences, [4, 4], [True, False], window=2)
    assert report["auroc"] == 1.0 and report["steps_before_a_fall"] == 2 and report["steps"] == 8
    assert report["mean_confidence_before_a_fall"] == -5.5
    assert fall_warning(confidences, [4, 4], [False, False])["auroc"] is None  # no fall: nothing to predict
    with pytest.raises(ConfigError, match="has 4 confidences"):
        fall_warning(confidences, [5, 4], [True, False])


def test_build_planner_resolves_auto_precision_with_the_tasks_bf16_check(umaze_run, monkeypatch):
    import dataclasses

    import rediffuser.evaluation.loading as loading
    import rediffuser.hardware as hardware
    from rediffuser.planning.options import PlannerOptions
    from rediffuser.tasks import get_task

    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset({"avx512f", "amx_bf16"}))  # bf16 hardware
    task = get_task("maze2d-umaze")
    auto = PlannerOptions(precision="auto")
    for checks, expected in (({}, "fp32"), ({"planning": "a-check.json"}, "bf16"), ({"training": "t.json"}, "fp32")):
        checked = dataclasses.replace(task, bf16_checks=checks)
        monkeypatch.setattr(loading, "task_of_env", lambda env, checked=checked: checked)
        planner = build_planner("diffuser", umaze_run / "run", "maze2d-umaze-v1", torch.device("cpu"), auto)
        assert planner.describe()["precision"] == expected, checks
    checked = dataclasses.replace(task, bf16_checks={"planning": "a-check.json"})
    monkeypatch.setattr(loading, "task_of_env", lambda env: checked)
    monkeypatch.setattr(hardware, "cpu_flags", lambda: frozenset({"avx2"}))  # emulated bf16: auto stays fp32
    planner = build_planner("diffuser", umaze_run / "run", "maze2d-umaze-v1", torch.device("cpu"), auto)
    assert planner.describe()["precision"] == "fp32"


def test_an_interrupted_eval_resumes_from_its_finished_seeds(umaze_run, tmp_path, monkeypatch):
    import rediffuser.evaluation.harness as harness
    from rediffuser.evaluation.seed_files import parts_folder

    def eval_to(out, *extra):
        main(["eval", "--checkpoint", str(umaze_run / "run"), "--env", "maze2d-umaze-v1", "--episodes", "2",
              "--seeds", "0", "1", "2", "--out", str(out), "--no-progress", *extra])  # fmt: skip
        return json.loads(out.read_text())

    uninterrupted = eval_to(tmp_path / "a.json")
    rolled, stop_at, rollout = [], [2], harness.rollout_shard

    def rollout_until_stopped(*args, **kwargs):
        rolled.append(args[4])  # the seed
        if len(rolled) in stop_at:
            raise KeyboardInterrupt
        return rollout(*args, **kwargs)

    monkeypatch.setattr(harness, "rollout_shard", rollout_until_stopped)
    out = tmp_path / "b.json"
    with pytest.raises(SystemExit) as stopped:
        eval_to(out)
    assert stopped.value.code == 130 and not out.exists()
    parts = parts_folder(out)
    assert sorted(p.name for p in parts.iterdir()) == ["key.json", "plot-seed0.png", "seed0.json"]

    rolled.clear()
    stop_at.clear()
    resumed = eval_to(out)
    assert rolled == [1, 2]  # seed 0 read back
    assert not parts.exists() and out.with_suffix(".png").stat().st_size > 10_000
    for payload in (uninterrupted, resumed):
        del payload["command"]
    assert strip_timing(resumed) == strip_timing(uninterrupted)

    stop_at.append(2)
    rolled.clear()
    with pytest.raises(SystemExit):
        eval_to(out)
    (parts / "plot-seed0.png").unlink()  # a first seed kept without its plot: its first episodes are planned again
    out.with_suffix(".png").unlink()
    stop_at.clear()
    rolled.clear()
    planned, rollout_seed = [], harness.rollout_seed

    def counted(*args, **kwargs):
        planned.append((args[4], args[3]))  # (seed, episodes)
        return rollout_seed(*args, **kwargs)

    monkeypatch.setattr(harness, "rollout_seed", counted)
    eval_to(out)
    assert rolled == [1, 2] and planned == [(1, 2), (2, 2), (0, 2)]
    assert out.with_suffix(".png").stat().st_size > 10_000
    stop_at.append(2)
    rolled.clear()
    with pytest.raises(SystemExit):
        eval_to(out)
    stop_at.clear()
    rolled.clear()
    eval_to(out, "--sampling-steps", "4", "--sampler", "ddim")  # other settings: seed 0 is not reused
    assert rolled == [0, 1, 2] and not parts.exists()
