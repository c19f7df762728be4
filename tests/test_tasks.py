"""The task registry and the one rollout harness: every task trains, plans, rolls out and scores on tiny data."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from rediffuser.confidence import confidence_preset, train_confidence
from rediffuser.confidence.decisions import DecisionSet, decision_inputs
from rediffuser.confidence.identity import diffuser_identity
from rediffuser.config import apply_overrides
from rediffuser.data.normalizers import normalizer_from_dict
from rediffuser.errors import CheckpointError, ConfigError
from rediffuser.evaluation.harness import evaluate, rollout_seed
from rediffuser.planning import DiffuserPlanner, PlannerOptions, ReDiffuserPlanner
from rediffuser.planning.rediffuser import top_k_mask
from rediffuser.tasks import Task, get_task, register_task, task_names, task_of_dataset, task_of_env
from rediffuser.training.runs import load_diffusion_model, prepare_diffuser_run

from synthetic import locomotion_like, straight_paths


# --------------------------------------------------------------------------------------------- registry
def test_the_registry_holds_every_task_with_its_facts():
    assert task_names() == (
        "maze2d-umaze", "maze2d-medium", "maze2d-large", "hopper", "walker2d", "halfcheetah", "kuka"
    )  # fmt: skip
    umaze, hopper, kuka = get_task("maze2d-umaze"), get_task("hopper"), get_task("kuka")
    assert (umaze.observation_dim, umaze.action_dim, umaze.conditioning, umaze.control.kind) == (
        4,
        2,
        "goal",
        "plan_once",
    )
    assert (hopper.observation_dim, hopper.action_dim, hopper.conditioning, hopper.control.kind) == (
        11, 3, "first_state", "replan"
    )  # fmt: skip
    assert (kuka.observation_dim, kuka.control.kind, kuka.control.stages) == (39, "stages", 3)
    assert (umaze.confidence.layout, kuka.confidence.layout, hopper.confidence.layout) == (
        "target_first", "last_state", "last_state"
    )  # fmt: skip
    assert [get_task(f"maze2d-{m}").confidence.p for m in ("umaze", "medium", "large")] == [0.2, 0.4, 0.6]
    assert get_task("maze2d-large").published["rediffuser_multi"] == 176.1
    assert umaze.diffuser_preset("paper").diffusion.horizon == 128
    assert get_task("maze2d-large").diffuser_preset("paper").diffusion.horizon == 384
    assert get_task("halfcheetah").diffuser_preset("paper").diffusion.horizon == 4
    from rediffuser.envs.maze2d import goal_xy

    np.testing.assert_array_equal(get_task("maze2d-medium").goal(), goal_xy("medium"))  # datasets re-segment there
    assert hopper.goal() is None and kuka.goal() is None


@pytest.mark.parametrize(
    ("name", "task"),
    [
        ("maze2d-umaze-v1", "maze2d-umaze"),
        ("rediffuser/maze2d-large-dense-v1", "maze2d-large"),
        ("maze2d-medium", "maze2d-medium"),
        ("Hopper-v4", "hopper"),
        ("walker2d-medium-replay-v2", "walker2d"),
        ("halfcheetah", "halfcheetah"),
        ("kuka-stacking-v0", "kuka"),
    ],
)
def test_environment_names_resolve_to_their_task(name, task):
    assert task_of_env(name).name == task


def test_dataset_names_resolve_and_unknown_names_are_refused():
    assert task_of_dataset("/data/hopper_medium-v2.hdf5").name == "hopper"
    assert task_of_dataset("maze2d-large-v1").name == "maze2d-large"
    assert task_of_dataset("minari:mujoco/walker2d/medium-replay-v0").name == "walker2d"  # the id's middle part
    assert task_of_dataset(r"c:\hopper_runs\halfcheetah_medium-v2.hdf5").name == "halfcheetah"  # the file, not a folder
    assert task_of_dataset("exp:hopper/walker2d_medium-v2.hdf5").name == "walker2d"  # a colon is not a scheme
    with pytest.raises(ConfigError, match=r"cannot tell the task of dataset 'pong\.hdf5'"):
        task_of_dataset("pong.hdf5")
    with pytest.raises(ConfigError, match="unknown environment 'Pong-v5'"):
        task_of_env("Pong-v5")
    with pytest.raises(ConfigError, match="unknown task 'pong'"):
        get_task("pong")
    with pytest.raises(ConfigError, match="unknown preset 'huge'"):
        get_task("hopper").diffuser_preset("huge")


def test_a_second_task_of_the_same_name_is_refused():
    hopper = get_task("hopper")
    assert register_task(hopper) is hopper  # the same facts again: a no-op
    with pytest.raises(ConfigError, match="a different task named 'hopper'"):
        register_task(dataclasses.replace(hopper, observation_dim=12))


def test_kuka_builds_its_episode_batch_through_the_registry():
    batch = get_task("kuka").make_episodes("kuka-stacking-v0", 2, 0)
    assert batch.observations.shape == (2, 39) and batch.max_steps == 3 * 128


# --------------------------------------------------------------------------------------------- harness
def _synthetic(task: Task) -> Task:
    """The task with the simulator-free episode batch of ``tests/synthetic.py``."""
    return dataclasses.replace(task, episodes="synthetic:SyntheticEpisodes")


def _tiny_run(task: Task, folder) -> DiffuserPlanner:
    """Train the task's tiny Diffuser for 30 steps on synthetic data of its sizes; its planner."""
    if task.observation_dim == 4 and task.action_dim == 2:
        data = straight_paths(n_paths=32, length=24)
    else:
        data = locomotion_like(n_episodes=12, max_length=40, obs_dim=task.observation_dim, act_dim=task.action_dim)
    overrides = ["train.steps=30", "train.save_every=30", "train.log_every=10", "data.maze2d_resegment=false"]
    config = apply_overrides(task.diffuser_preset("tiny"), overrides)
    run = prepare_diffuser_run(data, f"synthetic-{task.name}", task.name, config, folder, "cpu", None, progress=False)
    run.trainer.fit()
    losses = run.trainer.logged("loss")
    assert losses[-1] < losses[0]  # it learns
    diffusion, meta = load_diffusion_model(folder)
    return DiffuserPlanner(diffusion, normalizer_from_dict(meta["normalizer"]), n_candidates=2)


