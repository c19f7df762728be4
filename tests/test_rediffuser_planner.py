"""Adaptive-horizon planning: Eq. 9, the selection rules, beta = 0 as Diffuser, batching, bad options."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rediffuser.confidence import collect_decisions, confidence_preset, train_confidence
from rediffuser.diffusion.gaussian import GaussianDiffusion
from rediffuser.errors import CheckpointError, ConfigError
from rediffuser.evaluation.loading import build_planner
from rediffuser.evaluation.maze2d import evaluate_maze2d
from rediffuser.planning import ReDiffuserPlanner, load_rediffuser_planner
from rediffuser.planning.options import PlannerOptions
from rediffuser.planning.rediffuser import expected_first_actions
from rediffuser.planning.selection import (
    GuidanceSelection,
    ReferenceSelection,
    confidence_discount,
    guidance,
    log_guidance,
    make_selection,
    sample_categorical,
)
from rediffuser.training.runs import load_diffusion_model
from tiny_models import straight_decisions, train_tiny_umaze

STARTS = np.array([[3.0, 1.0, 0.5, -0.5], [1.0, 3.0, 0.0, 0.0], [3.0, 3.0, -1.0, 0.2]])
GOALS = np.array([[1.0, 1.0, 0.0, 0.0], [3.0, 3.0, 0.0, 0.0], [1.0, 1.0, 0.0, 0.0]])


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """A tiny umaze Diffuser, its planner, and a confidence model trained on its decisions (saved)."""
    folder = tmp_path_factory.mktemp("planner")
    run = train_tiny_umaze(folder / "run")
    diffuser = build_planner("diffuser", run, "maze2d-umaze-v1", torch.device("cpu"))
    _, meta = load_diffusion_model(run)
    decisions = collect_decisions(
        diffuser, "maze2d-umaze", 64, 8, 8, torch.Generator().manual_seed(0), progress=False, source_meta=meta
    )
    confidence, _ = train_confidence(decisions, confidence_preset("tiny"), folder / "conf", progress=False)
    return run, diffuser, confidence, folder / "conf"


def _generator(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# -------------------------------------------------------------------------------------------- Eq. 9
def test_confidence_discount_and_guidance_follow_eq_9():
    np.testing.assert_allclose(confidence_discount(np.array([32, 64, 128]), 128, 0.5), [0.5, 0.5**0.5, 1.0])
    assert confidence_discount(32, 128, 0.0) == 1.0  # p = 0 treats horizons alike
    c, h = np.array([-0.5, -0.5]), np.array([64, 128])
    alpha = (h / 128) ** 0.4
    np.testing.assert_allclose(log_guidance(c, h, 128, 20.0, 0.4), 20.0 / alpha * c)
    np.testing.assert_allclose(guidance(c, h, 128, 20.0, 0.4), np.exp(20.0 / alpha * c))
    assert guidance(c, h, 128, 20.0, 0.4)[0] < guidance(c, h, 128, 20.0, 0.4)[1]  # shorter horizons doubted more
    np.testing.assert_allclose(guidance(c, h, 128, 0.0, 0.4), [1.0, 1.0])  # beta = 0: no guidance
    u = -c / alpha  # the reference's discounted distance: g = exp(-beta u)
    np.testing.assert_allclose(guidance(c, h, 128, 20.0, 0.4), np.exp(-20.0 * u))


# ------------------------------------------------------------------------------------ selection rules
U = np.array(
    [
        # horizons (longest first) x candidates
        [[0.9, 0.1, 0.8], [0.3, 0.4, 0.2], [0.5, 0.5, 0.5]],  # lowest mean: horizon 1; its best: candidate 2
        [[0.2, 0.2, 0.2], [0.2, 0.2, 0.2], [0.9, 0.0, 0.9]],  # tie of means 0 and 1 -> the longer; global min h2
    ]
)


def test_reference_rule_takes_the_best_candidate_of_the_horizon_with_the_lowest_mean():
    choice = ReferenceSelection(beta=20.0).select(U, _generator())
    assert choice.horizon_index.tolist() == [1, 0] and choice.candidate_index.tolist() == [2, 0]


def test_guidance_argmax_takes_the_lowest_u_over_all_horizons():
    choice = GuidanceSelection(beta=20.0, sample=False).select(U, _generator())
    assert choice.horizon_index.tolist() == [0, 2] and choice.candidate_index.tolist() == [1, 1]


def test_guidance_sampling_is_proportional_to_g():
    u = np.broadcast_to(np.array([[[0.0, 0.1]], [[0.05, 0.3]]]).reshape(1, 2, 2), (40_000, 2, 2))
    choice = GuidanceSelection(beta=10.0).select(u, _generator())
    flat = choice.horizon_index * 2 + choice.candidate_index
    frequencies = np.bincount(flat, minlength=4) / len(flat)
    g = np.exp(-10.0 * u[0].ravel())
    np.testing.assert_allclose(frequencies, g / g.sum(), atol=0.01)


def test_reference_softmax_samples_within_the_horizon_only():
    u = np.broadcast_to(np.array([[0.0, 0.1, 0.2], [5.0, 5.0, 5.0]]), (40_000, 2, 3))
    choice = ReferenceSelection(beta=10.0, softmax=True).select(u, _generator())
    assert (choice.horizon_index == 0).all()
    weights = np.exp(-10.0 * u[0, 0])
    frequencies = np.bincount(choice.candidate_index, minlength=3) / len(u)
    np.testing.assert_allclose(frequencies, weights / weights.sum(), atol=0.01)


def test_sample_categorical_inverts_the_cdf_and_rules_have_names():
    logits = np.log(np.array([[0.25, 0.25, 0.5]]))
    assert [int(sample_categorical(logits, np.array([d]))[0]) for d in (0.0, 0.24, 0.26, 0.49, 0.51, 0.999)] == [
        0,
        0,
        1,
        1,
        2,
        2,
    ]
    assert [make_selection(n, 1.0).name for n in ("reference", "reference-softmax", "guidance", "guidance-argmax")] == [
        "reference",
        "reference-softmax",
        "guidance",
        "guidance-argmax",
    ]
    with pytest.raises(ConfigError, match="unknown selection rule 'best'"):
        make_selection("best", 1.0)


def test_every_rule_states_the_probabilities_it_selects_with():
    one_hot = np.zeros_like(U)
    one_hot[0, 1, 2] = one_hot[1, 0, 0] = 1.0  # the reference rule's picks (above)
    np.testing.assert_array_equal(ReferenceSelection(beta=20.0).probabilities(U), one_hot)
    argmax = np.zeros_like(U)
    argmax[0, 0, 1] = argmax[1, 2, 1] = 1.0
    np.testing.assert_array_equal(GuidanceSelection(beta=20.0, sample=False).probabilities(U), argmax)
    g = np.exp(-10.0 * U.reshape(2, -1))
    np.testing.assert_allclose(
        GuidanceSelection(beta=10.0).probabilities(U), (g / g.sum(-1, keepdims=True)).reshape(U.shape)
    )
    within = np.exp(-10.0 * U[0, 1])
    softmax = ReferenceSelection(beta=10.0, softmax=True).probabilities(U)
    np.testing.assert_allclose(softmax[0, 1], within / within.sum())
    assert softmax[0, [0, 2]].sum() == 0.0  # only the horizon with the lowest mean u can be chosen
    unscored = np.array([[[0.1, np.inf, 0.3, np.inf]]])  # candidates outside the top k: never chosen
    for beta in (0.0, 2.0):
        weights = np.exp(-beta * np.array([0.1, 0.3]))
        np.testing.assert_allclose(
            GuidanceSelection(beta).probabilities(unscored)[0, 0], [weights[0], 0, weights[1], 0] / weights.sum()
        )


def test_expected_first_actions_average_under_the_probabilities():
    candidates = [np.arange(2 * 3 * 4 * 3, dtype=np.float32).reshape(2, 3, 4, 3), np.ones((2, 3, 2, 3), np.float32)]
    probabilities = np.zeros((2, 2, 3))
    probabilities[0, 0] = [0.5, 0.25, 0.25]
    probabilities[1, 1, 2] = 1.0
    actions = expected_first_actions(candidates, probabilities, action_dim=2)
    first = candidates[0][0, :, 0, :2]
    np.testing.assert_allclose(actions[0], 0.5 * first[0] + 0.25 * first[1] + 0.25 * first[2])
    np.testing.assert_array_equal(actions[1], [1.0, 1.0])  # one candidate for sure: its own first action
    assert actions.shape == (2, 2) and actions.dtype == np.float32


@pytest.mark.parametrize(
    "options,message",
    [
        ({"selection": "reference"}, "--selection reference picks one candidate for sure"),
        ({"selection": "guidance-argmax"}, "--selection guidance-argmax picks one candidate for sure"),
        ({"beta": 0.0}, "beta 0 is the plain Diffuser"),
    ],
)
def test_an_expected_action_that_would_change_nothing_is_refused(models, options, message):
    with pytest.raises(ConfigError, match=message):
        PlannerOptions(expected_action=True, **options)
    _, diffuser, confidence, _ = models
    with pytest.raises(ConfigError, match="picks one candidate for sure"):  # Maze2D's rule is the reference argmin
        ReDiffuserPlanner(diffuser, confidence, expected_action=True)
    run = models[0]
    with pytest.raises(ConfigError, match="which the diffuser planner does not make"):
        build_planner("diffuser", run, "maze2d-umaze-v1", torch.device("cpu"), PlannerOptions(expected_action=True))


# ----------------------------------------------------------------------------------------- the planner
def test_beta_zero_reproduces_diffuser_exactly(models):
    _, diffuser, confidence, _ = models
    expected = diffuser.plan(STARTS, GOALS, _generator(3))
    plans = ReDiffuserPlanner(diffuser, confidence, beta=0.0).plan(STARTS, GOALS, _generator(3))
    for plan, reference in zip(plans, expected, strict=True):
        assert np.array_equal(plan.observations, reference.observations)
        assert np.array_equal(plan.actions, reference.actions)
        assert np.array_equal(plan.candidates, reference.candidates)
        assert plan.horizon == 16 and plan.chosen == reference.chosen
        assert plan.confidence is not None and plan.confidence <= 0
        assert plan.info["horizons"] == [16]


def test_one_horizon_and_one_sample_is_diffuser_for_any_beta(models):
    """The random numbers go to the horizon-H call first, so its candidates are Diffuser's own."""
    _, diffuser, confidence, _ = models
    expected = diffuser.plan(STARTS, GOALS, _generator(5))
    planner = ReDiffuserPlanner(diffuser, confidence, horizon_gap=16, samples_per_horizon=1)
    for plan, reference in zip(planner.plan(STARTS, GOALS, _generator(5)), expected, strict=True):
        assert np.array_equal(plan.observations, reference.observations)


