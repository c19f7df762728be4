"""ReDiffuser's confidence-guided planner (Sec. 3.3, Eq. 5 and 9), for every task.

For every episode and every horizon ``h`` of the task's horizon set (longest first: Maze2D ``H, H - gap, ...,
gap``; KUKA ``128, 120, ..., 96``; locomotion only ``H``) the Diffuser samples ``K`` plans conditioned on
``{0: s_0, h - 1: goal}`` (goal-conditioned tasks) or ``{0: s_0}``; each is padded to ``H`` and laid out as the
task's confidence function reads it (:func:`decision_inputs`); ``u = d / alpha(h)`` with ``alpha(h) = (h / H)^p``;
with a value model and ``top_k`` only the ``top_k`` candidates by value stay in the running (value-embedded
planning, Sec. 3.3.2), and only they are scored (the others' distance is ``inf``); a selection rule
(:mod:`rediffuser.planning.selection`) picks one plan per episode. The chosen plan keeps its own ``h`` states.

Batched: one model call per horizon plans for all N episodes at once.

Random numbers: the calls use the generator in the order ``H, H - gap, ..., gap``, then the selection rule draws
(only the softmax and guidance rules do). With ``beta = 0`` there is no confidence guidance, and the planner *is*
the wrapped Diffuser: it returns exactly what ``DiffuserPlanner.plan`` returns for the same generator state (the
horizon-H plan), only annotated with its confidence.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rediffuser.confidence.decisions import decision_inputs
from rediffuser.confidence.identity import diffuser_identity, require_same_diffuser
from rediffuser.confidence.rnd import ConfidenceModel, load_confidence_model
from rediffuser.diffusion.networks import check_horizon
from rediffuser.errors import CheckpointError, ConfigError
from rediffuser.hardware import autocast
from rediffuser.planning.base import Plan
from rediffuser.planning.diffuser import DiffuserPlanner
from rediffuser.planning.options import PlannerOptions
from rediffuser.planning.selection import check_expected_action, confidence_discount, make_selection
from rediffuser.tasks import get_task


def default_p(task: str) -> float:
    """The paper's ``p`` for a task (Maze2D 0.2 / 0.4 / 0.6, KUKA 0.8; 0 where there is one horizon)."""
    p = get_task(task).confidence.p
    return 0.0 if p is None else p


@dataclass
class Proposals:
    """Scored candidates of every horizon for a batch of episodes (the input of a selection rule).

    Attributes:
        candidates: per horizon (in :attr:`ReDiffuserPlanner.horizons` order) ``[N, K, h, A + O]``, unnormalized.
        values: per horizon ``[N, K]`` values when value-guided, else None.
        distances: RND distances ``d = -c`` ``[N, n horizons, K]``.
        seconds: sampling and scoring time per episode; scoring_seconds: the scoring part.
    """

    candidates: list[np.ndarray]
    values: list[np.ndarray | None]
    distances: np.ndarray
    seconds: float
    scoring_seconds: float