def _own_decisions(task: Task, planner: DiffuserPlanner, n_conditions: int = 16) -> DecisionSet:
    """Decisions sampled from the planner itself at random states (a stand-in for the task's collector)."""
    rng = np.random.default_rng(1)
    starts = rng.uniform(0, 1, (n_conditions, task.observation_dim)).astype(np.float32)
    targets = rng.uniform(0, 1, starts.shape).astype(np.float32) if task.goal_conditioned else None
    result = planner.sample(starts, targets, torch.Generator().manual_seed(0))
    states = planner.unnormalize(result.trajectories)[..., task.action_dim :]
    return DecisionSet(states, starts, targets, task.name, diffuser_identity(planner.diffusion))


@pytest.mark.parametrize("name", task_names())
def test_every_task_trains_plans_rolls_out_and_scores(name, tmp_path):
    task = get_task(name)
    diffuser = _tiny_run(task, tmp_path / "run")
    decisions = _own_decisions(task, diffuser)
    np.testing.assert_array_equal(
        decisions.inputs(), decision_inputs(decisions.states, decisions.horizon, task.confidence.layout)
    )
    config = apply_overrides(confidence_preset("tiny"), ["data.horizon_gap=8", "data.min_horizon=8", "train.epochs=2"])
    confidence, history = train_confidence(decisions, config, tmp_path / "confidence", progress=False)
    assert len(history) == 2 and np.isfinite(history).all()
    expected_horizons = [16, 8] if task.diffuser_preset("tiny").diffusion.horizon == 16 else [8]
    options = PlannerOptions(samples_per_horizon=2, horizon_gap=8)
    rediffuser = ReDiffuserPlanner(diffuser, confidence, options)
    assert rediffuser.horizons == expected_horizons
    synthetic = _synthetic(task)
    episodes = 3
    for planner in (diffuser, rediffuser):
        result, _plans, batch = rollout_seed(planner, synthetic, task.name, episodes, seed=5)
        calls = {"plan_once": 1, "replan": batch.max_steps, "stages": task.control.stages}[task.control.kind]
        assert result["timing"]["decisions"] == episodes * calls
        assert len(result["normalized_scores"]) == episodes and np.isfinite(result["raw_returns"]).all()
        assert (batch.steps == batch.max_steps).all()  # every episode ran to its end under the control scheme
        again, _, _ = rollout_seed(planner, synthetic, task.name, episodes, seed=5)
        assert again["raw_returns"] == result["raw_returns"]  # a seed fixes the whole rollout
    assert all(confidence is not None and confidence <= 0 for confidence in result["confidences"])
    payload = evaluate(rediffuser, task.name, episodes, [0, 1], progress=False, task=synthetic)
    assert payload["task"] == task.name and len(payload["per_seed"]) == 2
    assert payload["overall"]["mean"] == pytest.approx(
        np.mean([np.mean(r["normalized_scores"]) for r in payload["per_seed"]])
    )
    from rediffuser.planning.fallback import ConfidenceFallback

    fallback = ConfidenceFallback(rediffuser, threshold=1.0, max_rounds=1)  # every c <= 0 < 1: one extra round
    goals = decisions.targets[:2] if task.goal_conditioned else None
    assert all(
        plan.info["fallback_rounds"] == 1 for plan in fallback.plan(decisions.starts[:2], goals, torch.Generator())
    )
    if task.goal_conditioned:
        with pytest.raises(ConfigError, match="is goal-conditioned"):
            rediffuser.plan(decisions.starts[:2], None, torch.Generator())
    else:
        with pytest.raises(ConfigError, match="plans from the current state only"):
            rediffuser.plan(decisions.starts[:2], decisions.starts[:2], torch.Generator())