def test_adaptive_plans_are_batched_unpadded_and_annotated(models, monkeypatch):
    _, diffuser, confidence, _ = models
    planner = ReDiffuserPlanner(diffuser, confidence, p=0.2, horizon_gap=4, samples_per_horizon=4)
    calls = []
    original = GaussianDiffusion.sample

    def counting(self, conditions, *args, **kwargs):
        calls.append((next(iter(conditions.values())).shape[0], kwargs.get("horizon")))
        return original(self, conditions, *args, **kwargs)

    monkeypatch.setattr(GaussianDiffusion, "sample", counting)
    plans = planner.plan(STARTS, GOALS, _generator(0))
    assert calls == [(12, 16), (12, 12), (12, 8), (12, 4)]  # one call per horizon for all 3 episodes
    for plan, start, goal in zip(plans, STARTS, GOALS, strict=True):
        h = plan.horizon
        assert h in (4, 8, 12, 16) and plan.observations.shape == (h, 4) and plan.actions.shape == (h, 2)
        np.testing.assert_allclose(plan.observations[0], start, atol=1e-5)
        np.testing.assert_allclose(plan.observations[-1], goal, atol=1e-5)
        assert plan.candidates.shape == (4, h, 6) and plan.candidate_confidences.shape == (4,)
        assert plan.confidence == pytest.approx(plan.candidate_confidences.max())  # reference: lowest u
        mean_u = np.asarray(plan.info["mean_u"])
        assert plan.info["horizons"] == [16, 12, 8, 4] and mean_u.argmin() == [16, 12, 8, 4].index(h)
        alpha = np.asarray(plan.info["alpha"])
        np.testing.assert_allclose(mean_u, -np.asarray(plan.info["confidences"]).mean(axis=1) / alpha)
    again = planner.plan(STARTS, GOALS, _generator(0))
    assert all(np.array_equal(a.observations, b.observations) for a, b in zip(plans, again, strict=True))


