"""Historical decisions for adaptive-horizon planning (ReDiffuser Sec. 3.3.1, Eq. 8) and their RND layout.

The training set D_tau of the confidence function holds plans that the pretrained Diffuser made between random
starts and random targets of a maze (reference practice: start xy uniform in a box over the maze, start velocity
U(-1, 1)^2, target xy uniform in the same box with zero velocity, condition ``{0: start, H - 1: target}``, 16
samples per condition). Decisions of shorter horizons are cut from these full ones (:func:`truncate`) instead of
being sampled again.

Layouts, with a plan ``s_0, ..., s_{H-1}`` whose last state is the target ``g = s_{H-1}``:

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

FORMAT = "rediffuser-decisions"
FORMAT_VERSION = 1
STATE_DIM = 4  # Maze2D states (x, y, vx, vy)

# Boxes (x range, y range) that starts and targets are drawn from (the reference's generate_dataset.py).
REFERENCE_BOXES: dict[str, tuple[tuple[float, float], tuple[float, float]]] = {
    "maze2d-umaze": ((0.5, 3.5), (0.5, 3.5)),
    "maze2d-medium": ((0.5, 6.5), (0.5, 6.5)),
    "maze2d-large": ((0.5, 7.5), (0.5, 10.5)),
}
# Number of historical decisions in the paper's training sets.
PAPER_DECISIONS = {"maze2d-umaze": 262_144, "maze2d-medium": 524_288, "maze2d-large": 1_048_576}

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


def decision_inputs(states: np.ndarray, horizon: int) -> np.ndarray:
    """The confidence networks' input for plans ``[..., h, C]`` (plan order): padded to ``horizon``, target first."""
    return rnd_layout(pad_with_target(states, horizon))


def horizon_set(horizon: int, gap: int) -> list[int]:
    """The horizons ``gap, 2 gap, ..., H`` of adaptive-horizon planning; ``gap`` must divide ``H``."""
    if gap < 1 or horizon % gap:
        divisors = [d for d in range(2, horizon) if horizon % d == 0][-3:] or [horizon]
        raise ConfigError(
            f"the horizon gap {gap} does not divide the horizon {horizon}; choose a divisor of {horizon} "
            f"(e.g. {' or '.join(map(str, divisors))})"
        )
    return list(range(gap, horizon + 1, gap))