# --------------------------------------------------------------------------------------------- value guidance
@pytest.fixture(scope="module")
def hopper_runs(tmp_path_factory):
    """A tiny hopper Diffuser and a value model trained on the same synthetic data (30 steps each)."""
    from rediffuser.training.runs import prepare_value_run

    folder = tmp_path_factory.mktemp("hopper")
    data = locomotion_like(n_episodes=12, max_length=40)
    task = get_task("hopper")
    steps = ["train.steps=30", "train.save_every=30", "train.log_every=10"]
    diffuser = apply_overrides(task.diffuser_preset("tiny"), steps)
    prepare_diffuser_run(
        data, "synthetic-hopper", "hopper", diffuser, folder / "diffuser", "cpu", progress=False
    ).trainer.fit()
    value = apply_overrides(task.value_preset("tiny"), steps)
    prepare_value_run(data, "synthetic-hopper", "hopper", value, folder / "value", "cpu", progress=False).trainer.fit()
    return folder / "diffuser", folder / "value", data


def test_value_guidance_end_to_end_ranks_candidates_by_value(hopper_runs):
    from rediffuser.evaluation.loading import build_planner
    from rediffuser.planning import GuideOptions

    diffuser_dir, value_dir, data = hopper_runs
    observations = data.observations[:3]
    unguided = build_planner("diffuser", diffuser_dir, "hopper", torch.device("cpu"), PlannerOptions(candidates=4))
    guided = build_planner(
        "diffuser", diffuser_dir, "hopper", torch.device("cpu"), PlannerOptions(candidates=4, value=value_dir)
    )
    assert unguided.guide is None and guided.guide is not None
    plain = unguided.plan(observations, None, torch.Generator().manual_seed(0))
    plans = guided.plan(observations, None, torch.Generator().manual_seed(0))
    for plan, before in zip(plans, plain, strict=True):
        assert plan.values is not None and plan.values.shape == (4,)
        assert plan.chosen == int(np.argmax(plan.values))  # the best candidate by value is executed
        np.testing.assert_allclose(plan.observations[0], before.observations[0], atol=1e-5)  # same start
        assert not np.allclose(plan.candidates, before.candidates)  # the gradient moved the samples
    flat = build_planner(
        "diffuser",
        diffuser_dir,
        "hopper",
        torch.device("cpu"),
        PlannerOptions(candidates=4, value=value_dir, guide=GuideOptions(scale=0.0)),
    )
    scored = flat.plan(observations, None, torch.Generator().manual_seed(0))
    for plan, before in zip(scored, plain, strict=True):  # a zero step: the unguided samples, ranked by value
        np.testing.assert_array_equal(plan.candidates, before.candidates)
        assert plan.chosen == int(np.argmax(plan.values)) and before.chosen == 0