def test_every_rule_plans_and_the_harness_follows_the_chosen_horizon(models):
    _, diffuser, confidence, _ = models
    for rule in ("reference", "reference-softmax", "guidance", "guidance-argmax"):
        planner = ReDiffuserPlanner(diffuser, confidence, horizon_gap=8, samples_per_horizon=2, selection=rule)
        for plan in planner.plan(STARTS, GOALS, _generator(1)):
            index = plan.info["horizons"].index(plan.horizon)
            u = -np.asarray(plan.info["confidences"]) / np.asarray(plan.info["alpha"])[:, None]  # [horizons, K]
            assert plan.observations.shape[0] == plan.horizon  # the chosen plan keeps its own length
            assert u[index, plan.chosen] == pytest.approx(-plan.confidence / plan.info["alpha"][index])
            if rule == "reference":  # lowest mean u across horizons, lowest u within
                assert index == int(np.argmin(u.mean(axis=1))) and plan.chosen == int(np.argmin(u[index]))
            if rule == "guidance-argmax":  # lowest u over every candidate of every horizon
                assert u[index, plan.chosen] == pytest.approx(u.min())
    result = evaluate_maze2d(planner, "maze2d-umaze-v1", episodes=2, seeds=[0], progress=False)
    assert set(result["per_seed"][0]["plan_horizons"]) <= {8, 16}
    assert all(c is not None and c <= 0 for c in result["per_seed"][0]["confidences"])
    described = result["planner"]
    assert described["planner"] == "rediffuser" and described["horizons"] == [16, 8]
    assert described["selection"] == {"rule": "guidance-argmax", "beta": 20.0} and described["p"] == 0.2


