"""One rollout harness for every planner and task: seeds x episodes in lockstep, the task's control scheme.

Control schemes (:class:`~rediffuser.tasks.ControlScheme`):

* ``plan_once`` (Maze2D, as Diffuser and ReDiffuser evaluate it): plan at t = 0 from the observation (to the goal),
  then follow the plan for the whole episode with the environment's controller (``batch.follow``);
* ``replan`` (locomotion): plan at every step for the episodes still running and execute each plan's first action;
* ``stages`` (KUKA): ``stages`` rounds of plan-and-execute, each executing the whole plan.

Under ``replan``, :class:`Execution` may run more than the first action of a plan before the next decision: up to
``actions`` of them, and with ``min_confidence`` only while the confidence of the rest of the plan, re-scored from
the state actually reached, stays at or above it (confidence-gated execution; the paper's appendix reports that
executing plans sequentially without a gate fails on locomotion).

Each seed's episodes share one planner call per decision, and every episode draws its noise from its own random
stream (:class:`~rediffuser.randomness.EpisodeStreams`, seeded from the evaluation seed and the episode's index),
so an episode's result is reproducible from (planner, environment, seed, episode) and does not depend on which
other episodes share its calls.
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from rediffuser._io import atomic_path
from rediffuser.envs.batch import EpisodeBatch
from rediffuser.errors import ConfigError
from rediffuser.evaluation.results import check_protocol, summarize_seeds
from rediffuser.evaluation.seed_files import SeedFiles
from rediffuser.planning.base import Plan, Planner
from rediffuser.randomness import EpisodeStreams
from rediffuser.tasks import ControlScheme, Task, task_of_env
from rediffuser.training.trainer import distributed_failure, distributed_rank, distributed_timeout


def plan_actions(batch: EpisodeBatch, plans: list[Plan], t: int) -> np.ndarray:
    """The actions that execute step ``t`` of each plan: the environment's controller when it has one (Maze2D
    follows planned states), else the planned actions (the last one once a plan is used up)."""
    follow = getattr(batch, "follow", None)
    if follow is not None:
        return np.asarray(follow(plans, t))
    return np.stack([plan.actions[min(t, len(plan.actions) - 1)] for plan in plans])


def follow_plans(batch: EpisodeBatch, plans: list[Plan]) -> None:
    """Plan once and follow: execute ``plans`` (one per episode) for the batch's whole episode length."""
    rows = np.arange(len(plans))
    for t in range(batch.max_steps):
        batch.step(rows, plan_actions(batch, plans, t))


@dataclass(frozen=True)
class Execution:
    """How many planned actions run per decision under ``replan`` control.

    Args:
        actions: the most actions executed from one plan before replanning (1: replan at every step, the paper's
            protocol).
        min_confidence: after a plan's first action, execute its next one only while the confidence of
            ``[state reached, rest of the plan]`` is at least this (``None``: no gate, ``actions`` open-loop steps).
            Needs a planner with a confidence model (``confidence_of``).
    """

    actions: int = 1
    min_confidence: float | None = None

    def __post_init__(self) -> None:
        if self.actions < 1:
            raise ConfigError(f"--execute-actions must be at least 1, got {self.actions}")
        if self.min_confidence is not None and self.actions == 1:
            raise ConfigError("--gate-confidence gates plans of several actions: add --execute-actions K with K > 1")
        if self.min_confidence is not None and not np.isfinite(self.min_confidence):
            raise ConfigError(f"--gate-confidence must be a finite confidence (c <= 0), got {self.min_confidence}")

    def describe(self) -> dict[str, Any]:
        return {"actions": self.actions, "min_confidence": self.min_confidence}


def check_execution(execution: Execution, control: ControlScheme, has_confidence: bool) -> None:
    """Refuse an :class:`Execution` that the task's control scheme or the planner cannot run."""
    if execution != Execution() and control.kind != "replan":
        raise ConfigError(
            f"--execute-actions / --gate-confidence apply to tasks that replan at every step; this task's control "
            f"is '{control.kind}'"
        )
    if execution.min_confidence is not None and not has_confidence:
        raise ConfigError("--gate-confidence re-scores plans with a confidence model: use --planner rediffuser")


def confident_rows(planner: Planner, batch: EpisodeBatch, rows: np.ndarray, plans: list[Plan], steps: np.ndarray,
                   threshold: float) -> np.ndarray:  # fmt: skip
    """Which of ``rows`` may execute the next action of their plan: the confidence of the remaining plan, its
    planned state at the current step replaced by the state reached, is at least ``threshold``."""
    rest = []
    for row, plan, step in zip(rows, plans, steps, strict=True):
        rest.append(np.concatenate([batch.observations[row][None], plan.observations[step + 1 :]]))
    return np.asarray(planner.confidence_of(rest)) >= threshold  # type: ignore[attr-defined]