def _guided_with_confidence(hopper_runs, tmp_path):
    """The tiny hopper Diffuser guided by its value (8 candidates) and a confidence model of its own decisions."""
    from rediffuser.evaluation.loading import build_planner

    diffuser_dir, value_dir, data = hopper_runs
    guided = build_planner(
        "diffuser", diffuser_dir, "hopper", torch.device("cpu"), PlannerOptions(candidates=8, value=value_dir)
    )
    decisions = _own_decisions(get_task("hopper"), guided)
    config = apply_overrides(confidence_preset("tiny"), ["data.horizon_gap=8"])
    confidence, _ = train_confidence(decisions, config, tmp_path / "rnd", progress=False)
    return guided, confidence, value_dir, data


def test_top_k_by_value_limits_the_confidence_choice(hopper_runs, tmp_path):
    guided, confidence, value_dir, data = _guided_with_confidence(hopper_runs, tmp_path)
    options = PlannerOptions(value=value_dir, samples_per_horizon=8, top_k=2, selection="reference-softmax", beta=1.0)
    with pytest.raises(ConfigError, match="the value model scores plans of horizon 8 only"):
        ReDiffuserPlanner(guided, confidence, options.with_(horizon_gap=4))
    planner = ReDiffuserPlanner(guided, confidence, options)
    plans = planner.plan(data.observations[:4], None, torch.Generator().manual_seed(0))
    for plan in plans:
        assert plan.chosen in np.argsort(-plan.values)[:2]  # only the top 2 by value can be chosen
    with pytest.raises(ConfigError, match="--top-k ranks candidates by value"):
        PlannerOptions(top_k=2)
    with pytest.raises(ConfigError, match=r"--top-k must be in \[1, --samples-per-horizon = 8\]"):
        PlannerOptions(value=value_dir, samples_per_horizon=8, top_k=9)


def test_value_embedded_planning_scores_only_the_top_k(hopper_runs, tmp_path):
    guided, confidence, value_dir, data = _guided_with_confidence(hopper_runs, tmp_path)
    options = PlannerOptions(value=value_dir, samples_per_horizon=8, top_k=2, beta=1.0)
    planner = ReDiffuserPlanner(guided, confidence, options)
    scored = []
    distance = confidence.distance
    confidence.distance = lambda inputs: scored.append(len(inputs)) or distance(inputs)  # type: ignore[method-assign]
    proposals = planner.propose(data.observations[:4], None, torch.Generator().manual_seed(0))
    assert scored == [4 * 2]  # 2 of 8 candidates per episode, in one call
    everything = planner.distances(proposals.candidates[0])  # [4, 8]: every candidate scored
    top = top_k_mask(proposals.values, 2)[:, 0]
    np.testing.assert_allclose(proposals.distances[:, 0][top], everything[top], rtol=1e-6)
    assert np.isinf(proposals.distances[:, 0][~top]).all()
    for plan in planner.choose(proposals, torch.Generator().manual_seed(1)):
        assert np.isfinite(plan.confidence) and plan.chosen in np.flatnonzero(np.isfinite(plan.candidate_confidences))
        assert np.isfinite(plan.info["mean_u"]).all()
    scored.clear()
    annotated = ReDiffuserPlanner(guided, confidence, options.with_(beta=0.0)).plan(
        data.observations[:4], None, torch.Generator().manual_seed(5)
    )
    assert scored == [4 * 2] and all(np.isfinite(plan.confidence) for plan in annotated)  # beta 0: the same k


