"""The training loop shared by every model (Diffuser, value function, confidence function, BC): Adam, gradient
accumulation, EMA, logging, atomic checkpoints, resume.

Resuming from the last checkpoint restores the weights, the EMA, Adam's moments, both random generators (the
numpy one that draws windows and the torch one that draws diffusion steps and noise) and the position of a
stateful batch source, so an interrupted run ends with the same weights as an uninterrupted one with the same seed.
In one process, Ctrl-C (SIGINT) or SIGTERM (a scheduler's preemption, ``kill``) during training finishes the step
it interrupted, writes a checkpoint at that step and stops (:class:`StopAfterTheStep`): nothing since the last
periodic checkpoint is lost; a second signal stops at once.

Data parallel (``torchrun --nproc-per-node N -m rediffuser train ...``, :func:`setup_device`): the loss runs inside
``DistributedDataParallel`` (gloo on CPU, NCCL on GPUs). Every rank holds the same random generators and draws the
same *global* batch (``train.batch_size`` rows, which the world size must divide) and the same noise for it, then
trains on its own slice (:func:`shard_batch`); the gradients are averaged. So a run's batches and noise do not
depend on the number of processes: N processes follow the one-process run up to float rounding, and a checkpoint
resumes under any world size. Only rank 0 writes checkpoints, metrics and progress; the logged loss is the
average over ranks; the EMA and checkpoint keys are those of the unwrapped module.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import datetime
import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from rediffuser._io import atomic_path
from rediffuser.config import TrainConfig
from rediffuser.data.windows import Batch
from rediffuser.errors import CheckpointError, ConfigError, DivergenceError
from rediffuser.hardware import compile_module
from rediffuser.outputs import TRAINING_RUN, claim_output
from rediffuser.training.checkpoint import CHECKPOINT_DIR, load_checkpoint, save_checkpoint

LossFn = Callable[[Any, torch.Generator], torch.Tensor]


class BatchSource(Protocol):
    """Where batches come from: windows (:class:`~rediffuser.data.windows.WindowDataset`), transitions (BC) or
    decisions (the confidence function). A source that keeps a position (an epoch order) also has
    ``state_dict() -> dict`` and ``load_state_dict(dict)`` (JSON-able), saved with every checkpoint."""

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch | Any:
        """A batch (anything with ``.to(device)``) drawn with ``rng``."""
        ...


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopAfterTheStep:
    """Defer SIGINT / SIGTERM while training (a context manager): the first one only marks a stop (:attr:`asked`),
    which the loop takes after the step it is running, so that a checkpoint of a whole step can be written; a second
    one raises ``KeyboardInterrupt`` at once. Off (signals as before) when not ``enabled`` or outside the main
    thread, where Python cannot install handlers; a signal the process ignores (SIGINT of a background job) or
    handles outside Python stays as it is; the previous handlers come back on exit and while :meth:`paused`."""

    def __init__(self, enabled: bool = True) -> None:
        self.enabled = enabled and threading.current_thread() is threading.main_thread()
        self.signals: list[int] = []  # those received
        self.previous: dict[int, Any] = {}

    @property
    def asked(self) -> bool:
        return bool(self.signals)

    def _defer(self, signum: int, frame: Any) -> None:
        if self.signals:
            raise KeyboardInterrupt
        self.signals.append(signum)

    def __enter__(self) -> StopAfterTheStep:
        if self.enabled:
            for number in STOP_SIGNALS:
                if signal.getsignal(number) not in (signal.SIG_IGN, None):
                    self.previous[number] = signal.signal(number, self._defer)
        return self

    def __exit__(self, *exc: object) -> None:
        for number, handler in self.previous.items():
            signal.signal(number, handler)
        self.previous = {}

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        """Signals as before for the block (the caller's code between the loop's steps)."""
        self.__exit__()
        try:
            yield
        finally:
            self.__enter__()


def distributed_rank() -> tuple[int, int]:
    """``(rank, world size)`` of this process; ``(0, 1)`` outside ``torch.distributed``."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def unwrap(model: nn.Module) -> nn.Module:
    """The module inside a ``DistributedDataParallel`` / ``DataParallel`` wrapper (the model itself otherwise)."""
    return model.module if isinstance(model, (nn.parallel.DistributedDataParallel, nn.DataParallel)) else model