class ReDiffuserPlanner:
    """Confidence-guided planning with a Diffuser (adaptive horizons where the task has several).

    Args:
        diffuser: the Diffuser planner whose model samples (its sampler, steps, horizon ``H`` and value guide).
        confidence: the confidence model trained on that Diffuser's historical decisions of horizon ``H``.
        options: beta (Eq. 9, ``>= 0``; 0 = plain Diffuser), p (in [0, 1]; default the task's), the horizon gap
            (default: the gap the confidence model was trained with), K = ``samples_per_horizon``, the selection
            rule and ``top_k`` (see :class:`PlannerOptions`); keyword ``overrides`` replace single fields.

    Every :class:`Plan` holds the chosen horizon ``h`` (``plan.horizon``), its ``h`` planned states and actions
    (unpadded; with ``options.expected_action`` the first action is the average of every candidate's first action
    under the rule's probabilities, :func:`expected_first_actions`, while the states, the confidence and the draw
    stay the chosen candidate's), the ``K`` candidates of that horizon ``[K, h, A + O]`` with their confidences
    (``candidate_confidences``; ``-inf`` for a candidate outside the ``top_k``, which is never scored) and values,
    the chosen one's confidence ``c = -d`` (Eq. 7, not discounted), and in ``info`` the horizons tried,
    ``alpha(h)``, the mean (over the scored candidates) and minimum ``u`` per horizon and every candidate's
    confidence.

    Raises:
        ConfigError: an impossible option. CheckpointError: a confidence model of another Diffuser or horizon.
    """

    name = "rediffuser"

    def __init__(
        self,
        diffuser: DiffuserPlanner,
        confidence: ConfidenceModel,
        options: PlannerOptions | None = None,
        **overrides: Any,
    ) -> None:
        options = (options or PlannerOptions()).with_(**overrides) if overrides else (options or PlannerOptions())
        task = get_task(confidence.task)
        beta = task.confidence.beta if options.beta is None else options.beta
        p = default_p(task.name) if options.p is None else options.p
        if not (math.isfinite(beta) and beta >= 0):
            raise ConfigError(f"beta (the confidence proportion of Eq. 9) must be a number >= 0, got {beta}")
        if not 0.0 <= p <= 1.0:
            raise ConfigError(f"p (the power of the confidence discount alpha(h) = (h/H)^p) must be in [0, 1], got {p}")
        samples_per_horizon = options.samples_per_horizon or task.confidence.samples_per_horizon
        selection = options.selection or task.confidence.selection
        if options.top_k is not None and diffuser.guide is None:
            raise ConfigError("top_k ranks candidates by value: give the Diffuser planner a value guide (--value)")
        if options.top_k is not None and not 1 <= options.top_k <= samples_per_horizon:
            raise ConfigError(f"top_k must be in [1, {samples_per_horizon}] (the candidates), got {options.top_k}")
        horizon = diffuser.horizon
        if confidence.length != horizon:
            raise CheckpointError(
                f"the confidence model scores decisions of horizon {confidence.length}, but the Diffuser plans "
                f"{horizon} steps; train it on decisions of this Diffuser"
            )
        require_same_diffuser(confidence.source, diffuser_identity(diffuser.diffusion), "the confidence model")
        horizon_gap = options.horizon_gap
        if horizon_gap is None and diffuser.guide is not None:  # the value scores full-horizon plans only
            horizon_gap = horizon
        if horizon_gap is None:
            horizon_gap = int(confidence.info.get("horizon_gap", min(task.confidence.horizon_gap, horizon)))
        trained = confidence.info.get("horizons") or [None]
        shortest = trained[0] if task.confidence.min_horizon else None  # KUKA-like sets start where training did
        self.horizons = task.confidence.horizons(horizon, horizon_gap, shortest)[::-1]
        dim_mults = getattr(diffuser.diffusion.model, "dim_mults", None)
        for h in self.horizons if dim_mults is not None else ():
            try:
                check_horizon(h, dim_mults)
            except ConfigError as error:
                raise ConfigError(f"horizon gap {horizon_gap} gives horizons the U-Net cannot plan: {error}") from None
        if diffuser.guide is not None and len(self.horizons) > 1:
            raise ConfigError(
                f"the value model scores plans of horizon {horizon} only, but the horizons are {self.horizons}; "
                f"pass --horizon-gap {horizon} (one horizon) with --value"
            )
        self.task = task
        self.layout = task.confidence.layout
        self.diffuser = diffuser
        self.confidence = confidence
        self.options = options
        self.beta = float(beta)
        self.p = float(p)
        self.horizon = horizon
        self.horizon_gap = horizon_gap
        self.samples_per_horizon = samples_per_horizon
        self.top_k = options.top_k
        self.rule = make_selection(selection, self.beta)
        self.expected_action = options.expected_action
        if self.expected_action:
            check_expected_action(selection, self.beta)
        self.alpha = confidence_discount(np.asarray(self.horizons), horizon, self.p)
        self._sampler = DiffuserPlanner(
            diffuser.diffusion,
            diffuser.normalizer,
            n_candidates=self.samples_per_horizon,
            sampler=diffuser.sampler,
            steps=diffuser.steps,
            horizon=horizon,
            guide=diffuser.guide,
            precision=diffuser.precision,
            conv=diffuser.conv,
        )

    def describe(self) -> dict[str, Any]:
        return {
            "planner": self.name,
            "beta": self.beta,
            "p": self.p,
            "horizon": self.horizon,
            "horizon_gap": self.horizon_gap,
            "horizons": list(self.horizons),
            "samples_per_horizon": self.samples_per_horizon,
            "top_k": self.top_k,
            "selection": self.rule.describe(),
            **({"expected_action": True} if self.expected_action else {}),
            "sampler": self.diffuser.sampler,
            "steps": self.diffuser.steps or self.diffuser.diffusion.n_timesteps,
            "diffuser": self.diffuser.describe(),
            "confidence": self.confidence.describe(),
        }

    def distances(self, trajectories: np.ndarray) -> np.ndarray:
        """RND distance of unnormalized trajectories ``[..., h, A + O]`` (padded to ``H`` in the task's layout)."""
        states = trajectories[..., self.diffuser.diffusion.action_dim :]
        inputs = decision_inputs(states, self.horizon, self.layout).reshape(-1, self.horizon, states.shape[-1])
        with autocast(self.diffuser.precision, self.confidence.device):
            distances = self.confidence.distance(inputs)
        return distances.reshape(states.shape[:-2])

    def _score(self, candidates: np.ndarray, values: np.ndarray | None) -> np.ndarray:
        """RND distances ``[N, K]`` of candidates ``[N, K, h, A + O]``: all of them, or with ``top_k`` only the
        ``top_k`` highest-value ones of each episode (the only ones that can be chosen); ``inf`` for the rest."""
        if self.top_k is None or values is None or self.top_k == candidates.shape[1]:
            return self.distances(candidates)
        keep = top_k_mask([values], self.top_k)[:, 0]  # [N, K]
        distances = np.full(keep.shape, np.inf)
        distances[keep] = self.distances(candidates[keep])
        return distances

    def confidence_of(self, states: list[np.ndarray]) -> np.ndarray:
        """Confidence ``c = -d`` (Eq. 7) of state sequences ``[h_i, O]`` of any lengths ``h_i <= H``, each padded to
        ``H`` in the task's layout (as a plan of horizon ``h_i`` is): e.g. the rest of a plan being executed."""
        if any(len(s) > self.horizon or len(s) < 1 for s in states):
            raise ConfigError(f"confidence_of takes 1 to {self.horizon} states per sequence")
        inputs = np.stack([decision_inputs(np.asarray(s, np.float32), self.horizon, self.layout) for s in states])
        with autocast(self.diffuser.precision, self.confidence.device):
            return -self.confidence.distance(inputs)

    def plan(self, observations: np.ndarray, goals: np.ndarray | None, generator: torch.Generator) -> list[Plan]:
        """One plan per row of ``observations`` ``[N, O]``, towards ``goals`` ``[N, O]`` on goal-conditioned tasks."""
        goals = self._check_goals(goals)
        observations = np.atleast_2d(observations)
        if self.beta == 0:
            return self._plain_diffuser(observations, goals, generator, time.perf_counter())
        return self.choose(self.propose(observations, goals, generator), generator)

    def _check_goals(self, goals: np.ndarray | None) -> np.ndarray | None:
        if self.task.goal_conditioned and goals is None:
            raise ConfigError(f"{self.task.name} is goal-conditioned: give a goal state for every episode")
        if not self.task.goal_conditioned and goals is not None:
            raise ConfigError(f"{self.task.name} plans from the current state only: pass goals=None")
        return None if goals is None else np.atleast_2d(goals)

    def propose(self, observations: np.ndarray, goals: np.ndarray | None, generator: torch.Generator) -> Proposals:
        """Sample and score ``K`` candidates at every horizon for every episode (one model call per horizon).

        Selection settings (beta, p, rule) do not enter here, so one set of proposals can be chosen from under
        many settings (:meth:`choose`), which is how the ablations compare settings on the same samples.
        """
        began = time.perf_counter()
        observations, goals = np.atleast_2d(observations), self._check_goals(goals)
        n, k = len(observations), self.samples_per_horizon
        candidates, values, distances = [], [], []
        scoring = 0.0
        for h in self.horizons:
            result = self._sampler.sample(observations, goals, generator, horizon=h)
            trajectories = self._sampler.unnormalize(result.trajectories)
            candidates.append(trajectories.reshape(n, k, h, -1))
            values.append(None if result.values is None else result.values.detach().cpu().numpy().reshape(n, k))
            scored = time.perf_counter()
            distances.append(self._score(candidates[-1], values[-1]))
            scoring += time.perf_counter() - scored
        return Proposals(
            candidates=candidates,
            values=values,
            distances=np.stack(distances, axis=1),
            seconds=(time.perf_counter() - began) / n,
            scoring_seconds=scoring / n,
        )

    def choose(
        self,
        proposals: Proposals,
        generator: torch.Generator,
        beta: float | None = None,
        p: float | None = None,
        selection: str | None = None,
    ) -> list[Plan]:
        """Pick one candidate per episode from ``proposals`` (defaults: this planner's beta, p and rule); with
        ``expected_action`` the first action is averaged under the rule's probabilities at that beta and p."""
        began = time.perf_counter()
        beta = self.beta if beta is None else beta
        p = self.p if p is None else p
        rule = (
            self.rule if beta == self.beta and selection is None else make_selection(selection or self.rule.name, beta)
        )
        alpha = confidence_discount(np.asarray(self.horizons), self.horizon, p)
        action_dim = self.diffuser.diffusion.action_dim
        distance = proposals.distances  # [N, n horizons, K]
        u = distance / alpha[None, :, None]
        if self.top_k is not None:
            u = np.where(top_k_mask(proposals.values, self.top_k), u, np.inf)
        choice = rule.select(u, generator)
        executed = None
        if self.expected_action:
            executed = expected_first_actions(proposals.candidates, rule.probabilities(u), action_dim)
        seconds = proposals.seconds + (time.perf_counter() - began) / len(distance)
        plans = []
        for episode in range(len(distance)):
            h_index = int(choice.horizon_index[episode])
            chosen = int(choice.candidate_index[episode])
            group = proposals.candidates[h_index][episode]
            best = group[chosen]
            group_values = proposals.values[h_index]
            actions = best[:, :action_dim]
            if executed is not None:
                actions = actions.copy()
                actions[0] = executed[episode]
            plans.append(
                Plan(
                    observations=best[:, action_dim:],
                    actions=actions,
                    horizon=self.horizons[h_index],
                    candidates=group,
                    chosen=chosen,
                    values=None if group_values is None else group_values[episode],
                    confidence=float(-distance[episode, h_index, chosen]),
                    candidate_confidences=-distance[episode, h_index],
                    seconds=seconds,
                    info={
                        "horizons": list(self.horizons),
                        "alpha": alpha.tolist(),
                        "mean_u": finite_mean(u[episode]).tolist(),
                        "min_u": u[episode].min(axis=-1).tolist(),
                        "confidences": (-distance[episode]).tolist(),
                        "selection": rule.name,
                        "expected_action": executed is not None,
                        "scoring_seconds": proposals.scoring_seconds,
                    },
                )
            )
        return plans

    def _plain_diffuser(
        self, observations: np.ndarray, goals: np.ndarray | None, generator: torch.Generator, began: float
    ) -> list[Plan]:
        """``beta = 0``: the wrapped Diffuser's plans, unchanged, with their confidence recorded."""
        plans = self.diffuser.plan(observations, goals, generator)
        values = None if plans[0].values is None else np.stack([plan.values for plan in plans])
        distance = self._score(np.stack([plan.candidates for plan in plans]), values)
        for plan, row in zip(plans, distance, strict=True):  # a Diffuser that chose outside the top k (no value)
            if not np.isfinite(row[plan.chosen]):
                row[plan.chosen] = self.distances(plan.candidates[plan.chosen][None])[0]
        seconds = (time.perf_counter() - began) / len(plans)
        alpha = float(confidence_discount(self.horizon, self.horizon, self.p))
        for plan, row in zip(plans, distance, strict=True):
            plan.confidence = float(-row[plan.chosen])
            plan.candidate_confidences = -row
            plan.seconds = seconds
            plan.info.update(
                horizons=[self.horizon],
                alpha=[alpha],
                mean_u=[float(finite_mean(row) / alpha)],
                min_u=[float(row.min() / alpha)],
                confidences=[(-row).tolist()],
                selection="diffuser (beta = 0)",
            )
        return plans


