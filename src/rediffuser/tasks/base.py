"""What a task is: every fact that generic code needs about one benchmark, in one frozen object.

A :class:`Task` names its sizes, datasets, environments, how windows are cut and normalised, how plans are
conditioned and executed, how its confidence function is laid out and trained, and the published numbers. Generic
modules (training, confidence, planning, evaluation) take a task and never test a task's name. Adding a benchmark
is a task file that calls :func:`register_task`, its environment (an episode batch, see
:mod:`rediffuser.envs.batch`) and its dataset generator.

The registry is the single source of these facts; it imports nothing heavier than the config classes, so every
other module may depend on it (the environment and the presets are reached through entry points, loaded on use).
"""

from __future__ import annotations

import importlib
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from rediffuser.config import DiffuserConfig, TrainConfig, ValueConfig
from rediffuser.errors import ConfigError

if TYPE_CHECKING:
    import torch

PRESETS = ("paper", "quick", "tiny")
Conditioning = Literal["goal", "first_state"]
ControlKind = Literal["plan_once", "replan", "stages"]
DecisionLayout = Literal["target_first", "last_state"]
Collector = Literal["random_boxes", "value_top_k", "chained"]


def horizon_set(min_horizon: int, max_horizon: int, gap: int) -> list[int]:
    """The horizons ``min, min + gap, ..., max`` of adaptive-horizon planning (Sec. 3.3.1).

    Maze2D uses ``horizon_set(gap, H, gap)`` (32, 64, ..., H); KUKA ``horizon_set(96, 128, 8)``. ``gap`` must
    divide ``max - min`` so that the full horizon is in the set.
    """
    if gap < 1 or (min_horizon == gap and max_horizon % gap):
        divisors = [d for d in range(2, max_horizon) if max_horizon % d == 0][-3:] or [max_horizon]
        raise ConfigError(
            f"the horizon gap {gap} does not divide the horizon {max_horizon}; choose a divisor of {max_horizon} "
            f"(e.g. {' or '.join(map(str, divisors))})"
        )
    if not 1 <= min_horizon <= max_horizon or (max_horizon - min_horizon) % gap:
        raise ConfigError(
            f"the horizons {min_horizon}..{max_horizon} in steps of {gap} do not end at {max_horizon}; choose a "
            f"minimum in [1, {max_horizon}] and a gap that divides {max_horizon} - minimum"
        )
    return list(range(min_horizon, max_horizon + 1, gap))


@dataclass(frozen=True)
class ControlScheme:
    """How plans turn into environment steps (the three schemes of the paper's experiments).

    ``plan_once``: plan at t = 0 and follow the plan for the whole episode (Maze2D). ``replan``: plan at every
    step and execute the plan's first action (locomotion). ``stages``: ``stages`` rounds of plan-and-execute, each
    executing the whole plan (KUKA: one pick-and-place per stage).
    """

    kind: ControlKind
    stages: int = 1


@dataclass(frozen=True)
class ConfidenceSpec:
    """How a task's confidence function reads decisions and how its historical decisions are collected.

    Attributes:
        architecture: the RND architecture's name in :data:`rediffuser.confidence.rnd.ARCHITECTURES`.
        output_dim: the paper's output size M of the RND networks.
        layout: ``target_first`` (Maze2D: the target moved to the front, shorter decisions padded with the
            target) or ``last_state`` (KUKA / locomotion: plan order, padded with the last state).
        horizon_gap: the default gap between the horizons of adaptive-horizon planning.
        min_horizon: the shortest horizon (``None``: the gap, as in Maze2D).
        collector: ``random_boxes`` (random starts and targets in :attr:`box`), ``value_top_k`` (value-guided
            samples at environment reset states, the top ``k`` by value) or ``chained`` (plans chained from the
            model's own samples).
        paper_decisions: the number of historical decisions in the paper's training set.
        box: ``(x range, y range)`` of random starts and targets (``random_boxes``).
        p: the paper's confidence-discount power of Eq. 9 (``None`` where the task has no horizon choice).
        beta: the paper's confidence proportion of Eq. 9 (Eq. 11's for value-embedded planning, where a dataset's
            :class:`PlanningDefaults` may set its own ``scaling``).
        selection: the selection rule the paper's planner uses (:mod:`rediffuser.planning.selection`).
        samples_per_horizon: K, candidates sampled per horizon and decision.
        chain_rounds: plans per pseudo-episode of the ``chained`` collector.
        samples_per_condition: plans sampled per condition when collecting decisions (``None``: K).
        chain_zero: state columns set to 0 when a plan's last state starts the next plan (``chained``).
    """

    architecture: str
    output_dim: int
    layout: DecisionLayout = "target_first"
    horizon_gap: int = 32
    min_horizon: int | None = None
    collector: Collector = "random_boxes"
    paper_decisions: int = 4096
    box: tuple[tuple[float, float], tuple[float, float]] | None = None
    p: float | None = None
    beta: float = 20.0
    selection: str = "reference"
    samples_per_horizon: int = 16
    chain_rounds: int = 3
    chain_zero: tuple[int, ...] = ()
    samples_per_condition: int | None = None

    @property
    def collect_samples(self) -> int:
        """Plans sampled per condition when collecting historical decisions."""
        return self.samples_per_condition or self.samples_per_horizon

    def horizons(self, horizon: int, gap: int | None = None, min_horizon: int | None = None) -> list[int]:
        """The horizon set for a Diffuser of horizon ``horizon`` (defaults: this task's gap and minimum)."""
        gap = self.horizon_gap if gap is None else gap
        low = min(min_horizon or self.min_horizon or gap, horizon)  # a short (test) Diffuser: its own horizon
        return horizon_set(low, horizon, gap)