def run_replanning(
    decide: _Decisions, planner: Planner, batch: EpisodeBatch, execution: Execution, progress: str | None = None
) -> int:
    """``replan`` control under ``execution``: every running episode whose plan is used up (or not confident
    enough) gets a new one in one batched call, then every running episode executes its plan's next action.
    Returns the environment steps taken; the gate's scoring time goes to ``decide.gate_seconds``. ``progress``
    labels a bar of the episodes' steps (None: no bar)."""
    episodes = len(batch.running)
    current: list[Plan | None] = [None] * episodes
    executed = np.zeros(episodes, dtype=np.int64)  # actions executed from the current plan
    steps = 0
    with tqdm(
        total=getattr(batch, "max_steps", None), desc=progress, unit="step", disable=progress is None, leave=False
    ) as bar:
        while batch.running.any():
            rows = np.flatnonzero(batch.running)
            limit = np.array(
                [0 if current[r] is None else min(execution.actions, len(current[r].actions)) for r in rows]
            )
            keep = executed[rows] < limit
            if execution.min_confidence is not None and keep.any():
                kept = rows[keep]
                plans = [current[r] for r in kept]
                began = time.perf_counter()
                keep[keep] = confident_rows(planner, batch, kept, plans, executed[kept], execution.min_confidence)
                decide.gate_seconds += time.perf_counter() - began
            due = rows[~keep]
            if due.size:
                for row, plan in zip(due, decide(due), strict=True):
                    current[row], executed[row] = plan, 0
            batch.step(rows, np.stack([current[r].actions[executed[r]] for r in rows]))
            executed[rows] += 1
            steps += rows.size
            bar.update(1)
            bar.set_postfix(running=int(batch.running.sum()), refresh=False)
        bar.refresh()  # the final count, also when every step came within tqdm's refresh interval (a fast run)
    return steps


def step_timing(steps: int, decisions: int, plan_seconds: float, gate_seconds: float) -> dict[str, Any]:
    """Compute per environment step under ``replan`` control: planner calls plus the gate's re-scoring."""
    return {
        "steps": steps,
        "gate_seconds": gate_seconds,
        "decisions_per_step": decisions / max(steps, 1),
        "seconds_per_step": (plan_seconds + gate_seconds) / max(steps, 1),
    }


def scoring_timing(scoring_seconds: float, plan_seconds: float) -> dict[str, Any]:
    """The confidence scoring's time inside the planner calls and its share of them."""
    return {"scoring_seconds": scoring_seconds, "scoring_share": scoring_seconds / max(plan_seconds, 1e-12)}


class _Decisions:
    """Counts and times the planner calls of one seed, and keeps every executed plan's value and confidence per
    episode (in decision order), where the planner gives them."""

    def __init__(self, planner: Planner, batch: EpisodeBatch, random: EpisodeStreams | torch.Generator) -> None:
        self.planner, self.batch, self.random = planner, batch, random
        self.seconds, self.count, self.calls = 0.0, 0, 0
        self.scoring_seconds: float | None = None  # the confidence scoring inside the calls, where planners time it
        self.steps: int | None = None  # environment steps, where the control scheme counts them (replan)
        self.gate_seconds = 0.0  # re-scoring plans between decisions (confidence-gated execution)
        self.first: list[Plan] | None = None
        self.values: list[float] = []  # the executed (chosen) plan's value, per decision, where guided
        episodes = len(batch.running)
        self.per_episode_values: list[list[float]] = [[] for _ in range(episodes)]
        self.per_episode_confidences: list[list[float]] = [[] for _ in range(episodes)]

    def __call__(self, rows: np.ndarray) -> list[Plan]:
        goals = None if self.batch.goals is None else self.batch.goals[rows]
        began = time.perf_counter()
        streams = self.random.view(rows) if isinstance(self.random, EpisodeStreams) else self.random
        plans = self.planner.plan(self.batch.observations[rows], goals, streams)
        self.seconds += time.perf_counter() - began
        self.count += len(rows)
        self.calls += 1
        scoring = [plan.info["scoring_seconds"] for plan in plans if "scoring_seconds" in plan.info]
        if scoring:
            self.scoring_seconds = (self.scoring_seconds or 0.0) + float(sum(scoring))
        for row, plan in zip(rows, plans, strict=True):
            if plan.values is not None:
                value = float(plan.values[plan.chosen])
                self.values.append(value)
                self.per_episode_values[row].append(round(value, 5))
            if plan.confidence is not None:
                self.per_episode_confidences[row].append(round(float(plan.confidence), 6))
        if self.first is None:
            self.first = plans
        return plans


