"""Experiments under ``torchrun``: every rank prepares the same models (the trainer trains them data-parallel; the
deterministic one-process stages, such as collecting decisions, run on every rank alike, and datasets are
generated once under a file lock), each seed's episodes are sharded across the ranks and merged on every rank
(:func:`rediffuser.evaluation.harness.rollout_shard`), and rank 0 alone writes the experiment's files, which are
exactly the ones a single process writes."""

from __future__ import annotations

from rediffuser.training.trainer import distributed_rank, sync

__all__ = ["is_writer", "log", "sync"]


def is_writer() -> bool:
    """Whether this process writes the experiment's files (rank 0, or the only process)."""
    return distributed_rank()[0] == 0


def log(message: str) -> None:
    """Print one line of the experiment's progress (on rank 0 only)."""
    if is_writer():
        print(message, flush=True)