def test_eval_replans_locomotion_through_the_harness(hopper_runs, tmp_path):
    import json

    from rediffuser.cli import main

    diffuser_dir, value_dir, _ = hopper_runs
    out = tmp_path / "eval.json"
    argv = [
        "eval",
        "--checkpoint",
        str(diffuser_dir),
        "--env",
        "hopper",
        "--candidates",
        "2",
        "--value",
        str(value_dir),
    ]
    main(
        [
            *argv,
            "--episodes",
            "2",
            "--seeds",
            "0",
            "--out",
            str(out),
            "--no-progress",
            "--sampler",
            "ddim",
            "--sampling-steps",
            "2",
        ]
    )
    result = json.loads(out.read_text())
    seed = result["per_seed"][0]
    assert result["env"] == "Hopper-v4" and result["task"] == "hopper" and result["planner"]["guided"]
    assert seed["timing"]["decisions"] == sum(seed["lengths"])  # one decision per step of every episode
    assert seed["timing"]["planner_calls"] == max(seed["lengths"])  # the running episodes share one call per step
    assert np.isfinite(seed["executed_plan_value_mean"])  # the value of each executed plan, averaged
    assert [len(values) for values in seed["executed_values"]] == seed["lengths"]  # and per step of each episode
    assert "executed_confidences" not in seed  # the Diffuser has no confidence model
    assert result["planner"]["guide"] == {"scale": 0.1, "n_guide_steps": 2, "t_stopgrad": 2, "scale_by_variance": True}
    assert len(seed["raw_returns"]) == 2 and (tmp_path / "eval.png").stat().st_size > 0  # Figure 5


def test_locomotion_decisions_are_the_value_best_samples_at_reset_states(hopper_runs):
    from rediffuser.confidence import collect_decisions
    from rediffuser.envs.locomotion import LocomotionEpisodes
    from rediffuser.evaluation.loading import build_planner

    diffuser_dir, value_dir, _ = hopper_runs
    guided = build_planner(
        "diffuser", diffuser_dir, "hopper", torch.device("cpu"), PlannerOptions(candidates=4, value=value_dir)
    )
    decisions = collect_decisions(guided, "hopper", 6, 4, 2, torch.Generator().manual_seed(3), False, keep=2)
    assert decisions.states.shape == (6, 8, 11) and decisions.targets is None and decisions.samples_per_condition == 2
    assert decisions.info["collector"] == "value_top_k" and decisions.layout == "last_state"
    resets = LocomotionEpisodes("hopper", 3, reset_seed=0).observations
    assert np.abs(decisions.starts[:, 0] - resets[:, 0]).max() < 0.02  # torso heights of fresh resets
    np.testing.assert_allclose(decisions.states[:, 0], np.repeat(decisions.starts, 2, axis=0), atol=1e-4)
    again = collect_decisions(guided, "hopper", 6, 4, 2, torch.Generator().manual_seed(3), False, keep=2)
    np.testing.assert_array_equal(again.states, decisions.states)
    unguided = build_planner("diffuser", diffuser_dir, "hopper", torch.device("cpu"), PlannerOptions(candidates=4))
    with pytest.raises(ConfigError, match="keeps the top decisions by value"):
        collect_decisions(unguided, "hopper", 4, 4, 2, progress=False)