def run_stages(decide: _Decisions, batch: EpisodeBatch, stages: int, progress: str | None = None) -> None:
    """The ``stages`` control: ``stages`` rounds of one plan per running episode, each executed to its end
    (``progress``: a bar of the rounds with this label)."""
    with tqdm(total=stages, desc=progress, unit="round", disable=progress is None, leave=False) as bar:
        for _ in range(stages):
            rows = np.flatnonzero(batch.running)
            if rows.size == 0:
                break
            plans = decide(rows)
            for t in range(max(plan.horizon for plan in plans) - 1):
                live = batch.running[rows]
                if not live.any():
                    break
                batch.step(rows[live], plan_actions(batch, [p for p, keep in zip(plans, live, strict=True) if keep], t))
            bar.update()
        bar.refresh()  # the final count, also for rounds faster than tqdm's refresh interval


def run_episodes(
    planner: Planner,
    batch: EpisodeBatch,
    control: ControlScheme,
    random: EpisodeStreams | torch.Generator,
    execution: Execution | None = None,
    progress: str | None = None,
) -> _Decisions:
    """Roll ``batch`` out under ``control`` (each episode's draws from its stream in ``random``, or every draw
    from one shared generator; ``execution`` and a ``progress`` bar's label for ``replan``); returns the
    planner-call record (first plans, count, seconds, environment steps)."""
    decide = _Decisions(planner, batch, random)
    execution = execution or Execution()
    check_execution(execution, control, hasattr(planner, "confidence_of"))
    if control.kind == "plan_once":
        follow_plans(batch, decide(np.arange(len(batch.running))))
    elif control.kind == "replan":
        decide.steps = run_replanning(decide, planner, batch, execution, progress)
    elif control.kind == "stages":
        run_stages(decide, batch, control.stages, progress)
    else:
        raise ConfigError(f"unknown control scheme '{control.kind}'; choose plan_once, replan or stages")
    return decide


def rollout_seed(
    planner: Planner,
    task: Task,
    env_name: str,
    episodes: int,
    seed: int,
    multi_task: bool = False,
    batch: EpisodeBatch | None = None,
    first: int = 0,
    execution: Execution | None = None,
    progress: str | None = None,
) -> tuple[dict[str, Any], list[Plan], EpisodeBatch]:
    """Run episodes ``first .. first + episodes - 1`` of one seed (the task's episode batch for them, or
    ``batch``; ``execution`` and ``progress`` as in :func:`run_episodes`); return the seed's results, the first
    decision's plans and the batch."""
    batch = task.make_episodes(env_name, episodes, seed, multi_task, first=first) if batch is None else batch
    streams = EpisodeStreams(seed, range(first, first + len(batch.running)))
    began = time.perf_counter()
    decisions = run_episodes(planner, batch, task.control, streams, execution, progress)
    first = decisions.first or []
    result = {"seed": seed, **batch.results()}
    result["plan_horizons"] = [plan.horizon for plan in first]
    result["confidences"] = [plan.confidence for plan in first]
    if decisions.values:
        result["executed_plan_value_mean"] = float(np.mean(decisions.values))
    if task.control.kind == "replan":  # one decision per step: the per-step record of every episode
        if decisions.values:
            result["executed_values"] = decisions.per_episode_values
        if any(decisions.per_episode_confidences):
            result["executed_confidences"] = decisions.per_episode_confidences
    result["timing"] = {
        "plan_seconds": decisions.seconds,
        "decisions": decisions.count,
        "planner_calls": decisions.calls,
        "seconds_per_decision": decisions.seconds / max(decisions.count, 1),
        "seconds_per_call": decisions.seconds / max(decisions.calls, 1),
        "seconds_per_episode": (time.perf_counter() - began) / episodes,
    }
    if decisions.scoring_seconds is not None:
        result["timing"] |= scoring_timing(decisions.scoring_seconds, decisions.seconds)
    if decisions.steps is not None:
        result["timing"] |= step_timing(decisions.steps, decisions.count, decisions.seconds, decisions.gate_seconds)
    return result, first, batch