def test_loader_wires_a_saved_confidence_model(models):
    _, diffuser, confidence, folder = models
    planner = load_rediffuser_planner(diffuser, folder, "maze2d-umaze", samples_per_horizon=2)
    assert planner.horizon_gap == 4 and planner.horizons == [16, 12, 8, 4]  # the training gap by default
    inputs = np.zeros((2, 16, 4))
    assert np.array_equal(planner.confidence.score(inputs), confidence.score(inputs))
    with pytest.raises(CheckpointError, match="trained for 'maze2d-umaze', not for 'maze2d-large'"):
        load_rediffuser_planner(diffuser, folder, "maze2d-large")


@pytest.mark.parametrize(
    "options,error,message",
    [
        ({"beta": -1.0}, ConfigError, "beta (the confidence proportion of Eq. 9) must be a number >= 0, got -1.0"),
        ({"beta": float("nan")}, ConfigError, "must be a number >= 0"),
        ({"p": 1.5}, ConfigError, "must be in [0, 1], got 1.5"),
        ({"p": -0.1}, ConfigError, "must be in [0, 1], got -0.1"),
        ({"horizon_gap": 5}, ConfigError, "the horizon gap 5 does not divide the horizon 16"),
        ({"horizon_gap": 1}, ConfigError, "horizon gap 1 gives horizons the U-Net cannot plan"),
        ({"samples_per_horizon": 0}, ConfigError, "--samples-per-horizon must be at least 1"),
        ({"selection": "best"}, ConfigError, "unknown selection rule 'best'"),
    ],
)
def test_bad_options_are_refused(models, options, error, message):
    _, diffuser, confidence, _ = models
    with pytest.raises(error) as info:
        ReDiffuserPlanner(diffuser, confidence, **options)
    assert message in str(info.value)


def test_a_confidence_model_of_another_diffuser_or_horizon_is_refused(models):
    _, diffuser, confidence, _ = models
    other = straight_decisions(4, 16, 2)
    foreign, _ = train_confidence(other, confidence_preset("tiny"), progress=False)
    with pytest.raises(CheckpointError, match="comes from another Diffuser"):
        ReDiffuserPlanner(diffuser, foreign)
    longer = straight_decisions(4, 32, 2)
    longer.source = confidence.source
    mismatched, _ = train_confidence(longer, confidence_preset("tiny"), progress=False)
    with pytest.raises(CheckpointError, match="scores decisions of horizon 32, but the Diffuser plans 16 steps"):
        ReDiffuserPlanner(diffuser, mismatched)
    with pytest.raises(ConfigError, match="goal-conditioned"):
        ReDiffuserPlanner(diffuser, confidence).plan(STARTS, None, _generator())


def test_eval_cli_runs_the_rediffuser_planner(models, tmp_path, capsys):
    import json

    from rediffuser.cli import main

    run, _, _, confidence = models
    out = tmp_path / "r.json"
    base = [
        "eval",
        "--checkpoint",
        str(run),
        "--env",
        "maze2d-umaze-v1",
        "--episodes",
        "2",
        "--seeds",
        "0",
        "--out",
        str(out),
        "--no-progress",
        "--no-plot",
        "--planner",
        "rediffuser",
    ]
    main([*base, "--confidence", str(confidence), "--horizon-gap", "8", "--samples-per-horizon", "2"])
    result = json.loads(out.read_text())
    assert result["planner"]["planner"] == "rediffuser"
    assert all(c is not None and c <= 0 for c in result["per_seed"][0]["confidences"])
    assert set(result["per_seed"][0]["plan_horizons"]) <= {8, 16}
    out.unlink()
    with pytest.raises(SystemExit) as info:
        main(base)
    assert info.value.code == 2 and "pass --confidence" in capsys.readouterr().err
    assert not out.exists()