def test_locomotion_decisions_at_given_start_states_answer_those_states(hopper_runs):
    from rediffuser.confidence import collect_decisions
    from rediffuser.confidence.decisions import dataset_states
    from rediffuser.evaluation.loading import build_planner

    diffuser_dir, value_dir, _ = hopper_runs
    guided = build_planner(
        "diffuser", diffuser_dir, "hopper", torch.device("cpu"), PlannerOptions(candidates=4, value=value_dir)
    )
    pool = np.random.default_rng(0).normal(size=(50, 11)).astype(np.float32)
    starts = dataset_states(pool, 3, torch.Generator().manual_seed(1))
    assert starts.shape == (3, 11) and all(any(np.array_equal(s, row) for row in pool) for s in starts)
    assert len({tuple(s) for s in starts}) == 3  # without replacement
    np.testing.assert_array_equal(dataset_states(pool, 3, torch.Generator().manual_seed(1)), starts)
    decisions = collect_decisions(
        guided, "hopper", 6, 4, 2, torch.Generator().manual_seed(3), False, keep=2, starts=starts, starts_from="dataset"
    )
    np.testing.assert_array_equal(decisions.starts, starts)
    np.testing.assert_allclose(decisions.states[:, 0], np.repeat(starts, 2, axis=0), atol=1e-4)  # inpainted
    assert decisions.info["starts_from"] == "dataset"
    with pytest.raises(ConfigError, match=r"finite \[3, 11\] array"):
        collect_decisions(guided, "hopper", 6, 4, 2, progress=False, keep=2, starts=starts[:2])
    with pytest.raises(ConfigError, match="cannot draw 51 start states"):
        dataset_states(pool, 51, torch.Generator())


def test_decisions_collect_cli_at_dataset_states_checks_the_data(hopper_runs, tmp_path, capsys):
    from rediffuser.cli import main
    from rediffuser.confidence import DecisionSet
    from rediffuser.data.hdf5 import save_d4rl

    diffuser_dir, value_dir, data = hopper_runs
    path = save_d4rl(tmp_path / "synthetic-hopper.hdf5", data)
    args = ["decisions", "collect", "--checkpoint", str(diffuser_dir), "--value", str(value_dir), "--n", "6",
            "--samples-per-condition", "4", "--keep", "2", "--sampler", "ddim", "--sampling-steps", "2",
            "--states", "dataset", "--no-progress"]  # fmt: skip
    main([*args, "--dataset", str(path), "--out", str(tmp_path / "d.safetensors")])
    decisions = DecisionSet.load(tmp_path / "d.safetensors")
    assert decisions.info["starts_from"] == "dataset" and len(decisions) == 6
    assert all(any(np.allclose(s, row) for row in data.observations) for s in decisions.starts)  # dataset states
    other = save_d4rl(tmp_path / "other.hdf5", locomotion_like(n_episodes=3, max_length=40, seed=5))
    with pytest.raises(SystemExit) as refused:
        main([*args, "--dataset", str(other), "--out", str(tmp_path / "e.safetensors")])
    assert refused.value.code == 2 and "trained on dataset 'synthetic-hopper'" in capsys.readouterr().err
    assert not (tmp_path / "e.safetensors").exists()


