"""Historical decisions D_tau of the confidence function (ReDiffuser Sec. 3.3, Eq. 8) and their RND layouts.

Collectors (:data:`COLLECTORS`, chosen by the task's :class:`~rediffuser.tasks.ConfidenceSpec`):

* ``random_boxes`` (Maze2D, Sec. 3.3.1): plans between random starts and random targets (reference practice: start
  xy uniform in a box over the maze, start velocity U(-1, 1)^2, target xy uniform in the same box with zero
  velocity, condition ``{0: start, H - 1: target}``, 16 samples per condition);
* ``value_top_k`` (locomotion, Sec. 3.3.2): value-guided samples at environment reset states (64 per state),
  keeping the top ``k`` by value (the paper keeps 1, the reference code 4); beyond the paper, at given start states
  instead (``starts``: e.g. :func:`dataset_states`, the states an agent plans from in the middle of an episode);
* ``chained`` (KUKA, Sec. 3.3.3): pseudo-episodes of the model's own plans: a plan from an environment reset
  state, then ``chain_rounds - 1`` more, each conditioned on the previous plan's last state (with the task's
  ``chain_zero`` columns, KUKA's attached flags, set to 0 as the environment hands it over); no physics runs.

Decisions of shorter horizons are cut from full ones (:func:`truncate`) instead of being sampled again.

Layouts (:data:`LAYOUTS`). ``last_state`` (locomotion, KUKA): plan order, a decision shorter than ``H`` padded by
repeating its last state. ``target_first`` (Maze2D), with a plan ``s_0, ..., s_{H-1}`` whose last state is the
target ``g = s_{H-1}``:

* plan order (what the Diffuser samples and the controller follows): ``(s_0, s_1, ..., s_{H-1})``;
* RND layout (:func:`rnd_layout`, what the confidence networks read): the target moved to the front,
  ``(g, s_0, ..., s_{H-2})``;
* a decision of horizon ``h < H`` (states ``s'_0, ..., s'_{h-1} = g``) is padded to ``H`` states by repeating the
  target at the end, ``(s'_0, ..., s'_{h-1}, g, ..., g)`` (:func:`pad_with_target`), then laid out as above:
  ``(g, s'_0, ..., s'_{h-2}, g, ..., g)`` with ``H - h`` trailing copies of ``g``. This is exactly the reference
  code's layout (target, the last ``h - 1`` columns, then the target tiled ``H - h`` times), both when it truncates
  training decisions and when it pads sampled plans.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.numpy import save_file
from tqdm.auto import tqdm

from rediffuser import __version__
from rediffuser._io import atomic_path
from rediffuser.confidence.identity import diffuser_identity
from rediffuser.diffusion.gaussian import SampleResult
from rediffuser.errors import ConfigError, DatasetError
from rediffuser.tasks import Task, get_task

FORMAT = "rediffuser-decisions"
FORMAT_VERSION = 2  # 2: targets optional (tasks without goals), the layout recorded
LAYOUTS = ("target_first", "last_state")

Augmentation = Literal["paper", "code"]
AUGMENTATIONS = ("paper", "code")


# --------------------------------------------------------------------------------------------- layouts
def truncate(states: np.ndarray, h: int | np.ndarray, horizon: int) -> np.ndarray:
    """Cut decisions of horizon ``h`` from longer ones and pad them to ``horizon`` states with their target.

    A decision of horizon ``h`` keeps the last ``h`` states of a plan ``s_0, ..., s_{L-1}`` (its last ``h - 1``
    states before the target, and the target): ``s_{L-h}`` -- a midpoint of the plan -- becomes the new start
    and the rest still reaches the target, so reachability is kept (Sec. 3.3.1). It is padded by repeating the
    target at the end: the result is ``(s_{L-h}, ..., s_{L-1}, g, ..., g)`` in plan order.

    Args:
        states: plans ``[..., L, C]`` in plan order, each ending at its target.
        h: the horizon of the cut, one for all plans or one per plan (shape ``states.shape[:-2]``); ``1 <= h <= L``.
        horizon: the padded length (``>= h``), usually the Diffuser's horizon ``H``.

    Returns:
        ``[..., horizon, C]`` in plan order; apply :func:`rnd_layout` to feed the confidence networks.
    """
    states = np.asarray(states)
    length = states.shape[-2]
    cut = np.asarray(h, dtype=np.int64)
    if cut.size and (cut.min() < 1 or cut.max() > min(length, horizon)):
        raise ConfigError(f"a truncation horizon must lie in [1, {min(length, horizon)}], got {cut.min()}..{cut.max()}")
    steps = np.arange(horizon)
    index = np.minimum(length - cut[..., None] + steps, length - 1)
    index = np.broadcast_to(index, (*states.shape[:-2], horizon))
    return np.take_along_axis(states, index[..., None], axis=-2)


def pad_with_target(states: np.ndarray, horizon: int) -> np.ndarray:
    """Pad plans ``[..., h, C]`` to ``horizon`` states by repeating their last state (the target) at the end."""
    return truncate(states, np.asarray(states).shape[-2], horizon)


def rnd_layout(states: np.ndarray) -> np.ndarray:
    """Move the target (the last state) to the front: ``(s_0, ..., s_{H-1}) -> (s_{H-1}, s_0, ..., s_{H-2})``."""
    states = np.asarray(states)
    return np.concatenate([states[..., -1:, :], states[..., :-1, :]], axis=-2)


def decision_inputs(states: np.ndarray, horizon: int, layout: str = "target_first") -> np.ndarray:
    """The confidence networks' input for plans ``[..., h, C]`` (plan order), padded to ``horizon`` with their last
    state: target first for ``target_first``, plan order for ``last_state``."""
    padded = pad_with_target(states, horizon)
    if layout == "target_first":
        return rnd_layout(padded)
    if layout == "last_state":
        return padded
    raise ConfigError(f"unknown decision layout '{layout}'; choose one of {', '.join(LAYOUTS)}")


def drop_interior(states: np.ndarray, h: np.ndarray, horizon: int, generator: torch.Generator) -> np.ndarray:
    """KUKA's truncation: keep the first and last state and ``h - 2`` random interior ones (in order), then pad
    to ``horizon`` with the last state. ``states`` ``[n, L, C]``, ``h`` ``[n]`` with ``2 <= h <= L``."""
    states = np.asarray(states)
    n, length = states.shape[:2]
    h = np.broadcast_to(np.asarray(h, dtype=np.int64), (n,))
    if h.size and (h.min() < 2 or h.max() > min(length, horizon)):
        raise ConfigError(f"an interior cut must keep 2..{min(length, horizon)} states, got {h.min()}..{h.max()}")
    keys = torch.rand((n, max(length - 2, 0)), generator=generator, device=generator.device).cpu().numpy()
    ranks = np.argsort(np.argsort(keys, axis=1), axis=1)  # a random permutation of the interior per row
    keep = np.concatenate([np.ones((n, 1), bool), ranks < (h[:, None] - 2), np.ones((n, 1), bool)], axis=1)
    out = np.empty((n, horizon, states.shape[-1]), dtype=states.dtype)
    for row in range(n):
        kept = states[row, keep[row]]
        out[row, : len(kept)] = kept
        out[row, len(kept) :] = kept[-1]
    return out


def training_inputs(
    states: np.ndarray, h: np.ndarray, horizon: int, layout: str, generator: torch.Generator
) -> np.ndarray:
    """A batch of truncation-augmented training decisions in the RND input layout.

    ``target_first``: cut to the last ``h`` states (a midpoint becomes the start, the target is kept; Sec. 3.3.1).
    ``last_state``: random interior states removed (KUKA; a row with ``h = L`` is the decision itself).
    """
    if layout == "target_first":
        return rnd_layout(truncate(states, h, horizon))
    if layout == "last_state":
        full = np.asarray(h) >= states.shape[-2]
        if np.all(full):
            return pad_with_target(states, horizon)
        return drop_interior(states, h, horizon, generator)
    raise ConfigError(f"unknown decision layout '{layout}'; choose one of {', '.join(LAYOUTS)}")


def augmentation_index(
    n: int, horizons: Sequence[int], mode: Augmentation, generator: torch.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """The truncation-augmented training set as ``(source decision [m], horizon [m])`` pairs.

    ``horizons`` is the horizon set, ending at the full horizon ``H`` (e.g. ``horizon_set(gap, H, gap)``).
    ``paper`` (Eq. 8, D_tau = {tau_h1, ..., tau_hN}): every decision once at every horizon of the set
    (``m = n |set|``; the copy at ``H`` is the full decision). ``code`` (the reference's rnd_train.py): the full
    decisions plus ``|set|`` truncated copies, each with a horizon drawn uniformly from the set
    (``m = n (1 + |set|)``; a draw of ``H`` repeats the full decision). Materialise a batch with
    :func:`training_inputs`, so the augmented set is never held in memory.
    """
    horizon = int(horizons[-1])
    horizons = np.asarray(horizons)
    decisions = np.arange(n)
    if mode == "paper":
        return np.repeat(decisions, len(horizons)), np.tile(horizons, n)
    if mode == "code":
        draws = torch.randint(len(horizons), (len(horizons), n), generator=generator, device=generator.device)
        source = np.tile(decisions, len(horizons) + 1)
        return source, np.concatenate([np.full(n, horizon), horizons[draws.cpu().numpy().ravel()]])
    raise ConfigError(f"unknown augmentation '{mode}'; choose one of {', '.join(AUGMENTATIONS)}")


# --------------------------------------------------------------------------------------------- the data set
@dataclass
class DecisionSet:
    """Historical decisions of one Diffuser: unnormalized planned states and the conditions they answered.

    Attributes:
        states: ``[n, H, O]`` planned states in plan order (``states[:, 0]`` the start), float32, environment
            units. Decision ``i`` answers condition ``i // samples_per_condition``.
        starts: ``[n_conditions, O]`` start states.
        targets: ``[n_conditions, O]`` target states for goal-conditioned tasks (Maze2D: x, y, 0, 0), else None.
        task: the task's name (``maze2d-umaze``, ``hopper``, ...).
        source: the identity of the Diffuser that planned them (:func:`diffuser_identity`).
        info: how they were collected (collector, sampler settings, seed, versions).
    """

    states: np.ndarray
    starts: np.ndarray
    targets: np.ndarray | None
    task: str
    source: dict[str, Any]
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.states = np.asarray(self.states, dtype=np.float32)
        self.starts = np.asarray(self.starts, dtype=np.float32)
        self.targets = None if self.targets is None else np.asarray(self.targets, dtype=np.float32)
        _check_layout(self.states, self.starts, self.targets, self.task, "the decisions")

    def __len__(self) -> int:
        return len(self.states)

    @property
    def horizon(self) -> int:
        return int(self.states.shape[1])

    @property
    def samples_per_condition(self) -> int:
        return len(self.states) // len(self.starts)

    @property
    def layout(self) -> str:
        """How the confidence networks read these decisions (the task's layout)."""
        return get_task(self.task).confidence.layout

    def inputs(self) -> np.ndarray:
        """The full decisions in the RND input layout ``[n, H, O]``."""
        return decision_inputs(self.states, self.horizon, self.layout)

    def fingerprint(self) -> str:
        """SHA-256 (first 16 hex digits) of the planned states."""
        return hashlib.sha256(np.ascontiguousarray(self.states).tobytes()).hexdigest()[:16]

    def header(self) -> dict[str, Any]:
        """Everything but the arrays, as stored in the file (and in a confidence checkpoint's metadata)."""
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "task": self.task,
            "layout": self.layout,
            "horizon": self.horizon,
            "n": len(self),
            "samples_per_condition": self.samples_per_condition,
            "fingerprint": self.fingerprint(),
            "source": self.source,
            "info": self.info,
        }

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write one safetensors file (arrays + the JSON header as metadata), atomically; never pickles."""
        path = Path(path)
        tensors = {"states": self.states, "starts": self.starts}
        if self.targets is not None:
            tensors["targets"] = self.targets
        with atomic_path(path) as tmp:
            save_file(tensors, str(tmp), metadata={"rediffuser": json.dumps(self.header())})
        return path

    @classmethod
    def load(cls, path: str | os.PathLike[str], task: str | None = None, horizon: int | None = None) -> DecisionSet:
        """Read a decisions file; optionally require its ``task`` and ``horizon`` (:class:`DatasetError` if not)."""
        path = Path(path).expanduser()
        if not path.exists():
            raise DatasetError(f"decisions file not found: {path}; write one with 'rediffuser decisions collect'")
        try:
            with safe_open(str(path), framework="numpy") as handle:
                metadata = handle.metadata() or {}
                arrays = {key: handle.get_tensor(key) for key in handle.keys()}  # noqa: SIM118
            header = json.loads(metadata.get("rediffuser", "{}"))
        except (SafetensorError, OSError, ValueError) as error:
            raise DatasetError(f"{path} is not a decisions file ({str(error).splitlines()[0]})") from None
        if not isinstance(header, dict) or header.get("format") != FORMAT:
            raise DatasetError(f"{path} is not a rediffuser decisions file (no '{FORMAT}' header)")
        if int(header.get("format_version", 0)) > FORMAT_VERSION:
            raise DatasetError(f"{path} was written by a newer rediffuser; upgrade the package")
        missing = {"states", "starts"} - set(arrays)
        if missing:
            raise DatasetError(f"{path} lacks the arrays {', '.join(sorted(missing))}; collect the decisions again")
        targets = arrays.get("targets")
        _check_layout(arrays["states"], arrays["starts"], targets, header.get("task"), str(path))
        decisions = cls(
            arrays["states"],
            arrays["starts"],
            targets,
            header["task"],
            header.get("source", {}),
            header.get("info", {}),
        )
        if task is not None and decisions.task != task:
            raise DatasetError(f"{path} holds decisions for '{decisions.task}', not for '{task}'")
        if horizon is not None and decisions.horizon != horizon:
            raise DatasetError(f"{path} holds decisions of horizon {decisions.horizon}, not {horizon}")
        return decisions


def _check_layout(states: np.ndarray, starts: np.ndarray, targets: np.ndarray | None, task: Any, where: str) -> None:
    try:
        found = get_task(task)
    except (ConfigError, TypeError):
        raise DatasetError(f"{where}: unknown task '{task}'; collect the decisions again") from None
    dim = found.observation_dim
    if states.ndim != 3 or states.shape[-1] != dim or states.shape[1] < 2:
        raise DatasetError(
            f"{where}: states have shape {tuple(states.shape)}, expected [n, H, {dim}] plans of {found.name}"
        )
    if starts.ndim != 2 or starts.shape[-1] != dim:
        raise DatasetError(f"{where}: starts have shape {tuple(starts.shape)}, expected [n_conditions, {dim}]")
    if found.goal_conditioned and (targets is None or targets.shape != starts.shape):
        shape = None if targets is None else tuple(targets.shape)
        raise DatasetError(
            f"{where}: {found.name} is goal-conditioned; starts {tuple(starts.shape)} and targets {shape} must both "
            f"be [n_conditions, {dim}]"
        )
    if len(starts) == 0 or len(states) % len(starts):
        raise DatasetError(f"{where}: {len(states)} decisions cannot answer {len(starts)} conditions evenly")


# --------------------------------------------------------------------------------------------- collection
class DecisionSampler(Protocol):
    """What :func:`collect_decisions` needs of a planner (a ``DiffuserPlanner`` has it)."""

    horizon: int
    n_candidates: int
    diffusion: torch.nn.Module
    guide: Any

    def sample(
        self, observations: np.ndarray, goals: np.ndarray | None, generator: torch.Generator, horizon: int | None = None
    ) -> SampleResult: ...

    def unnormalize(self, trajectories: torch.Tensor) -> np.ndarray: ...

    def describe(self) -> dict[str, Any]: ...


def reference_box(task: str | Task) -> tuple[tuple[float, float], tuple[float, float]]:
    """The (x range, y range) of random starts and targets for ``task`` (a ``random_boxes`` task)."""
    found = get_task(task)
    if found.confidence.box is None:
        raise ConfigError(
            f"'{found.name}' collects its decisions with '{found.confidence.collector}', not from random boxes"
        )
    return found.confidence.box


def random_conditions(
    n: int, box: Sequence[Sequence[float]], generator: torch.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``n`` random (start, target) pairs: xy uniform in ``box``, start velocity U(-1, 1)^2, target velocity 0."""
    draws = torch.rand((n, 6), generator=generator, device=generator.device, dtype=torch.float64).cpu().numpy()
    low = np.array([box[0][0], box[1][0]])
    width = np.array([box[0][1] - box[0][0], box[1][1] - box[1][0]])
    starts = np.concatenate([low + width * draws[:, 0:2], 2.0 * draws[:, 2:4] - 1.0], axis=1)
    targets = np.concatenate([low + width * draws[:, 4:6], np.zeros((n, 2))], axis=1)
    return starts.astype(np.float32), targets.astype(np.float32)


def check_counts(n: int, samples_per_condition: int, batch_conditions: int, keep: int) -> None:
    """Refuse counts of a collection that cannot work (each at least 1, keep <= samples, n a multiple of keep)."""
    for name, value in (
        ("n", n),
        ("samples_per_condition", samples_per_condition),
        ("batch_conditions", batch_conditions),
        ("keep", keep),
    ):
        if value < 1:
            raise ConfigError(f"{name} must be at least 1, got {value}")
    if keep > samples_per_condition:
        raise ConfigError(f"keep ({keep}) cannot exceed samples_per_condition ({samples_per_condition})")
    if n % keep:
        raise ConfigError(f"n ({n}) must be a multiple of the decisions kept per condition ({keep})")


def _random_box_conditions(
    task: Task, planner: DecisionSampler, n_conditions: int, generator: torch.Generator, env: str | None
) -> tuple[np.ndarray, np.ndarray | None]:
    return random_conditions(n_conditions, reference_box(task), generator)


def _reset_conditions(
    task: Task, planner: DecisionSampler, n_conditions: int, generator: torch.Generator, env: str | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Environment reset states, 64 episodes per batch, seeded from ``generator``."""
    if planner.guide is None:
        raise ConfigError(f"{task.name} keeps the top decisions by value: give the planner a value model (--value RUN)")
    seed = int(torch.randint(0, 2**31 - 1, (1,), generator=generator, device=generator.device))
    starts = []
    for begin in range(0, n_conditions, 64):
        batch = task.make_episodes(env or task.env_ids[0], min(64, n_conditions - begin), seed + begin)
        starts.append(np.asarray(batch.observations, np.float32))
    return np.concatenate(starts), None


def _chained_conditions(
    task: Task, planner: DecisionSampler, n_conditions: int, generator: torch.Generator, env: str | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Environment reset states that start the pseudo-episodes (64 per batch, seeded from ``generator``)."""
    seed = int(torch.randint(0, 2**31 - 1, (1,), generator=generator, device=generator.device))
    starts = []
    for begin in range(0, n_conditions, 64):
        batch = task.make_episodes(env or task.env_ids[0], min(64, n_conditions - begin), seed + begin)
        starts.append(np.asarray(batch.observations, np.float32))
        getattr(batch, "close", lambda: None)()
    return np.concatenate(starts), None


def dataset_states(observations: np.ndarray, n: int, generator: torch.Generator) -> np.ndarray:
    """``n`` observations drawn uniformly (without replacement) from a dataset's ``observations`` ``[N, O]``: start
    states of historical decisions that cover the states visited mid-episode, not only the reset states."""
    if not 1 <= n <= len(observations):
        raise ConfigError(f"cannot draw {n} start states from a dataset of {len(observations)} observations")
    rows = torch.randperm(len(observations), generator=generator, device=generator.device)[:n].cpu().numpy()
    return np.asarray(observations[np.sort(rows)], np.float32)


# How each collector draws the conditions its decisions answer.
COLLECTORS = {
    "random_boxes": _random_box_conditions,
    "value_top_k": _reset_conditions,
    "chained": _chained_conditions,
}


def _given_starts(task: Task, starts: np.ndarray, n_conditions: int, observation_dim: int) -> np.ndarray:
    """``starts`` checked: only ``value_top_k`` conditions on the start state alone, one per kept group."""
    if task.confidence.collector != "value_top_k":
        raise ConfigError(f"given start states are for value-ranked decisions (locomotion), not for {task.name}")
    starts = np.asarray(starts, np.float32)
    if starts.shape != (n_conditions, observation_dim) or not np.isfinite(starts).all():
        raise ConfigError(
            f"start states must be a finite [{n_conditions}, {observation_dim}] array (n / keep rows), got "
            f"{list(starts.shape)}"
        )
    return starts.copy()


def collect_decisions(
    planner: DecisionSampler,
    task: str | Task,
    n: int,
    samples_per_condition: int = 16,
    batch_conditions: int = 64,
    generator: torch.Generator | None = None,
    progress: bool = True,
    source_meta: dict[str, Any] | None = None,
    keep: int | None = None,
    env: str | None = None,
    starts: np.ndarray | None = None,
    starts_from: str = "given states",
) -> DecisionSet:
    """Collect ``n`` historical decisions of ``planner``'s Diffuser with the task's collector (Sec. 3.3, Eq. 8).

    The conditions are drawn first (``random_boxes``: :func:`random_conditions` in :func:`reference_box`;
    ``value_top_k``: environment reset states); then, ``batch_conditions`` conditions per model call,
    ``samples_per_condition`` full-horizon plans are sampled for each (conditioned on ``{0: start, H - 1: target}``
    or on the start alone) and the ``keep`` best by value are kept (all of them without ``keep``; a guided
    planner's values rank them).

    Args:
        planner: a ``DiffuserPlanner`` (value-guided for ``value_top_k``); its ``n_candidates`` must divide
            ``samples_per_condition``.
        task: the task; with ``source_meta`` it must be the checkpoint's task.
        n: the number of decisions kept, a multiple of ``keep`` (the paper: the task's ``paper_decisions``).
        samples_per_condition: plans sampled per condition (16 for Maze2D, 64 for locomotion).
        batch_conditions: conditions per model call (``batch_conditions * samples_per_condition`` rows).
        generator: draws the conditions, then the diffusion noise (default: seed 0).
        progress: show a progress bar.
        source_meta: the Diffuser checkpoint's metadata, recorded (task, dataset) in the set's identity.
        keep: decisions kept per condition, the top ones by value (default: ``samples_per_condition``).
        env: the environment whose reset states condition ``value_top_k`` (default: the task's first).
        starts: ``value_top_k`` only: the ``n / keep`` start states ``[n / keep, O]`` to condition on instead of
            reset states (beyond the paper; recorded as ``starts_from`` in the set's info).
    """
    found = get_task(task)
    keep = samples_per_condition if keep is None else keep
    check_counts(n, samples_per_condition, batch_conditions, keep)
    rounds = found.confidence.chain_rounds if found.confidence.collector == "chained" else 1
    if n % (keep * rounds):
        raise ConfigError(f"n ({n}) must be a multiple of {keep * rounds} (decisions kept x plans per pseudo-episode)")
    if keep < samples_per_condition and planner.guide is None:
        raise ConfigError(
            f"keeping the top {keep} of {samples_per_condition} decisions by value needs a value-guided planner "
            "(--value RUN)"
        )
    if samples_per_condition % planner.n_candidates:
        raise ConfigError(
            f"the planner draws {planner.n_candidates} candidates per call, which does not divide "
            f"samples_per_condition ({samples_per_condition})"
        )
    if source_meta and source_meta.get("task") not in (None, found.name):
        raise ConfigError(f"the Diffuser was trained for '{source_meta.get('task')}', not for '{found.name}'")
    observation_dim = int(getattr(planner.diffusion, "observation_dim", found.observation_dim))
    if observation_dim != found.observation_dim:
        raise ConfigError(
            f"the Diffuser plans {observation_dim}-dimensional states, not {found.name}'s {found.observation_dim}"
        )
    generator = generator if generator is not None else torch.Generator().manual_seed(0)
    action_dim = int(getattr(planner.diffusion, "action_dim", 0))
    horizon = planner.horizon
    n_conditions = n // keep
    per_round = n_conditions // rounds
    given = starts is not None
    if given:
        starts, targets = _given_starts(found, starts, n_conditions, observation_dim), None
    else:
        starts, targets = COLLECTORS[found.confidence.collector](found, planner, per_round, generator, env)
    if rounds > 1:  # later rounds start where the previous plans ended (filled in below)
        starts = np.concatenate([starts, np.empty((n_conditions - per_round, observation_dim), np.float32)])
    repeats = samples_per_condition // planner.n_candidates
    states = np.empty((n, horizon, observation_dim), dtype=np.float32)
    batches = [(r * per_round + b, r * per_round + min(b + batch_conditions, per_round))
               for r in range(rounds) for b in range(0, per_round, batch_conditions)]  # fmt: skip
    for begin, stop in tqdm(batches, desc=f"decisions {found.name}", disable=not progress):
        if begin >= per_round and begin % per_round == 0:  # a new round of the pseudo-episodes
            previous = slice((begin - per_round) * keep, begin * keep, keep)
            handed_over = states[previous, -1].copy()
            handed_over[:, list(found.confidence.chain_zero)] = 0.0
            starts[begin : begin + per_round] = handed_over
        result = planner.sample(
            np.repeat(starts[begin:stop], repeats, axis=0),
            None if targets is None else np.repeat(targets[begin:stop], repeats, axis=0),
            generator,
            horizon=horizon,
        )
        trajectories = planner.unnormalize(result.trajectories)[..., action_dim:]
        if keep < samples_per_condition:
            values = result.values.detach().cpu().numpy().reshape(stop - begin, samples_per_condition)
            best = np.argsort(-values, axis=1, kind="stable")[:, :keep]
            grouped = trajectories.reshape(stop - begin, samples_per_condition, horizon, observation_dim)
            trajectories = np.take_along_axis(grouped, best[:, :, None, None], axis=1)
        states[begin * keep : stop * keep] = trajectories.reshape(-1, horizon, observation_dim)
    info = {
        "planner": planner.describe(),
        "version": __version__,
        "collector": found.confidence.collector,
        "samples_per_condition": samples_per_condition,
        "keep": keep,
        "chain_rounds": rounds,
    }
    if given:
        info["starts_from"] = starts_from
    if found.confidence.box is not None:
        info["box"] = [list(side) for side in found.confidence.box]
    return DecisionSet(states, starts, targets, found.name, diffuser_identity(planner.diffusion, source_meta), info)
