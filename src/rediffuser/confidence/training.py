"""Training the confidence function on historical decisions (ReDiffuser Sec. 3.2-3.3.1, Eq. 4 and 8).

The predictor ``f_hat`` is fitted to the frozen target ``f`` by minimising the mean RND distance
``E_{tau ~ D_tau} d(f_hat(tau), f(tau))`` (Eq. 4, 6) with Adam over the truncation-augmented decisions: each
decision appears at the horizons ``gap, 2 gap, ..., H`` (:func:`augmentation_index`), cut and padded on the fly
(:func:`truncate`), in the RND layout (:func:`rnd_layout`, target first).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from rediffuser import config as configs
from rediffuser.confidence.config import ConfidenceConfig, check_confidence_config
from rediffuser.confidence.decisions import (
    STATE_DIM,
    DecisionSet,
    augmentation_index,
    horizon_set,
    rnd_layout,
    truncate,
)
from rediffuser.confidence.rnd import ConfidenceModel
from rediffuser.training.checkpoint import CHECKPOINT_DIR


def train_confidence(
    decisions: DecisionSet,
    config: ConfidenceConfig,
    out_dir: str | Path | None = None,
    device: torch.device | str = "cpu",
    progress: bool = True,
) -> tuple[ConfidenceModel, list[float]]:
    """Train a confidence model on ``decisions``; with ``out_dir`` write its checkpoint to ``out_dir/checkpoint``.

    Returns the model (in eval mode) and the mean training loss of every epoch.
    """
    check_confidence_config(config)
    horizon = decisions.horizon
    horizons = horizon_set(horizon, config.data.horizon_gap)
    generator = torch.Generator().manual_seed(config.train.seed)
    info: dict[str, Any] = {
        "horizon_gap": config.data.horizon_gap,
        "horizons": horizons,
        "augmentation": config.data.augmentation,
        "decisions": {key: value for key, value in decisions.header().items() if key in ("n", "fingerprint", "task")},
    }
    model = ConfidenceModel(
        decisions.task,
        STATE_DIM,
        horizon,
        config.model.output_dim,
        config.model.distance,  # type: ignore[arg-type]
        config.model.normalization,
        generator=generator,
        source=decisions.source,
        info=info,
    )
    model.fit_normalization(rnd_layout(decisions.states))
    model.to(device)
    source, cut = augmentation_index(
        len(decisions),
        horizon,
        config.data.horizon_gap,
        config.data.augmentation,
        generator,  # type: ignore[arg-type]
    )
    optimizer = torch.optim.Adam(model.predictor.parameters(), lr=config.train.learning_rate)
    batch_size = config.train.batch_size
    history: list[float] = []
    began = time.perf_counter()
    bar = tqdm(range(config.train.epochs), desc=f"confidence {decisions.task}", disable=not progress)
    model.train()
    for _ in bar:
        order = torch.randperm(len(source), generator=generator).numpy()
        total = 0.0
        for begin in range(0, len(order), batch_size):
            rows = order[begin : begin + batch_size]
            batch = rnd_layout(truncate(decisions.states[source[rows]], cut[rows], horizon))
            loss = model(torch.from_numpy(np.ascontiguousarray(batch))).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(rows)
        history.append(total / len(order))
        bar.set_postfix(loss=f"{history[-1]:.4g}")
    model.eval()
    if out_dir is not None:
        training = {
            "epoch_loss": history,
            "seconds": time.perf_counter() - began,
            "samples_per_epoch": len(order),
        }
        model.save(Path(out_dir) / CHECKPOINT_DIR, {"config": configs.to_dict(config), "training": training})
    return model, history