def evaluate(
    planner: Planner,
    env_name: str,
    episodes: int,
    seeds: list[int],
    multi_task: bool = False,
    progress: bool = True,
    plot_path: str | Path | None = None,
    n_plot: int = 6,
    task: Task | None = None,
    execution: Execution | None = None,
    seed_files: SeedFiles | None = None,
) -> dict[str, Any]:
    """Evaluate ``planner`` on ``env_name`` over ``seeds`` x ``episodes``: per-seed and overall normalized score
    (mean, standard error and spread across seeds), success rates and time per decision; optionally a plot of
    the first seed's first decisions (where the environment draws one). With ``seed_files`` (one process only)
    every finished seed is kept there and a seed found there is read back instead of rolled out (resume)."""
    check_protocol(episodes, seeds)
    task = task or task_of_env(env_name)
    rank, world = distributed_rank()
    if seed_files is not None and world > 1:
        raise ConfigError("an evaluation resumes in one process: under torchrun, pass no seed files")
    plot_target = None
    if plot_path is not None and rank == 0:  # the first seed's plot: among the seed files when they are kept
        plot_target = seed_files.plot(seeds[0]) if seed_files is not None else Path(plot_path)
    per_seed, canonical_env = [], env_name
    for seed in tqdm(seeds, desc=f"eval {env_name}", disable=not progress or rank > 0):
        stored = None if seed_files is None else seed_files.load(seed)
        if stored is not None:
            result, canonical_env = stored
            per_seed.append(result)
            continue
        label = f"seed {seed}" if progress and rank == 0 else None
        result, plans, batch = rollout_shard(
            planner, task, env_name, episodes, seed, multi_task, execution=execution, progress=label
        )
        canonical_env = batch.env_name
        if seed == seeds[0] and plot_target is not None:  # made now, so that a resumed evaluation has it
            if seed_files is not None:
                seed_files.claim()
            _plot_first_decisions(planner, batch, plans, plot_target, n_plot, seed_files)
        if seed_files is not None:
            seed_files.store(seed, result, batch.env_name)
        per_seed.append(result)
    if plot_target is not None and seed_files is not None:
        if not plot_target.exists() and not seed_files.no_plot.exists():  # the first seed read back, unplotted
            count = min(n_plot, episodes)  # its first episodes again: the same plans (per-episode streams)
            _, plans, batch = rollout_seed(planner, task, env_name, count, seeds[0], multi_task, execution=execution)
            _plot_first_decisions(planner, batch, plans, plot_target, n_plot, seed_files)
        if plot_target.exists():
            with atomic_path(plot_path, suffix=Path(plot_path).suffix) as tmp:  # type: ignore[arg-type]
                shutil.copyfile(plot_target, tmp)
    overall = summarize_seeds([r["normalized_scores"] for r in per_seed])
    for rate in ("success_rate", "reached_rate", "plans_crossing_walls"):
        if rate in per_seed[0]:
            overall[rate] = float(np.mean([r[rate] for r in per_seed]))
    overall["raw_return_mean"] = float(np.mean([np.mean(r["raw_returns"]) for r in per_seed]))
    payload = {
        "env": canonical_env,
        "task": task.name,
        "multi_task": multi_task,
        "episodes": episodes,
        "seeds": list(seeds),
        "planner": planner.describe(),
        **({} if execution in (None, Execution()) else {"execution": execution.describe()}),
        "overall": overall,
        "per_seed": per_seed,
        "timing": {
            "seconds_per_decision": float(np.mean([r["timing"]["seconds_per_decision"] for r in per_seed])),
            "seconds_per_episode": float(np.mean([r["timing"]["seconds_per_episode"] for r in per_seed])),
        },
    }
    payload["timing"] |= _pooled_timing([r["timing"] for r in per_seed])
    diffuser = getattr(planner, "diffuser", planner)  # ReDiffuser plans through its Diffuser
    if getattr(diffuser, "conv_measured_ms", None) is not None:  # what --conv auto measured to choose
        payload["timing"]["conv_measured_ms"] = diffuser.conv_measured_ms
    if world > 1:
        payload["ranks"] = world
    return payload


def _plot_first_decisions(
    planner: Planner, batch: EpisodeBatch, plans: list[Plan], out: Path, n_plot: int, seed_files: SeedFiles | None
) -> None:
    """The plot of the first seed's first decisions (where the task draws one; else the seed files say so)."""
    from rediffuser.evaluation.plots import plot_rollout

    if plot_rollout(batch, plans, out, n_plot, planner.describe()["planner"]) is None and seed_files is not None:
        seed_files.no_plot.touch()