def launched_world_size() -> int:
    """The number of processes ``torchrun`` started (its ``WORLD_SIZE``; 1 for a plain command)."""
    try:
        return int(os.environ.get("WORLD_SIZE", "1"))
    except ValueError:
        raise ConfigError(f"WORLD_SIZE={os.environ['WORLD_SIZE']!r} is not a number; launch with torchrun") from None


def setup_device(name: str | None = "auto") -> torch.device:
    """:func:`pick_device`, and under ``torchrun`` the process group: gloo for the CPU, NCCL for CUDA (each rank on
    ``cuda:LOCAL_RANK``). Collectives time out after ``REDIFFUSER_DIST_TIMEOUT`` seconds (default 300), so a
    killed rank ends the others with an error instead of a hang."""
    device = pick_device(name)
    if launched_world_size() <= 1 or (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return device
    if not torch.distributed.is_available():
        raise ConfigError("this PyTorch build has no torch.distributed; run without torchrun")
    timeout = distributed_timeout()
    if device.type == "cuda":
        local = int(os.environ.get("LOCAL_RANK", "0"))
        if local >= torch.cuda.device_count():
            raise ConfigError(
                f"LOCAL_RANK {local} has no GPU ({torch.cuda.device_count()} visible); use --nproc-per-node "
                f"<= {torch.cuda.device_count()}"
            )
        device = torch.device("cuda", local)
        torch.cuda.set_device(device)
    try:
        torch.distributed.init_process_group("nccl" if device.type == "cuda" else "gloo", timeout=timeout)
    except RuntimeError as error:  # a rank that never started, or died before joining
        raise distributed_failure("the process group did not form", timeout, error) from None
    return device


def distributed_failure(what: str, timeout: datetime.timedelta, error: BaseException) -> ConfigError:
    """A one-line error for a collective that failed or timed out (a killed or missing rank)."""
    reason = str(error).strip().splitlines()[0][:160] if str(error).strip() else type(error).__name__
    rank = os.environ.get("RANK", "?")
    return ConfigError(
        f"rank {rank}: {what} within {timeout.total_seconds():.0f} s ({reason}); a rank was killed or never started: "
        "check the other ranks' output and launch them all with torchrun (REDIFFUSER_DIST_TIMEOUT sets the wait)"
    )


def distributed_timeout() -> datetime.timedelta:
    """How long collectives wait for a missing rank: ``REDIFFUSER_DIST_TIMEOUT`` seconds (default 300)."""
    return datetime.timedelta(seconds=float(os.environ.get("REDIFFUSER_DIST_TIMEOUT", "300")))


def _no_buffer_sync() -> dict[str, bool]:
    """DDP's option not to re-send the (constant) buffers at every forward: ``forward_sync_buffers`` from PyTorch
    2.13, ``broadcast_buffers`` before it."""
    import inspect

    names = inspect.signature(nn.parallel.DistributedDataParallel.__init__).parameters
    return {"forward_sync_buffers": False} if "forward_sync_buffers" in names else {"broadcast_buffers": False}


def sync(after: str) -> None:
    """Wait until every rank got here (after rank 0 wrote files that the others read next); no-op alone."""
    if distributed_rank()[1] == 1:
        return
    try:
        torch.distributed.barrier()
    except RuntimeError as error:
        raise distributed_failure(f"the ranks did not meet after {after}", distributed_timeout(), error) from None


def close_process_group() -> None:
    """End a command that formed a process group: meet the other ranks, then destroy the group while the
    interpreter is whole. Left to the interpreter's clean-up, gloo's worker threads can abort a rank (SIGABRT) as
    Python tears down; a no-op without ``torchrun``."""
    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return
    try:
        torch.distributed.barrier()
    except RuntimeError as error:
        raise distributed_failure("the ranks did not meet at the end", distributed_timeout(), error) from None
    torch.distributed.destroy_process_group()


def refuse_torchrun(command: str) -> None:
    """Refuse a command that does not run data-parallel when ``torchrun`` launched several processes."""
    if launched_world_size() > 1:
        raise ConfigError(
            f"'{command}' runs in one process; launch it without torchrun (torchrun is for train, eval and experiment)"
        )


def shard_batch(batch: Any, rank: int, world: int) -> tuple[Any, float]:
    """This rank's slice of a global batch (every tensor field, and the tensors of dict fields, cut along rows) and
    the weight ``world * rows / global rows`` that makes the ranks' averaged gradient the global batch's."""
    if world == 1:
        return batch, 1.0
    first = next(v for v in (getattr(batch, f.name) for f in dataclasses.fields(batch)) if torch.is_tensor(v))
    total = first.shape[0]
    if total < world:
        raise ConfigError(
            f"a batch of {total} rows cannot be split over {world} processes; use a larger batch or fewer processes"
        )
    bounds = np.linspace(0, total, world + 1).round().astype(int)
    rows = slice(int(bounds[rank]), int(bounds[rank + 1]))

    def cut(value: Any) -> Any:
        if torch.is_tensor(value):
            return value[rows]
        if isinstance(value, dict):
            return {key: cut(item) for key, item in value.items()}
        return value

    changes = {f.name: cut(getattr(batch, f.name)) for f in dataclasses.fields(batch)}
    if any(f.name == "shard" for f in dataclasses.fields(batch)):
        changes["shard"] = (rank, world)
    return dataclasses.replace(batch, **changes), world * (rows.stop - rows.start) / total


class _LossModule(nn.Module):
    """The model and its loss as one module, so that ``DistributedDataParallel`` sees the loss computation as a
    forward pass (its gradient hooks are set up per forward)."""

    def __init__(self, model: nn.Module, loss_fn: LossFn) -> None:
        super().__init__()
        self.model = model
        self.loss_fn = loss_fn

    def forward(self, batch: Any, generator: torch.Generator) -> torch.Tensor:
        return self.loss_fn(batch, generator)


def pick_device(name: str | None = "auto") -> torch.device:
    """``auto`` picks CUDA when available, else the CPU; any other name is passed to :class:`torch.device`."""
    if name in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"device '{name}' was asked for but CUDA is not available; use --device cpu")
    try:
        return torch.device(name)
    except RuntimeError:
        raise ConfigError(f"unknown device '{name}'; use auto, cpu or cuda[:N]") from None