def expected_first_actions(candidates: list[np.ndarray], probabilities: np.ndarray, action_dim: int) -> np.ndarray:
    """``[N, A]``: the first action of the candidates ``[N, K, h, A + O]`` of every horizon averaged under the
    selection probabilities ``[N, n horizons, K]`` (the expectation of the action Eq. 5's draw would execute; with
    value-embedded planning the mean of the top k weighted by Eq. 11's ``exp(-scaling d)``)."""
    first = np.stack([group[:, :, 0, :action_dim] for group in candidates], axis=1)  # [N, n horizons, K, A]
    return np.einsum("nhk,nhka->na", probabilities, first.astype(np.float64)).astype(first.dtype)


def finite_mean(u: np.ndarray) -> np.ndarray:
    """Mean over the last axis of the finite entries (the scored candidates; ``inf`` marks unscored ones)."""
    finite = np.isfinite(u)
    return np.where(finite, u, 0.0).sum(axis=-1) / np.maximum(finite.sum(axis=-1), 1)


def top_k_mask(values: list[np.ndarray | None], k: int) -> np.ndarray:
    """``[N, n horizons, K]`` True for the ``k`` highest-value candidates of each horizon (ties: the earlier)."""
    masks = []
    for group in values:
        if group is None:
            raise ConfigError("top_k needs the candidates' values: sample with a value guide")
        order = np.argsort(-group, axis=-1, kind="stable")[..., :k]
        mask = np.zeros(group.shape, dtype=bool)
        np.put_along_axis(mask, order, True, axis=-1)
        masks.append(mask)
    return np.stack(masks, axis=1)


def load_rediffuser_planner(
    diffuser: DiffuserPlanner,
    confidence: str | Path,
    task: str,
    options: PlannerOptions | None = None,
    **overrides: Any,
) -> ReDiffuserPlanner:
    """A :class:`ReDiffuserPlanner` over ``diffuser`` with the confidence checkpoint at ``confidence``.

    Refuses (:class:`CheckpointError`) a confidence model trained for another task than ``task`` or on another
    Diffuser's decisions; options as in :class:`ReDiffuserPlanner`.
    """
    model = load_confidence_model(confidence, diffuser.device, task=task, source=diffuser_identity(diffuser.diffusion))
    return ReDiffuserPlanner(diffuser, model, options, **overrides)