@dataclass(frozen=True)
class PlanningDefaults:
    """The planning settings the published runs used on one dataset (the reference's per-dataset configs).

    Attributes:
        guide_scale / t_stopgrad: value-guidance step size and the diffusion step below which guidance stops.
        top_k / scaling: value-embedded planning (Sec. 3.3.2): keep the ``top_k`` candidates by value, pick one
            with probability ``softmax(-scaling * RND distance)`` (Eq. 11's ``beta``); ``None`` where unused.
    """

    guide_scale: float = 0.1
    t_stopgrad: int = 2
    top_k: int | None = None
    scaling: float | None = None


LEVEL_PATTERN = re.compile(r"medium[-_]expert|medium[-_]replay|medium|expert|random")


def dataset_level(dataset_name: str) -> str | None:
    """``medium``, ``medium-replay``, ``medium-expert``, ``expert`` or ``random`` in a dataset's name or path."""
    match = LEVEL_PATTERN.search(Path(str(dataset_name)).name.lower())
    return None if match is None else match.group(0).replace("_", "-")


@dataclass(frozen=True)
class Task:
    """One benchmark family member (``maze2d-umaze``, ``hopper``, ``kuka``, ...).

    Attributes:
        name: the task's name, as stored in checkpoints and decision files.
        family: ``maze2d``, ``locomotion`` or ``kuka`` (for grouping in docs and tables only).
        observation_dim / action_dim: the sizes of the ``[action, observation]`` rows the Diffuser models.
        env_ids: the environment names it is evaluated on (the first is the default).
        env_pattern: a regular expression that every accepted spelling of its environments matches in full.
        datasets: the dataset names the project's registry generates or loads for it.
        dataset_pattern: a regular expression that recognises its dataset file names.
        conditioning: ``goal`` (first and last state inpainted) or ``first_state`` (only the current state).
        control: how plans are executed in evaluation.
        confidence: the confidence function's layout and collection.
        published: the paper's scores, ``{"diffuser": ..., "rediffuser": ...}`` per setting.
        episodes: entry point ``module:callable`` of its episode batch (``(env, episodes, seed, multi_task,
            first=0)``; ``first`` is the index of the batch's first episode, for shards of a seed's episodes).
        presets: entry point ``module:callable`` of its Diffuser presets (``(task, preset) -> DiffuserConfig``).
        value_steps: value-function training steps per preset.
        fixed_goal: entry point ``module:callable`` of the task's fixed goal ``(x, y)`` (``(task) -> array``),
            where its datasets are re-segmented at the goal (Maze2D); ``None`` elsewhere.
        planning: per dataset level (``"*"``: every level) the published planning settings.
        bf16_checks: per use (``"planning"``, ``"training"``) the committed file whose fp32 / bf16 comparison on
            this task passed its bound; ``--precision auto`` picks bf16 for that use only where one is named.
    """

    name: str
    family: str
    observation_dim: int
    action_dim: int
    env_ids: tuple[str, ...]
    env_pattern: str
    datasets: tuple[str, ...]
    dataset_pattern: str
    conditioning: Conditioning
    control: ControlScheme
    confidence: ConfidenceSpec
    episodes: str
    presets: str
    published: Mapping[str, Mapping[str, float]] = field(default_factory=dict)
    value_steps: Mapping[str, int] = field(default_factory=lambda: {"paper": 200_000, "quick": 10_000, "tiny": 200})
    fixed_goal: str | None = None
    planning: Mapping[str, PlanningDefaults] = field(default_factory=dict)
    bf16_checks: Mapping[str, str] = field(default_factory=dict)

    def precision(self, precision: str, device: torch.device | str, use: str) -> str:
        """``fp32`` or ``bf16`` for ``precision`` when this task is planned (``use="planning"``) or trained
        (``"training"``): ``auto`` picks bf16 only on bf16 hardware and where :attr:`bf16_checks` names a check."""
        from rediffuser.hardware import resolve_precision

        return resolve_precision(precision, device, quality_checked=use in self.bf16_checks)

    def planning_defaults(self, dataset_name: str) -> PlanningDefaults:
        """The published planning settings for the dataset ``dataset_name`` (by its level; else the task's)."""
        level = dataset_level(dataset_name)
        return self.planning.get(level or "", self.planning.get("*", PlanningDefaults()))

    @property
    def goal_conditioned(self) -> bool:
        return self.conditioning == "goal"

    def diffuser_preset(self, preset: str) -> DiffuserConfig:
        """The Diffuser configuration of ``preset`` (``paper``, ``quick`` or ``tiny``)."""
        if preset not in PRESETS:
            raise ConfigError(f"unknown preset '{preset}'; choose one of {', '.join(PRESETS)}")
        config: DiffuserConfig = _entry_point(self.presets)(self, preset)
        return config

    def value_preset(self, preset: str) -> ValueConfig:
        """The value-function configuration of ``preset`` (the Diffuser's windows and schedule)."""
        base = self.diffuser_preset(preset)
        train = TrainConfig(**{**base.train.__dict__, "steps": self.value_steps[preset]})
        return ValueConfig(model=base.model, diffusion=base.diffusion, data=base.data, train=train)

    def goal(self) -> Any:
        """The task's fixed goal ``(x, y)`` (Maze2D's re-segmentation of its datasets), or None."""
        return None if self.fixed_goal is None else _entry_point(self.fixed_goal)(self)

    def make_episodes(self, env_name: str, episodes: int, seed: int, multi_task: bool = False, first: int = 0) -> Any:
        """A fresh episode batch of episodes ``first .. first + episodes - 1`` of evaluation seed ``seed``."""
        return _entry_point(self.episodes)(env_name, episodes, seed, multi_task, first=first)

    def require_dims(self, observation_dim: int, action_dim: int, what: str) -> None:
        """Refuse data or a model whose observation / action sizes are not this task's."""
        if (observation_dim, action_dim) != (self.observation_dim, self.action_dim):
            raise ConfigError(
                f"{what} has {observation_dim}-wide observations and {action_dim}-wide actions, but {self.name} "
                f"needs {self.observation_dim} and {self.action_dim}; use data or a checkpoint made for {self.name} "
                "(a dataset file whose name misleads takes `train ... --task`)"
            )