def test_published_planning_settings_follow_the_dataset():
    from rediffuser.planning.options import GuideOptions, PlannerOptions
    from rediffuser.tasks import dataset_level

    assert dataset_level("hopper-medium-replay-v2") == "medium-replay"
    assert dataset_level("/data/hopper_medium_expert-v2.hdf5") == "medium-expert"
    assert dataset_level("minari:mujoco/walker2d/medium-v0") == "medium" and dataset_level("maze2d-umaze-v1") is None
    embedded = PlannerOptions(value="v").resolved(get_task("hopper"), "hopper-medium-v2", confidence_planner=True)
    assert (embedded.top_k, embedded.beta, embedded.selection, embedded.samples_per_horizon) == (2, 0.4, "guidance", 64)
    assert (embedded.guide.scale, embedded.guide.t_stopgrad) == (0.1, 2)
    replay = PlannerOptions(value="v").resolved(get_task("hopper"), "hopper-medium-replay-v2", confidence_planner=True)
    assert (replay.top_k, replay.beta, replay.guide.scale) == (2, 0.8, 1.0)
    cheetah = PlannerOptions(value="v").resolved(get_task("halfcheetah"), "halfcheetah-expert-v2")
    assert (cheetah.guide.scale, cheetah.guide.t_stopgrad, cheetah.top_k) == (0.001, 4, None)  # Diffuser: no top k
    walker = get_task("walker2d").planning_defaults("walker2d-medium-expert-v2")
    assert (walker.top_k, walker.scaling, walker.guide_scale) == (8, 0.2, 0.1)
    chosen = PlannerOptions(value="v", top_k=3, beta=1.5, guide=GuideOptions(scale=0.5), selection="reference-softmax")
    mine = chosen.resolved(get_task("hopper"), "hopper-medium-v2", confidence_planner=True)
    assert (mine.top_k, mine.beta, mine.guide.scale, mine.selection) == (3, 1.5, 0.5, "reference-softmax")
    maze = PlannerOptions().resolved(get_task("maze2d-umaze"), "maze2d-umaze-v1", confidence_planner=True)
    assert (maze.top_k, maze.beta, maze.selection, maze.samples_per_horizon) == (None, None, "reference", 16)
    kuka = PlannerOptions().resolved(get_task("kuka"), "kuka-stacking", confidence_planner=True)
    assert (kuka.selection, kuka.samples_per_horizon) == ("reference-softmax", 8)
    unguided = PlannerOptions().resolved(get_task("hopper"), "hopper-medium-v2", confidence_planner=True)
    assert unguided.top_k is None and unguided.beta is None  # no value model: nothing to rank by


def test_the_expected_action_averages_the_top_k_under_the_confidence(hopper_runs, tmp_path):
    guided, confidence, value_dir, data = _guided_with_confidence(hopper_runs, tmp_path)
    options = PlannerOptions(value=value_dir, samples_per_horizon=8, top_k=3, beta=0.5)
    drawn = ReDiffuserPlanner(guided, confidence, options)
    expected = ReDiffuserPlanner(guided, confidence, options.with_(expected_action=True))
    assert expected.describe()["expected_action"] and "expected_action" not in drawn.describe()
    proposals = drawn.propose(data.observations[:4], None, torch.Generator().manual_seed(0))
    one = drawn.choose(proposals, torch.Generator().manual_seed(1))
    other = expected.choose(proposals, torch.Generator().manual_seed(1))
    action_dim = guided.diffusion.action_dim
    for episode, (a, b) in enumerate(zip(one, other, strict=True)):
        top = np.argsort(-proposals.values[0][episode], kind="stable")[:3]
        weights = np.exp(-0.5 * proposals.distances[episode, 0, top])
        first = proposals.candidates[0][episode, top, 0, :action_dim]
        np.testing.assert_allclose(b.actions[0], weights @ first / weights.sum(), rtol=1e-5, atol=1e-6)
        assert a.chosen == b.chosen and a.confidence == b.confidence  # the same draw, its states and confidence
        np.testing.assert_array_equal(a.actions[1:], b.actions[1:])
        np.testing.assert_array_equal(a.observations, b.observations)
        assert b.info["expected_action"] and not a.info["expected_action"]
        assert not np.allclose(a.actions[0], b.actions[0])
    familiar = expected.choose(proposals, torch.Generator().manual_seed(1), beta=1e9)
    for episode, plan in enumerate(familiar):  # a large scaling: the most familiar candidate's own action
        np.testing.assert_allclose(plan.actions[0], proposals.candidates[0][episode, plan.chosen, 0, :action_dim])