def rollout_shard(
    planner: Planner,
    task: Task,
    env_name: str,
    episodes: int,
    seed: int,
    multi_task: bool = False,
    make_batch: Callable[[int, int], EpisodeBatch] | None = None,
    execution: Execution | None = None,
    progress: str | None = None,
) -> tuple[dict[str, Any], list[Plan], EpisodeBatch]:
    """:func:`rollout_seed` of all ``episodes`` of ``seed``; under ``torchrun`` each rank runs its :func:`shard`
    and every rank gets the merged result (the plans and batch stay this rank's own). ``make_batch(first, count)``
    builds the episode batch when the task's default is not wanted; ``progress`` labels rank 0's step bar."""
    first, count = episode_shard(episodes)
    batch = None if make_batch is None else make_batch(first, count)
    progress = progress if distributed_rank()[0] == 0 else None
    result, plans, batch = rollout_seed(
        planner, task, env_name, count, seed, multi_task, batch=batch, first=first, execution=execution,
        progress=progress,
    )  # fmt: skip
    return (gather_shards(result, count) if count != episodes else result), plans, batch


def episode_shard(episodes: int) -> tuple[int, int]:
    """This rank's :func:`shard` of ``episodes`` (all of them outside ``torchrun``); refuses more ranks than
    episodes."""
    rank, world = distributed_rank()
    if world > episodes:
        raise ConfigError(f"{world} ranks for {episodes} episodes per seed: launch at most {episodes} processes")
    return shard(episodes, rank, world)


def shard(episodes: int, rank: int, world: int) -> tuple[int, int]:
    """The first episode and the number of episodes of rank ``rank``'s contiguous share (sizes differ by <= 1)."""
    base, extra = divmod(episodes, world)
    first = rank * base + min(rank, extra)
    return first, base + (1 if rank < extra else 0)


def gather_shards(result: dict[str, Any], episodes: int) -> dict[str, Any]:
    """All ranks' results of one seed, merged on every rank into what one process would have returned (the
    per-episode lists in episode order, means and rates weighted by episodes, counts summed, timing combined)."""
    parts: list[Any] = [None] * torch.distributed.get_world_size()
    try:
        torch.distributed.all_gather_object(parts, (result, episodes))
    except RuntimeError as error:
        raise distributed_failure("the episode results were not gathered", distributed_timeout(), error) from None
    return merge_shards(parts)


def merge_shards(parts: list[tuple[dict[str, Any], int]]) -> dict[str, Any]:
    """Merge ``(result, episodes)`` of consecutive shards of one seed (see :func:`gather_shards`)."""
    counts = np.array([n for _, n in parts], dtype=np.float64)
    results = [r for r, _ in parts]
    merged: dict[str, Any] = {}
    for key, value in results[0].items():
        values = [r[key] for r in results]
        if key == "timing":
            merged[key] = _merge_timing(values, counts)
        elif isinstance(value, dict):  # e.g. one result per planner variant: merged the same way
            merged[key] = merge_shards(list(zip(values, counts.astype(int).tolist(), strict=True)))
        elif isinstance(value, list) and all(len(v) == n for v, n in zip(values, counts, strict=True)):
            merged[key] = [item for v in values for item in v]
        elif key == "executed_plan_value_mean":  # a mean over decisions: weighted by decisions
            weights = np.array([r["timing"]["decisions"] for r in results], dtype=np.float64)
            merged[key] = float(np.dot(values, weights) / weights.sum())
        elif isinstance(value, float) and any(v != value for v in values):  # a mean or rate over episodes
            merged[key] = float(np.dot(values, counts) / counts.sum())
        elif isinstance(value, int) and not isinstance(value, bool) and key != "seed":  # a count
            merged[key] = int(sum(values))
        else:
            merged[key] = value
    return merged


def _pooled_timing(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """Step and scoring timings (where every part has them) pooled over seeds or ranks."""
    pooled: dict[str, Any] = {}
    seconds = sum(p["plan_seconds"] for p in parts)
    if all("scoring_seconds" in p for p in parts):
        pooled |= scoring_timing(sum(p["scoring_seconds"] for p in parts), seconds)
    if all("steps" in p for p in parts):
        total = (sum(p[key] for p in parts) for key in ("steps", "decisions", "plan_seconds", "gate_seconds"))
        pooled |= step_timing(*total)
    return pooled


def _merge_timing(parts: list[dict[str, Any]], counts: np.ndarray) -> dict[str, Any]:
    seconds = sum(p["plan_seconds"] for p in parts)
    decisions = sum(p["decisions"] for p in parts)
    calls = max(p["planner_calls"] for p in parts)
    return _pooled_timing(parts) | {
        "plan_seconds": seconds,
        "decisions": decisions,
        "planner_calls": calls,
        "seconds_per_decision": seconds / max(decisions, 1),
        "seconds_per_call": max(p["seconds_per_call"] for p in parts),
        "seconds_per_episode": float(np.dot([p["seconds_per_episode"] for p in parts], counts) / counts.sum()),
        "ranks": len(parts),
    }