class ExponentialMovingAverage:
    """EMA of a module's parameters: ``ema = decay * ema + (1 - decay) * theta``, a plain copy before ``start``."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 <= decay < 1.0:
            raise ConfigError(f"ema_decay must be in [0, 1), got {decay}")
        self.decay = decay
        self.module = copy.deepcopy(model).requires_grad_(False)

    @torch.no_grad()
    def update(self, model: nn.Module, copy_only: bool) -> None:
        for ema_param, param in zip(self.module.parameters(), model.parameters(), strict=True):
            if copy_only:
                ema_param.copy_(param)
            else:
                ema_param.lerp_(param, 1.0 - self.decay)


def make_adam(parameters: Iterator[nn.Parameter], learning_rate: float, device: torch.device) -> torch.optim.Adam:
    """Adam with PyTorch's fused kernel on CPU and CUDA (one pass over all parameters instead of a loop over
    tensors; ``benchmarks/training_speed.py``: the step 1.07x faster on hopper, 0.99x on umaze, one AMD EPYC core);
    the same update rule and state, so runs resume across the two."""
    return torch.optim.Adam(parameters, lr=learning_rate, fused=device.type in ("cpu", "cuda"))


def _check_train_config(config: TrainConfig) -> None:
    for name in ("steps", "batch_size", "gradient_accumulation", "ema_every", "save_every", "log_every"):
        if getattr(config, name) < 1:
            raise ConfigError(f"train.{name} must be at least 1, got {getattr(config, name)}")
    if not (math.isfinite(config.learning_rate) and config.learning_rate > 0):
        raise ConfigError(f"train.learning_rate must be a positive number, got {config.learning_rate}")


class Trainer:
    """Optimise ``model`` on windows of ``dataset`` with ``loss_fn``; checkpoints go to ``out_dir/checkpoint``.

    Args:
        model: the module whose parameters are trained (its EMA copy is what planning uses).
        loss_fn: ``loss_fn(batch, generator) -> scalar loss``.
        dataset: where batches come from.
        config: optimisation settings.
        out_dir: run folder (checkpoint, metrics.jsonl).
        meta: metadata stored in every checkpoint (kind, config, normalizer, dataset, ...).
        device: where to train.
        progress: show a progress bar with the loss and the ETA.
        tensorboard: also log to TensorBoard (needs the ``tensorboard`` extra).
        generator: the torch generator of the loss's noise (default: a new one seeded from ``config.seed``);
            pass the one that initialised the model to continue its stream.
        description: the progress bar's label.
        hooks: called as ``hook(trainer, metrics)`` after every log row (e.g. an evaluation during training);
            a hook may add entries to ``metrics``, which are then logged too.
    """

    def __init__(
        self,
        model: nn.Module,
        loss_fn: LossFn,
        dataset: BatchSource,
        config: TrainConfig,
        out_dir: str | Path,
        meta: dict[str, Any],
        device: torch.device | str = "cpu",
        progress: bool = True,
        tensorboard: bool = False,
        generator: torch.Generator | None = None,
        description: str = "train",
        hooks: list[Callable[[Trainer, dict[str, float]], None]] | None = None,
    ) -> None:
        _check_train_config(config)
        self.rank, self.world_size = distributed_rank()
        if config.batch_size % self.world_size:
            raise ConfigError(
                f"train.batch_size {config.batch_size} is the global batch and must be divisible by the "
                f"{self.world_size} processes; choose a multiple of {self.world_size} or another --nproc-per-node"
            )
        if self.rank == 0:
            claim_output(out_dir, TRAINING_RUN, quiet=True)
        self.device = torch.device(device)
        self.model = model.to(self.device)
        self.loss_fn = loss_fn
        self.dataset = dataset
        self.config = config
        self.out_dir = Path(out_dir)
        self.meta = meta
        self.progress = progress and self.rank == 0
        self.description = description
        self.hooks = list(hooks or [])
        self.ema = ExponentialMovingAverage(unwrap(self.model), config.ema_decay)
        if config.compile:  # after the EMA copy, which stays eager
            inner = unwrap(self.model)
            compile_module(getattr(inner, "model", inner))
        self.optimizer = make_adam(self.model.parameters(), config.learning_rate, self.device)
        self.rng = np.random.default_rng(config.seed)  # the same on every rank: they draw one global batch
        if generator is None:
            generator_device = self.device if self.device.type == "cuda" else "cpu"
            generator = torch.Generator(generator_device).manual_seed(config.seed)
        self.generator = generator
        self.parallel: nn.Module | None = None
        if self.world_size > 1:
            self.parallel = nn.parallel.DistributedDataParallel(
                _LossModule(self.model, loss_fn),
                device_ids=[self.device.index] if self.device.type == "cuda" else None,
                **_no_buffer_sync(),
            )
        self.step = 0
        self._pending_losses: list[float] = []  # losses since the last log row (kept across a resume)
        self.writer = _tensorboard_writer(self.out_dir) if tensorboard and self.rank == 0 else None
        self._resume_if_possible()

    # -------------------------------------------------------------------------------------------- state
    @property
    def checkpoint_dir(self) -> Path:
        return self.out_dir / CHECKPOINT_DIR

    def _resume_if_possible(self) -> None:
        if (
            not (self.checkpoint_dir / "meta.json").exists()
            and not (self.out_dir / f".{CHECKPOINT_DIR}.old" / "meta.json").exists()
        ):
            return
        checkpoint = load_checkpoint(self.out_dir, with_trainer=True)
        for key in ("kind", "config", "dataset"):
            stored, current = checkpoint.meta.get(key), json.loads(json.dumps(self.meta.get(key)))
            if key == "dataset" and isinstance(stored, dict) and isinstance(current, dict):
                stored, current = _without_name(stored), _without_name(current)  # the same data under any name
            if not same_run_setting(stored, current):
                raise CheckpointError(
                    f"{self.out_dir} holds a run with another {key}; choose a new --out folder to start afresh"
                )
        if checkpoint.trainer_tensors is None or checkpoint.trainer_state is None:
            raise CheckpointError(f"{checkpoint.path} has no trainer state to resume from; choose a new --out folder")
        unwrap(self.model).load_state_dict(checkpoint.state_dict("model"))
        self.ema.module.load_state_dict(checkpoint.state_dict("ema"))
        state = checkpoint.trainer_state
        tensors = checkpoint.trainer_tensors
        optimizer_state: dict[int, dict[str, torch.Tensor]] = {}
        for key, value in tensors.items():
            if key.startswith("optim."):
                _, index, name = key.split(".", 2)
                optimizer_state.setdefault(int(index), {})[name] = value.to(self.device)
        self.optimizer.load_state_dict({"state": optimizer_state, "param_groups": state["param_groups"]})
        self.generator.set_state(tensors["rng.torch"])
        self.rng.bit_generator.state = state["numpy_rng"]
        self.step = int(state["step"])
        self._record_precision(checkpoint.meta)
        if "initialized_from" in checkpoint.meta:  # a warm-started run keeps its provenance when it resumes
            self.meta["initialized_from"] = checkpoint.meta["initialized_from"]
        self._pending_losses = [float(x) for x in state.get("pending_losses", [])]
        if hasattr(self.dataset, "load_state_dict") and "source" in state:
            self.dataset.load_state_dict(state["source"])
        if self.rank == 0:
            self._truncate_metrics()

    def _record_precision(self, stored: dict[str, Any]) -> None:
        """Carry the stored run's ``precision_history`` (``[{"from_step", "bf16"}]``; a run without one trained
        from step 0 in its config's precision) and add a row when this resume switches precision."""
        history = list(stored.get("precision_history") or [])
        if not history:
            history = [{"from_step": 0, "bf16": bool(stored.get("config", {}).get("train", {}).get("bf16", False))}]
        if history[-1]["bf16"] != self.config.bf16:
            history.append({"from_step": self.step, "bf16": self.config.bf16})
        if len(history) > 1:
            self.meta["precision_history"] = history

    def warm_start(self, source: str | os.PathLike[str]) -> bool:
        """Start this fresh run from the weights of the checkpoint at ``source`` (a run or a planning copy of the
        same kind, architecture, dataset and normalizer): the model and its EMA both take the source's EMA weights;
        the optimizer, the step count and the random streams start afresh; the shares of training steps drawn
        from the top of the schedule or at step 0 (:data:`WARM_START_MAY_CHANGE`) may differ from the source's.
        Recorded as ``initialized_from`` in the run's meta. A run that resumes keeps its own state: returns False
        and changes nothing."""
        if self.step > 0:
            return False
        checkpoint = load_checkpoint(source)
        mine = json.loads(json.dumps(self.meta))
        for key in ("kind", "task"):
            if checkpoint.meta.get(key) != mine.get(key):
                raise CheckpointError(
                    f"--init-from {source} holds a {checkpoint.meta.get('kind')} model of task "
                    f"'{checkpoint.meta.get('task')}'; this run trains a {mine.get('kind')} of '{mine.get('task')}'"
                )
        for section in ("model", "diffusion"):
            theirs, ours = (_without_step_shares(m["config"].get(section)) for m in (checkpoint.meta, mine))
            if not same_run_setting(theirs, ours):
                raise CheckpointError(
                    f"--init-from {source} has another {section} configuration than this run; train with its "
                    f"preset and --set options, or start without --init-from"
                )
        fingerprints = [(m.get("dataset") or {}).get("fingerprint") for m in (checkpoint.meta, mine)]
        if fingerprints[0] != fingerprints[1] or checkpoint.meta.get("normalizer") != mine.get("normalizer"):
            raise CheckpointError(
                f"--init-from {source} was trained on other data or with another normalizer than this run; warm "
                "start only on the dataset and data settings it was trained with"
            )
        weights = checkpoint.state_dict("ema")
        unwrap(self.model).load_state_dict(weights)
        self.ema.module.load_state_dict(weights)
        step = int(checkpoint.meta.get("step", 0))
        self.meta["initialized_from"] = {  # this run's cumulative training: its step + total_steps
            "checkpoint": str(checkpoint.path),
            "step": step,
            "total_steps": step + int(checkpoint.meta.get("initialized_from", {}).get("total_steps", 0)),
            "git_commit": checkpoint.meta.get("git_commit"),
        }
        return True

    def _truncate_metrics(self) -> None:
        """Keep the metrics rows up to the resumed step; a row cut short by a kill (a partial line) is dropped."""
        path = self.out_dir / "metrics.jsonl"
        if path.exists():
            kept = []
            for line in path.read_text(errors="replace").splitlines():
                try:
                    row = json.loads(line)
                except ValueError:
                    continue
                if isinstance(row, dict) and isinstance(row.get("step"), int) and row["step"] <= self.step:
                    kept.append(line)
            with atomic_path(path) as tmp:
                tmp.write_text("".join(line + "\n" for line in kept))

    def logged(self, key: str) -> list[float]:
        """Every logged value of metric ``key`` in ``metrics.jsonl``, in step order (resumed runs included)."""
        path = self.out_dir / "metrics.jsonl"
        if not path.exists():
            return []
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        return [float(row[key]) for row in rows if key in row]

    def save(self) -> Path | None:
        """Write the current state as the run's checkpoint (atomically; rank 0 writes, the other ranks wait for it
        and return None). Every rank calls it at the same step."""
        written = self._write_checkpoint() if self.rank == 0 else None
        sync("the checkpoint was written")
        return written

    def _write_checkpoint(self) -> Path:
        weights = {f"model.{k}": v for k, v in unwrap(self.model).state_dict().items()}
        weights.update({f"ema.{k}": v for k, v in self.ema.module.state_dict().items()})
        optimizer = self.optimizer.state_dict()
        tensors = {
            f"optim.{index}.{name}": value
            for index, entry in optimizer["state"].items()
            for name, value in entry.items()
        }
        tensors["rng.torch"] = self.generator.get_state()
        trainer_state = {
            "step": self.step,
            "param_groups": optimizer["param_groups"],
            "numpy_rng": self.rng.bit_generator.state,
            "pending_losses": list(self._pending_losses),
        }
        if hasattr(self.dataset, "state_dict"):
            trainer_state["source"] = self.dataset.state_dict()
        meta = {**self.meta, "step": self.step, "train_steps": self.config.steps}
        return save_checkpoint(self.checkpoint_dir, weights, meta, tensors, trainer_state)

    # -------------------------------------------------------------------------------------------- loop
    def train_step(self) -> float:
        """One optimizer step over ``gradient_accumulation`` batches; returns the mean loss."""
        self.model.train()
        total = torch.zeros((), device=self.device)
        accumulation = self.config.gradient_accumulation
        for micro in range(accumulation):
            batch = self.dataset.sample(self.config.batch_size, self.rng)
            batch, weight = shard_batch(batch, self.rank, self.world_size)
            batch = batch.to(self.device)
            syncing = self.parallel is None or micro == accumulation - 1
            with (
                contextlib.nullcontext() if syncing else self.parallel.no_sync(),  # type: ignore[union-attr]
                torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.config.bf16),
            ):
                compute = self.loss_fn if self.parallel is None else self.parallel
                loss = compute(batch, self.generator).float() * weight / accumulation
                loss.backward()
            total += loss.detach()
        if self.world_size > 1:
            torch.distributed.all_reduce(total)
            total /= self.world_size
        if not torch.isfinite(total):
            raise DivergenceError(
                f"the training loss became {total.item()} at step {self.step}; lower train.learning_rate "
                "(the last checkpoint is kept and resumes)"
            )
        self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        self.step += 1
        if self.step % self.config.ema_every == 0:
            self.ema.update(unwrap(self.model), copy_only=self.step < self.config.ema_start)
        return float(total)

    def iterate(self) -> Iterator[tuple[int, dict[str, float]]]:
        """Train to ``config.steps``, yielding ``(step, metrics)`` every ``log_every`` steps."""
        bar = tqdm(
            total=self.config.steps,
            initial=self.step,
            disable=not self.progress,
            desc=self.description,
            dynamic_ncols=True,
        )
        losses = self._pending_losses
        started, started_step = time.perf_counter(), self.step
        # one process only: ranks that stop at different steps would wait for each other's gradients
        try:
            with StopAfterTheStep(self.world_size == 1) as stop:
                while self.step < self.config.steps:
                    losses.append(self.train_step())
                    bar.update(1)
                    logged = None
                    if self.step % self.config.log_every == 0 or self.step == self.config.steps:
                        elapsed = time.perf_counter() - started
                        logged = {
                            "loss": float(np.mean(losses)),
                            "steps_per_s": (self.step - started_step) / max(elapsed, 1e-9),
                        }
                        losses.clear()
                        for hook in self.hooks:
                            hook(self, logged)
                        bar.set_postfix(loss=f"{logged['loss']:.4f}")
                        self._log(logged)
                    saved = self.step % self.config.save_every == 0 or self.step == self.config.steps
                    if saved:
                        self.save()
                    if stop.asked:  # SIGINT / SIGTERM came during this step: keep it, then stop
                        if not saved:
                            self.save()
                        raise KeyboardInterrupt
                    if logged is not None:
                        with stop.paused():  # the caller's code runs with the signals as they were
                            yield self.step, logged
        finally:
            bar.close()

    def fit(self) -> dict[str, float]:
        """Train to the end; return the last logged metrics."""
        last: dict[str, float] = {}
        for _, metrics in self.iterate():
            last = metrics
        if not (self.checkpoint_dir / "meta.json").exists():
            self.save()
        return last

    def _log(self, metrics: dict[str, float]) -> None:
        if self.rank != 0:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        with (self.out_dir / "metrics.jsonl").open("a") as handle:
            handle.write(json.dumps({"step": self.step, **metrics}) + "\n")
        if self.writer is not None:
            for name, value in metrics.items():
                self.writer.add_scalar(f"train/{name}", value, self.step)