def test_one_set_of_proposals_serves_many_selection_settings(models):
    _, diffuser, confidence, _ = models
    planner = ReDiffuserPlanner(diffuser, confidence, p=0.2, horizon_gap=4, samples_per_horizon=4)
    direct = planner.plan(STARTS, GOALS, _generator(3))
    generator = _generator(3)
    proposals = planner.propose(STARTS, GOALS, generator)
    reused = planner.choose(proposals, generator)
    for a, b in zip(direct, reused, strict=True):
        assert np.array_equal(a.observations, b.observations) and a.horizon == b.horizon
    assert proposals.distances.shape == (3, 4, 4)
    flat = planner.choose(proposals, _generator(0), p=0.0, selection="guidance-argmax")
    best = proposals.distances.reshape(3, -1).argmin(axis=1)  # p = 0: no discount, lowest distance overall
    for episode, plan in enumerate(flat):
        assert planner.horizons.index(plan.horizon) * 4 + plan.chosen == best[episode]


def test_fallback_adds_candidates_only_for_low_confidence_decisions(models):
    from rediffuser.planning.fallback import ConfidenceFallback

    _, diffuser, confidence, _ = models
    planner = ReDiffuserPlanner(diffuser, confidence, p=0.2, horizon_gap=8, samples_per_horizon=2)
    never = ConfidenceFallback(planner, threshold=-np.inf, max_rounds=2).plan(STARTS, GOALS, _generator(4))
    plain = planner.plan(STARTS, GOALS, _generator(4))
    for a, b in zip(never, plain, strict=True):
        assert np.array_equal(a.observations, b.observations) and a.info["fallback_rounds"] == 0
        assert not a.info["low_confidence"]
    always = ConfidenceFallback(planner, threshold=1.0, max_rounds=2).plan(STARTS, GOALS, _generator(4))
    for plan in always:  # every c <= 0 < 1: two extra rounds, 3 x 2 candidates per horizon, still flagged
        assert plan.info["fallback_rounds"] == 2 and plan.info["low_confidence"]
        assert plan.candidates.shape[0] == 6
    middle = float(np.median([p.confidence for p in plain]))
    some = ConfidenceFallback(planner, threshold=middle, max_rounds=1).plan(STARTS, GOALS, _generator(4))
    for first, plan in zip(plain, some, strict=True):
        assert plan.info["fallback_rounds"] == int(first.confidence < middle)
        index = plan.info["horizons"].index(plan.horizon)
        chosen_u = -plan.confidence / plan.info["alpha"][index]
        assert chosen_u == pytest.approx(plan.info["min_u"][index])  # the best of the (enlarged) candidate set
        assert plan.candidates.shape[0] == (4 if first.confidence < middle else 2)


def test_auroc_and_reliability():
    from rediffuser.evaluation.calibration import auroc, calibration_report

    labels = np.array([0, 0, 1, 1], dtype=bool)
    assert auroc(np.array([0.1, 0.2, 0.8, 0.9]), labels) == 1.0
    assert auroc(np.array([0.9, 0.8, 0.2, 0.1]), labels) == 0.0
    assert auroc(np.array([0.5, 0.5, 0.5, 0.5]), labels) == 0.5
    assert auroc(np.array([0.1, 0.4, 0.35, 0.8]), labels) == 0.75
    assert auroc(np.ones(3), np.ones(3, dtype=bool)) is None
    report = calibration_report(np.linspace(-1, 0, 100), np.linspace(-1, 0, 100) > -0.3, n_bins=5)
    rates = [row["success_rate"] for row in report["bins"]]
    assert rates[0] == 0.0 and rates[-1] == 1.0 and sum(r["count"] for r in report["bins"]) == 100


def test_confidence_of_rescores_plans_as_the_planner_scored_them(models):
    _, diffuser, confidence, _ = models
    planner = ReDiffuserPlanner(diffuser, confidence, horizon_gap=8, samples_per_horizon=2)
    plans = planner.plan(STARTS, GOALS, _generator(2))
    rescored = planner.confidence_of([plan.observations for plan in plans])  # plans of horizons 8 and 16 alike
    np.testing.assert_allclose(rescored, [plan.confidence for plan in plans], rtol=1e-5, atol=1e-6)
    assert (planner.confidence_of([plans[0].observations[3:]]) <= 0).all()  # a shorter rest of a plan
    with pytest.raises(ConfigError, match="1 to 16 states"):
        planner.confidence_of([np.zeros((17, 4))])