def augmentation_index(
    n: int, horizon: int, gap: int, mode: Augmentation, generator: torch.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """The truncation-augmented training set as ``(source decision [m], horizon [m])`` pairs.

    ``paper`` (Eq. 8, D_tau = {tau_h1, ..., tau_hN}): every decision once at every horizon ``gap, ..., H``
    (``m = n H / gap``; the copy at ``H`` is the full decision). ``code`` (the reference's rnd_train.py): the full
    decisions plus ``H / gap`` truncated copies, each with a horizon drawn uniformly from ``{gap, ..., H}``
    (``m = n (1 + H / gap)``; a draw of ``H`` repeats the full decision). Materialise a batch with
    ``truncate(states[source], horizons, H)``, so the augmented set is never held in memory.
    """
    horizons = np.asarray(horizon_set(horizon, gap))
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
        states: ``[n, H, 4]`` planned states in plan order (``states[:, 0]`` the start, ``states[:, -1]`` the
            target), float32, environment units. Decision ``i`` answers condition ``i // samples_per_condition``.
        starts: ``[n_conditions, 4]`` start states (x, y, vx, vy).
        targets: ``[n_conditions, 4]`` target states (x, y, 0, 0).
        task: the Maze2D task family (``maze2d-umaze`` ...).
        source: the identity of the Diffuser that planned them (:func:`diffuser_identity`).
        info: how they were collected (sampler settings, seed, versions).
    """

    states: np.ndarray
    starts: np.ndarray
    targets: np.ndarray
    task: str
    source: dict[str, Any]
    info: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.states = np.asarray(self.states, dtype=np.float32)
        self.starts = np.asarray(self.starts, dtype=np.float32)
        self.targets = np.asarray(self.targets, dtype=np.float32)
        _check_layout(self.states, self.starts, self.targets, self.task, "the decisions")

    def __len__(self) -> int:
        return len(self.states)

    @property
    def horizon(self) -> int:
        return int(self.states.shape[1])

    @property
    def samples_per_condition(self) -> int:
        return len(self.states) // len(self.starts)

    def fingerprint(self) -> str:
        """SHA-256 (first 16 hex digits) of the planned states."""
        return hashlib.sha256(np.ascontiguousarray(self.states).tobytes()).hexdigest()[:16]

    def header(self) -> dict[str, Any]:
        """Everything but the arrays, as stored in the file (and in a confidence checkpoint's metadata)."""
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "task": self.task,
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
        tensors = {"states": self.states, "starts": self.starts, "targets": self.targets}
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
        missing = {"states", "starts", "targets"} - set(arrays)
        if missing:
            raise DatasetError(f"{path} lacks the arrays {', '.join(sorted(missing))}; collect the decisions again")
        _check_layout(arrays["states"], arrays["starts"], arrays["targets"], header.get("task"), str(path))
        decisions = cls(
            arrays["states"],
            arrays["starts"],
            arrays["targets"],
            header["task"],
            header.get("source", {}),
            header.get("info", {}),
        )
        if task is not None and decisions.task != task:
            raise DatasetError(f"{path} holds decisions for '{decisions.task}', not for '{task}'")
        if horizon is not None and decisions.horizon != horizon:
            raise DatasetError(f"{path} holds decisions of horizon {decisions.horizon}, not {horizon}")
        return decisions


def _check_layout(states: np.ndarray, starts: np.ndarray, targets: np.ndarray, task: Any, where: str) -> None:
    if task not in REFERENCE_BOXES:
        raise DatasetError(
            f"{where}: task '{task}' has no historical decisions; adaptive-horizon planning works on "
            f"{', '.join(REFERENCE_BOXES)}"
        )
    if states.ndim != 3 or states.shape[-1] != STATE_DIM or states.shape[1] < 2:
        raise DatasetError(
            f"{where}: states have shape {tuple(states.shape)}, expected [n, H, {STATE_DIM}] Maze2D plans"
        )
    if starts.ndim != 2 or starts.shape != targets.shape or starts.shape[-1] != STATE_DIM:
        raise DatasetError(
            f"{where}: starts {tuple(starts.shape)} and targets {tuple(targets.shape)} must both be "
            f"[n_conditions, {STATE_DIM}]"
        )
    if len(starts) == 0 or len(states) % len(starts):
        raise DatasetError(f"{where}: {len(states)} decisions cannot answer {len(starts)} conditions evenly")


# --------------------------------------------------------------------------------------------- collection
class DecisionSampler(Protocol):
    """What :func:`collect_decisions` needs of a planner (a ``DiffuserPlanner`` has it)."""

    horizon: int
    n_candidates: int
    diffusion: torch.nn.Module

    def sample(
        self, observations: np.ndarray, goals: np.ndarray | None, generator: torch.Generator, horizon: int | None = None
    ) -> SampleResult: ...

    def unnormalize(self, trajectories: torch.Tensor) -> np.ndarray: ...

    def describe(self) -> dict[str, Any]: ...


def reference_box(task: str) -> tuple[tuple[float, float], tuple[float, float]]:
    """The (x range, y range) of random starts and targets for ``task``."""
    if task not in REFERENCE_BOXES:
        raise ConfigError(
            f"historical decisions for adaptive-horizon planning are collected on Maze2D tasks "
            f"({', '.join(REFERENCE_BOXES)}), not on '{task}'"
        )
    return REFERENCE_BOXES[task]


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


def collect_decisions(
    planner: DecisionSampler,
    task: str,
    n: int,
    samples_per_condition: int = 16,
    batch_conditions: int = 64,
    generator: torch.Generator | None = None,
    progress: bool = True,
    source_meta: dict[str, Any] | None = None,
) -> DecisionSet:
    """Collect ``n`` historical decisions of ``planner``'s Diffuser on random Maze2D tasks (Sec. 3.3.1, Eq. 8).

    ``n / samples_per_condition`` random conditions (:func:`random_conditions` in :func:`reference_box`) are
    drawn first; then, ``batch_conditions`` conditions per model call, ``samples_per_condition`` full-horizon plans
    are sampled for each with condition ``{0: start, H - 1: target}``.

    Args:
        planner: a ``DiffuserPlanner`` (unguided); its ``n_candidates`` must divide ``samples_per_condition``.
        task: the Maze2D task family; with ``source_meta`` it must be the checkpoint's task.
        n: the number of decisions, a multiple of ``samples_per_condition`` (the paper: :data:`PAPER_DECISIONS`).
        samples_per_condition: plans per (start, target) pair (16 in the reference).
        batch_conditions: conditions per model call (``batch_conditions * samples_per_condition`` rows).
        generator: draws the conditions, then the diffusion noise (default: seed 0).
        progress: show a progress bar.
        source_meta: the Diffuser checkpoint's metadata, recorded (task, dataset) in the set's identity.
    """
    box = reference_box(task)
    for name, value in (
        ("n", n),
        ("samples_per_condition", samples_per_condition),
        ("batch_conditions", batch_conditions),
    ):
        if value < 1:
            raise ConfigError(f"{name} must be at least 1, got {value}")
    if n % samples_per_condition:
        raise ConfigError(f"n ({n}) must be a multiple of samples_per_condition ({samples_per_condition})")
    if samples_per_condition % planner.n_candidates:
        raise ConfigError(
            f"the planner draws {planner.n_candidates} candidates per call, which does not divide "
            f"samples_per_condition ({samples_per_condition})"
        )
    if source_meta and source_meta.get("task") not in (None, task):
        raise ConfigError(f"the Diffuser was trained for '{source_meta.get('task')}', not for '{task}'")
    observation_dim = int(getattr(planner.diffusion, "observation_dim", STATE_DIM))
    if observation_dim != STATE_DIM:
        raise ConfigError(f"the Diffuser plans {observation_dim}-dimensional states, not Maze2D's {STATE_DIM}")
    generator = generator if generator is not None else torch.Generator().manual_seed(0)
    action_dim = int(getattr(planner.diffusion, "action_dim", 0))
    horizon = planner.horizon
    n_conditions = n // samples_per_condition
    starts, targets = random_conditions(n_conditions, box, generator)
    repeats = samples_per_condition // planner.n_candidates
    states = np.empty((n, horizon, STATE_DIM), dtype=np.float32)
    batches = range(0, n_conditions, batch_conditions)
    for begin in tqdm(batches, desc=f"decisions {task}", disable=not progress):
        stop = min(begin + batch_conditions, n_conditions)
        result = planner.sample(
            np.repeat(starts[begin:stop], repeats, axis=0),
            np.repeat(targets[begin:stop], repeats, axis=0),
            generator,
            horizon=horizon,
        )
        trajectories = planner.unnormalize(result.trajectories)
        states[begin * samples_per_condition : stop * samples_per_condition] = trajectories[..., action_dim:]
    info = {"planner": planner.describe(), "version": __version__, "box": [list(side) for side in box]}
    return DecisionSet(states, starts, targets, task, diffuser_identity(planner.diffusion, source_meta), info)