# Settings that may change between an interrupted run and its resumption without changing the weights.
# How a run's steps are computed, not what it trains: a run may resume with other values (a bf16 run resumed on a
# CPU without bf16 goes on in fp32; every switch is kept in the meta's ``precision_history``).
_RESUMABLE_CHANGES = ("steps", "save_every", "log_every", "bf16", "compile")
# Fields added after runs were made, with the value that means what those runs did (besides False / None / 0).
_ADDED_FIELDS = {"loss": "l2", "observation_weight": 1.0, "min_episode_length": 1}


def same_run_setting(stored: Any, current: Any) -> bool:
    """Whether a stored run setting equals the current one for resuming.

    ``train.steps`` / ``save_every`` / ``log_every`` may change (``--steps`` extends a run), and a field that a
    newer version added with an off default (False, None, 0, or the former behaviour named in ``_ADDED_FIELDS``)
    matches a checkpoint that lacks it.
    """
    if isinstance(stored, dict) and isinstance(current, dict):
        for key in set(stored) | set(current):
            if key in _RESUMABLE_CHANGES:
                continue
            if key not in stored or key not in current:
                value = stored.get(key) if key in stored else current.get(key)
                if value not in (False, None, 0) and value != _ADDED_FIELDS.get(key):
                    return False
            elif not same_run_setting(stored[key], current[key]):
                return False
        return True
    return stored == current


# diffusion settings that say which steps a run trains on, not what the model computes: a warm start may change them
WARM_START_MAY_CHANGE = ("top_step_fraction", "clean_step_fraction")


def _without_step_shares(section: Any) -> Any:
    if not isinstance(section, dict):
        return section
    return {key: value for key, value in section.items() if key not in WARM_START_MAY_CHANGE}


def _without_name(dataset: dict[str, Any]) -> dict[str, Any]:
    return {key: value for key, value in dataset.items() if key != "name"}


def _tensorboard_writer(out_dir: Path) -> Any:
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        raise ConfigError(
            "TensorBoard logging needs the tensorboard package: pip install 'rediffuser[tensorboard]'"
        ) from None
    return SummaryWriter(log_dir=str(out_dir / "tensorboard"))