def test_value_embedded_selection_between_uniform_and_most_familiar(hopper_runs, tmp_path):
    guided, confidence, value_dir, data = _guided_with_confidence(hopper_runs, tmp_path)
    options = PlannerOptions(value=value_dir, samples_per_horizon=8, top_k=3, beta=1.0)
    planner = ReDiffuserPlanner(guided, confidence, options)
    assert planner.rule.name == "guidance"  # locomotion's rule: softmax(-scaling d) over the top k
    proposals = planner.propose(data.observations[:4], None, torch.Generator().manual_seed(0))
    top = [set(np.argsort(-values, kind="stable")[:3]) for values in proposals.values[0]]
    familiar = planner.choose(proposals, torch.Generator().manual_seed(1), beta=1e9)
    for episode, plan in enumerate(familiar):  # a large scaling: the most familiar of the top k
        distances = proposals.distances[episode, 0]
        assert plan.chosen == min(top[episode], key=lambda k: distances[k])
    picks = [
        [plan.chosen for plan in planner.choose(proposals, torch.Generator().manual_seed(s), beta=1e-12)]
        for s in range(60)
    ]
    for episode in range(4):  # a vanishing scaling: uniform over the top k, never outside it
        counts = np.bincount([row[episode] for row in picks], minlength=8)
        assert set(np.flatnonzero(counts)) == top[episode] and counts.max() <= 35
    plain = guided.plan(data.observations[:4], None, torch.Generator().manual_seed(5))
    zero = ReDiffuserPlanner(guided, confidence, options.with_(beta=0.0))
    same = zero.plan(data.observations[:4], None, torch.Generator().manual_seed(5))
    for a, b in zip(plain, same, strict=True):  # beta = 0 is the Diffuser, exactly, only annotated
        np.testing.assert_array_equal(a.candidates, b.candidates)
        assert a.chosen == b.chosen and b.confidence is not None


def test_the_shipped_hopper_models_load_by_name_and_pair():
    from rediffuser.evaluation.loading import build_planner
    from rediffuser.training.checkpoint import resolve_checkpoint_dir

    folder = resolve_checkpoint_dir("shipped:hopper-medium-quick-diffuser")
    assert folder.name == "hopper-medium-quick-diffuser" and (folder / "README.md").exists()
    options = PlannerOptions(candidates=4, value="shipped:hopper-medium-quick-value", sampler="ddim", steps=2)
    planner = build_planner("diffuser", "shipped:hopper-medium-quick-diffuser", "hopper", torch.device("cpu"), options)
    plans = planner.plan(np.zeros((2, 11)) + 1.25 * np.eye(11)[0], None, torch.Generator().manual_seed(0))
    assert plans[0].actions.shape == (32, 3) and plans[0].values.shape == (4,)
    rediffuser = build_planner(  # the shipped confidence model was trained on this Diffuser's decisions
        "rediffuser",
        "shipped:hopper-medium-quick-diffuser",
        "hopper",
        torch.device("cpu"),
        options.with_(confidence="shipped:hopper-medium-quick-confidence", top_k=2),
    )
    chosen = rediffuser.plan(np.zeros((2, 11)) + 1.25 * np.eye(11)[0], None, torch.Generator().manual_seed(0))
    assert all(plan.confidence <= 0 for plan in chosen)
    with pytest.raises(CheckpointError, match="no shipped checkpoint 'nothing'"):
        resolve_checkpoint_dir("shipped:nothing")


def test_every_bf16_check_names_a_committed_comparison_that_passed():
    import json
    from pathlib import Path

    from rediffuser.tasks import get_task, task_names

    root = Path(__file__).resolve().parents[1]
    named = 0
    for task in map(get_task, task_names()):
        for use, file in task.bf16_checks.items():
            assert use in ("planning", "training"), (task.name, use)
            payload = json.loads((root / file).read_text())
            rows = payload.get("comparisons") or [payload["comparison"]]
            assert all(row["within_tolerance"] for row in rows), (task.name, file)
            named += 1
    assert named >= 1