def _entry_point(spec: str) -> Callable[..., Any]:
    module, _, attribute = spec.partition(":")
    return getattr(importlib.import_module(module), attribute)


_REGISTRY: dict[str, Task] = {}


def register_task(task: Task) -> Task:
    """Add ``task`` to the registry (a second task of the same name is an error)."""
    if task.name in _REGISTRY and _REGISTRY[task.name] != task:
        raise ConfigError(f"a different task named '{task.name}' is already registered")
    _REGISTRY[task.name] = task
    return task


def task_names() -> tuple[str, ...]:
    """Every registered task, in registration order."""
    return tuple(_REGISTRY)


def get_task(name: str | Task) -> Task:
    """The registered task ``name`` (a :class:`Task` passes through); a clear error for an unknown one."""
    if isinstance(name, Task):
        return name
    if name not in _REGISTRY:
        raise ConfigError(f"unknown task '{name}'; choose one of {', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def task_of_dataset(dataset: str | Path) -> Task:
    """The task of a dataset name, file path or scheme-prefixed id (``maze2d-umaze-v1``, ``hopper_medium-v2.hdf5``,
    ``minari:mujoco/hopper/medium-v0``, ...)."""
    text = str(dataset)
    # a Minari id as the loader reads it (namespace / name / version), else a name or a path (POSIX or Windows):
    # its file name only, never a folder's
    minari = text.startswith("minari:")
    name = text[len("minari:") :].replace("/", "-") if minari else re.split(r"[\\/]", text)[-1]
    name = name.lower().replace("_", "-")
    for task in _REGISTRY.values():
        if re.search(task.dataset_pattern, name):
            return task
    raise ConfigError(
        f"cannot tell the task of dataset '{dataset}': its name holds no task's name; pass a dataset that "
        f"`rediffuser data generate` names or a file, and for a file with --task one of {', '.join(_REGISTRY)}"
    )


def task_of_env(env_name: str) -> Task:
    """The task an environment name belongs to (``maze2d-umaze-dense-v1`` -> ``maze2d-umaze``, ``Hopper-v4``...)."""
    key = env_name.strip().lower()
    for task in _REGISTRY.values():
        if re.fullmatch(task.env_pattern, key):
            return task
    raise ConfigError(
        f"unknown environment '{env_name}'; known: {', '.join(env for t in _REGISTRY.values() for env in t.env_ids)}"
    )
