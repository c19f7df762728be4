"""Does confidence predict failure? AUROC and reliability (success rate by confidence bin) of decisions."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from rediffuser.errors import ConfigError


def auroc(scores: np.ndarray, labels: np.ndarray) -> float | None:
    """Area under the ROC curve: the probability that a random positive scores above a random negative (ties
    count half; the Mann-Whitney U statistic). ``None`` when one class is absent."""
    scores = np.asarray(scores, dtype=np.float64)
    labels = np.asarray(labels, dtype=bool)
    if scores.shape != labels.shape:
        raise ConfigError(f"scores {scores.shape} and labels {labels.shape} must have the same shape")
    positives, negatives = int(labels.sum()), int((~labels).sum())
    if positives == 0 or negatives == 0:
        return None
    order = np.argsort(scores, kind="mergesort")
    ranks = np.empty(len(scores), dtype=np.float64)
    sorted_scores = scores[order]
    # average ranks over ties
    boundaries = np.flatnonzero(np.diff(sorted_scores)) + 1
    starts = np.concatenate([[0], boundaries])
    ends = np.concatenate([boundaries, [len(scores)]])
    for start, end in zip(starts, ends, strict=True):
        ranks[order[start:end]] = (start + end + 1) / 2.0
    u = ranks[labels].sum() - positives * (positives + 1) / 2.0
    return float(u / (positives * negatives))


def reliability(confidences: np.ndarray, success: np.ndarray, n_bins: int = 5) -> list[dict[str, Any]]:
    """Success rate per confidence bin (quantile bins, lowest confidence first)."""
    confidences = np.asarray(confidences, dtype=np.float64)
    success = np.asarray(success, dtype=bool)
    edges = np.unique(np.quantile(confidences, np.linspace(0, 1, n_bins + 1)))
    index = np.clip(np.searchsorted(edges, confidences, side="right") - 1, 0, len(edges) - 2)
    rows = []
    for b in range(len(edges) - 1):
        members = index == b
        if members.any():
            rows.append(
                {
                    "low": float(edges[b]),
                    "high": float(edges[b + 1]),
                    "count": int(members.sum()),
                    "success_rate": float(success[members].mean()),
                    "mean_confidence": float(confidences[members].mean()),
                }
            )
    return rows


def calibration_report(confidences: np.ndarray, success: np.ndarray, n_bins: int = 5) -> dict[str, Any]:
    """AUROC of confidence for success, the reliability table, and the base success rate."""
    return {
        "auroc": auroc(confidences, success),
        "success_rate": float(np.mean(success)),
        "decisions": len(confidences),
        "bins": reliability(confidences, success, n_bins),
    }


def plot_reliability(reports: dict[str, dict[str, Any]], out: str | Path, title: str = "") -> Path:
    """Success rate by confidence bin, one line per labelled report."""
    from rediffuser.evaluation.plots import pyplot, save_figure

    fig, ax = pyplot().subplots(figsize=(5.5, 4))
    for label, report in reports.items():
        x = [row["mean_confidence"] for row in report["bins"]]
        y = [row["success_rate"] for row in report["bins"]]
        auc = report["auroc"]
        ax.plot(x, y, marker="o", label=f"{label} (AUROC {auc:.2f})" if auc is not None else label)
    ax.set_xlabel("confidence c(tau) of the executed decision (bin mean)")
    ax.set_ylabel("episode success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    fig.tight_layout()
    return save_figure(fig, out, dpi=100)


def fall_warning(
    confidences: list[list[float]], lengths: list[int], fell: list[bool], window: int = 20
) -> dict[str, Any]:
    """Does a low confidence of the executed decision announce a fall? (replanning tasks, one decision per step)

    Every step of every episode is labelled positive when the episode falls within the next ``window`` steps;
    the score is the negated confidence. Returns the AUROC (None without falls or without safe steps), the counts,
    and the mean confidence of warned and of safe steps.
    """
    scores, labels = [], []
    for episode, length, fall in zip(confidences, lengths, fell, strict=True):
        if len(episode) != length:
            raise ConfigError(f"an episode of {length} steps has {len(episode)} confidences; record one per step")
        steps = np.arange(length)
        labels.append(fall & (steps >= length - window))
        scores.append(-np.asarray(episode, dtype=np.float64))
    label, score = np.concatenate(labels).astype(bool), np.concatenate(scores)
    return {
        "window": window,
        "auroc": auroc(score, label),
        "steps": int(label.size),
        "steps_before_a_fall": int(label.sum()),
        "mean_confidence_before_a_fall": float(-score[label].mean()) if label.any() else None,
        "mean_confidence_elsewhere": float(-score[~label].mean()) if (~label).any() else None,
    }
