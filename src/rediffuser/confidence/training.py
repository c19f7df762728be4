"""Training the confidence function on historical decisions (ReDiffuser Sec. 3.2-3.3, Eq. 4 and 8).

The predictor ``f_hat`` is fitted to the frozen target ``f`` by minimising the mean RND distance
``E_{tau ~ D_tau} d(f_hat(tau), f(tau))`` (Eq. 4, 6) with Adam over the truncation-augmented decisions: each
decision appears at every horizon of the task's horizon set (:func:`augmentation_index`), cut and padded on the
fly in the task's layout (:func:`training_inputs`). The loop is the project's one :class:`Trainer` (resume,
optional EMA, metrics.jsonl, TensorBoard, progress); an epoch is one pass over the augmented set in a random
order drawn from the run's generator, so an interrupted run resumes to the same weights.
"""

from __future__ import annotations

import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rediffuser import config as configs
from rediffuser.confidence.config import ConfidenceConfig, check_confidence_config
from rediffuser.confidence.decisions import DecisionSet, augmentation_index, training_inputs
from rediffuser.confidence.rnd import ConfidenceModel
from rediffuser.config import TrainConfig
from rediffuser.tasks import get_task
from rediffuser.training.trainer import Trainer


@dataclass
class DecisionBatch:
    """A batch of decisions in the RND input layout ``[B, H, O]``."""

    inputs: torch.Tensor

    def to(self, device: torch.device) -> DecisionBatch:
        return DecisionBatch(self.inputs.to(device))


class EpochBatches:
    """Batches of the augmented decisions, epoch by epoch: a fresh random order per epoch, the last batch of an
    epoch shorter when the batch size does not divide the set (a :class:`~rediffuser.training.trainer.BatchSource`
    that keeps its position across a resume, see :meth:`state_dict`)."""

    def __init__(
        self,
        decisions: DecisionSet,
        source: np.ndarray,
        cut: np.ndarray,
        generator: torch.Generator,
    ) -> None:
        self.states = decisions.states
        self.layout = decisions.layout
        self.horizon = decisions.horizon
        self.source, self.cut = source, cut
        self.generator = generator
        self.order: np.ndarray | None = None
        self.order_state: torch.Tensor | None = None  # the generator's state before this epoch's order was drawn
        self.position = 0

    def __len__(self) -> int:
        return len(self.source)

    def sample(self, batch_size: int, rng: np.random.Generator) -> DecisionBatch:
        if self.order is None or self.position >= len(self.order):
            self.order_state = self.generator.get_state()
            self.order = torch.randperm(len(self.source), generator=self.generator).numpy()
            self.position = 0
        rows = self.order[self.position : self.position + batch_size]
        self.position += len(rows)
        batch = training_inputs(
            self.states[self.source[rows]], self.cut[rows], self.horizon, self.layout, self.generator
        )
        return DecisionBatch(torch.from_numpy(np.ascontiguousarray(batch)))

    def state_dict(self) -> dict[str, Any]:
        """Where the current epoch stands (the order is redrawn from the stored generator state on resume)."""
        if self.order_state is None:
            return {"position": 0}
        return {"position": self.position, "order_state": self.order_state.tolist()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if "order_state" not in state:
            return
        replay = torch.Generator().manual_seed(0)
        replay.set_state(torch.tensor(state["order_state"], dtype=torch.uint8))
        self.order_state = replay.get_state()
        self.order = torch.randperm(len(self.source), generator=replay).numpy()
        self.position = int(state["position"])


def confidence_train_config(config: ConfidenceConfig, batches_per_epoch: int) -> TrainConfig:
    """The :class:`TrainConfig` of a confidence run: ``epochs`` passes of ``batches_per_epoch`` Adam steps, a log
    row per epoch, a checkpoint every ``save_every_epochs``; without EMA decay the EMA is a copy of the weights."""
    steps = config.train.epochs * batches_per_epoch
    ema_decay = config.train.ema_decay
    return TrainConfig(
        steps=steps,
        batch_size=config.train.batch_size,
        learning_rate=config.train.learning_rate,
        gradient_accumulation=1,
        ema_decay=ema_decay,
        ema_every=1,
        ema_start=0 if ema_decay > 0 else steps + 1,
        save_every=max(1, config.train.save_every_epochs * batches_per_epoch),
        log_every=batches_per_epoch,
        seed=config.train.seed,
        bf16=config.train.bf16,
    )


def train_confidence(
    decisions: DecisionSet,
    config: ConfidenceConfig,
    out_dir: str | Path | None = None,
    device: torch.device | str = "cpu",
    progress: bool = True,
    tensorboard: bool = False,
) -> tuple[ConfidenceModel, list[float]]:
    """Train a confidence model on ``decisions``; with ``out_dir`` its run (checkpoint, metrics) goes there and an
    interrupted run resumes. Returns the model (EMA weights, eval mode) and the mean training loss of every epoch.
    """
    check_confidence_config(config)
    task = get_task(decisions.task)
    horizon = decisions.horizon
    gap = config.data.horizon_gap or min(task.confidence.horizon_gap, horizon)
    horizons = task.confidence.horizons(horizon, gap, config.data.min_horizon or None)
    generator = torch.Generator().manual_seed(config.train.seed)
    info: dict[str, Any] = {
        "horizon_gap": gap,
        "horizons": horizons,
        "layout": decisions.layout,
        "augmentation": config.data.augmentation,
        "decisions": {key: value for key, value in decisions.header().items() if key in ("n", "fingerprint", "task")},
    }
    model = ConfidenceModel(
        task.name,
        task.observation_dim,
        horizon,
        config.model.output_dim,
        config.model.distance,  # type: ignore[arg-type]
        config.model.normalization,
        generator=generator,
        source=decisions.source,
        info=info,
    )
    model.fit_normalization(decisions.inputs())
    source, cut = augmentation_index(len(decisions), horizons, config.data.augmentation, generator)  # type: ignore[arg-type]
    batches = EpochBatches(decisions, source, cut, generator)
    batches_per_epoch = math.ceil(len(batches) / config.train.batch_size)
    meta = {
        **model.meta(),
        "config": configs.to_dict(config),
        "dataset": {"name": "decisions", "fingerprint": decisions.fingerprint(), "n": len(decisions)},
    }
    began = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="rediffuser-confidence-") as scratch:
        trainer = Trainer(
            model,
            lambda batch, _: model(batch.inputs).mean(),
            batches,
            confidence_train_config(config, batches_per_epoch),
            Path(out_dir) if out_dir is not None else Path(scratch),
            meta,
            device,
            progress,
            tensorboard,
            generator=generator,
            description=f"confidence {task.name}",
        )
        history = [metrics["loss"] for _, metrics in trainer.iterate()]
    if out_dir is not None:
        history = trainer.logged("loss")
        trainer.meta["training"] = {
            "epoch_loss": history,
            "seconds": time.perf_counter() - began,
            "samples_per_epoch": len(batches),
        }
        trainer.save()
    trained = trainer.ema.module.eval()
    return trained, history  # type: ignore[return-value]
