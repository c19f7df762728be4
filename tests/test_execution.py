"""Executing several actions per plan under ``replan`` control, with and without the confidence gate (issue 14)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rediffuser.errors import ConfigError
from rediffuser.evaluation.harness import Execution, rollout_seed, run_episodes
from rediffuser.planning.base import Plan
from rediffuser.randomness import EpisodeStreams
from rediffuser.tasks import get_task

from synthetic import SyntheticEpisodes

HORIZON = 4


class LoggedEpisodes(SyntheticEpisodes):
    """Synthetic hopper episodes that keep every executed action per episode."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.executed: list[list[float]] = [[] for _ in range(len(self.running))]

    def step(self, rows, actions) -> None:
        for row, action in zip(rows, actions, strict=True):
            self.executed[row].append(float(action[0]))
        super().step(rows, actions)


class LabelledPlanner:
    """Plan n (counted per call and row) has actions ``100 n + t`` at step t; ``confidence_of`` returns a fixed
    confidence and keeps what it was asked to score."""

    name = "labelled"

    def __init__(self, confidence: float | None = None) -> None:
        self.calls, self.confidence, self.scored = 0, confidence, []

    def plan(self, observations, goals, generator) -> list[Plan]:
        plans = []
        for row in observations:
            label = 100.0 * self.calls
            self.calls += 1
            actions = np.repeat((label + np.arange(HORIZON, dtype=np.float64))[:, None], 3, axis=1)
            states = np.tile(row, (HORIZON, 1)) + np.arange(HORIZON)[:, None]
            plans.append(Plan(states, actions, HORIZON, np.zeros((1, HORIZON, 14))))
        return plans

    def describe(self) -> dict:
        return {"planner": self.name}


class ScoringPlanner(LabelledPlanner):
    def confidence_of(self, states: list[np.ndarray]) -> np.ndarray:
        self.scored.extend(states)
        return np.full(len(states), self.confidence)


def _roll(planner, execution: Execution | None, episodes: int = 2) -> LoggedEpisodes:
    batch = LoggedEpisodes("hopper", episodes, seed=0)
    run_episodes(planner, batch, get_task("hopper").control, EpisodeStreams(0, range(episodes)), execution)
    return batch


def test_one_action_per_plan_replans_at_every_step():
    batch = _roll(LabelledPlanner(), Execution())
    assert [len(e) for e in batch.executed] == [5, 5]
    assert all(action % 100 == 0 for episode in batch.executed for action in episode)  # always the first action


def test_several_actions_run_in_plan_order_then_replan():
    planner = LabelledPlanner()
    batch = _roll(planner, Execution(actions=2), episodes=1)
    assert batch.executed == [[0.0, 1.0, 100.0, 101.0, 200.0]] and planner.calls == 3
    planner = LabelledPlanner()
    batch = _roll(planner, Execution(actions=10), episodes=1)  # never beyond the plan's horizon
    assert batch.executed == [[0.0, 1.0, 2.0, 3.0, 100.0]]


@pytest.mark.parametrize("confidence,expected_calls", [(-1.0, 5), (-0.1, 3)])
def test_the_gate_replans_when_the_rest_of_the_plan_is_unfamiliar(confidence, expected_calls):
    planner = ScoringPlanner(confidence)
    batch = _roll(planner, Execution(actions=2, min_confidence=-0.5), episodes=1)
    assert planner.calls == expected_calls and len(batch.executed[0]) == 5
    first = planner.scored[0]  # scored after the first action: the state reached, then planned states 2 and 3
    assert first.shape == (HORIZON - 1, 11)
    assert not np.array_equal(first[0], first[1] - 1)  # the reached state, not the planned one
    np.testing.assert_array_equal(first[1:], first[1][None] + np.arange(2)[:, None])


def test_rollout_reports_compute_per_step_and_bad_executions_are_refused():
    task = get_task("hopper")
    batch = LoggedEpisodes("hopper", 2, seed=0)
    result, _, _ = rollout_seed(LabelledPlanner(), task, "hopper", 2, 0, batch=batch, execution=Execution(2))
    assert result["timing"]["steps"] == 10 and result["timing"]["decisions"] == 6
    assert result["timing"]["decisions_per_step"] == pytest.approx(0.6)
    with pytest.raises(ConfigError, match="at least 1"):
        Execution(actions=0)
    with pytest.raises(ConfigError, match="add --execute-actions"):
        Execution(actions=1, min_confidence=-1.0)
    with pytest.raises(ConfigError, match="use --planner rediffuser"):
        _roll(LabelledPlanner(), Execution(actions=2, min_confidence=-1.0))
    maze = SyntheticEpisodes("maze2d-umaze", 1, seed=0)
    with pytest.raises(ConfigError, match="control is 'plan_once'"):
        run_episodes(LabelledPlanner(), maze, get_task("maze2d-umaze").control, torch.Generator(), Execution(2))


def test_step_time_counts_the_gate_and_the_scoring_share_is_pooled():
    task = get_task("hopper")

    class TimedScoring(ScoringPlanner):
        def plan(self, observations, goals, generator):
            plans = super().plan(observations, goals, generator)
            for plan in plans:
                plan.info["scoring_seconds"] = 0.25
            return plans

    batch = LoggedEpisodes("hopper", 2, seed=0)
    execution = Execution(actions=2, min_confidence=-0.5)
    result, _, _ = rollout_seed(TimedScoring(-0.1), task, "hopper", 2, 0, batch=batch, execution=execution)
    timing = result["timing"]
    assert timing["gate_seconds"] > 0 and timing["scoring_seconds"] == pytest.approx(0.25 * timing["decisions"])
    assert timing["seconds_per_step"] == pytest.approx((timing["plan_seconds"] + timing["gate_seconds"]) / 10)
    assert timing["scoring_share"] == pytest.approx(timing["scoring_seconds"] / timing["plan_seconds"])
    unscored, _, _ = rollout_seed(LabelledPlanner(), task, "hopper", 2, 0, batch=LoggedEpisodes("hopper", 2, seed=0))
    assert "scoring_share" not in unscored["timing"] and unscored["timing"]["gate_seconds"] == 0.0


def test_the_table_shows_compute_per_step_for_locomotion_only(capsys):
    from rediffuser.evaluation.results import print_table

    overall = {"seeds": 1, "mean": 50.0, "sem": 1.0, "std_across_seeds": 0.0, "success_rate": 1.0}
    base = {"env": "Hopper-v4", "planner": {"planner": "rediffuser"}, "episodes": 2, "overall": overall}
    stepped = base | {"timing": {"seconds_per_decision": 0.5, "decisions_per_step": 0.25, "seconds_per_step": 0.125}}
    print_table([stepped])
    printed = capsys.readouterr().out
    assert "ms / step" in printed and "0.25" in printed and "125" in printed
    print_table([stepped, base | {"timing": {"seconds_per_decision": 0.5}}])
    assert "ms / step" not in capsys.readouterr().out
