"""Figures: Maze2D episodes with the planned and the executed path (the paper's Figure 4) and planned vs executed
states of a replanning agent (Figure 5)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from rediffuser._io import atomic_path
from rediffuser.envs.maze2d import plot_maze
from rediffuser.planning.base import Plan


def pyplot() -> Any:
    """Matplotlib's pyplot on the non-interactive Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, out: str | Path, dpi: int = 90) -> Path:
    """Save ``fig`` atomically (format from the suffix, PNG by default) and close it."""
    out = Path(out)
    with atomic_path(out, suffix=out.suffix) as tmp:
        fig.savefig(tmp, dpi=dpi, format=out.suffix.lstrip(".") or "png")
    pyplot().close(fig)
    return out


def plot_episodes(
    env_name: str,
    plans: list[Plan],
    paths: np.ndarray,
    targets: np.ndarray,
    out: str | Path,
    n_plot: int = 6,
    title: str = "",
) -> Path:
    """Save a grid of the first ``n_plot`` episodes: maze, planned path, executed path, start and goal."""
    plt = pyplot()
    count = min(n_plot, len(plans))
    cols = min(3, count)
    rows = math.ceil(count / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 4 * rows), squeeze=False)
    for i in range(rows * cols):
        ax = axes[i // cols][i % cols]
        if i >= count:
            ax.axis("off")
            continue
        plan = plans[i]
        subtitle = f"episode {i}, horizon {plan.horizon}"
        if plan.confidence is not None:
            subtitle += f", c = {plan.confidence:.3g}"
        plot_maze(
            ax,
            env_name,
            paths={"planned": plan.observations[:, :2], "executed": paths[i]},
            start=paths[i, 0],
            goal=targets[i],
            title=subtitle,
        )
    if title:
        fig.suptitle(f"{title} on {env_name}")
    fig.tight_layout()
    return save_figure(fig, out, dpi=90)


def plot_planned_vs_executed(
    traces: dict[str, tuple[np.ndarray, np.ndarray]], out: str | Path, title: str = "", dims: int = 4
) -> Path:
    """The paper's Figure 5: a plan made at t = 0 against the states the agent then visited, one row per trace.

    Args:
        traces: per label (a planner), the first plan's states ``[H, O]`` (the state at t = 0 first) and the
            visited states ``[T, O]`` from t = 0 (T >= 1; compared over ``min(H, T)`` steps).
        dims: how many observation dimensions get their own panel; the last panel of a row is the mean absolute
            bias ``|planned - executed|`` over every dimension against time.
    """
    plt = pyplot()
    dims = min(dims, min(planned.shape[1] for planned, _ in traces.values()))
    fig, axes = plt.subplots(len(traces), dims + 1, figsize=(3.0 * (dims + 1), 2.8 * len(traces)), squeeze=False)
    for row, (label, (planned, executed)) in zip(axes, traces.items(), strict=True):
        steps = min(len(planned), len(executed))
        time = np.arange(steps)
        for d in range(dims):
            row[d].plot(time, planned[:steps, d], label="planned at t = 0")
            row[d].plot(time, executed[:steps, d], label="executed")
            row[d].set_title(f"{label}: observation {d}", fontsize=9)
            row[d].set_xlabel("step")
        row[0].legend(fontsize=7)
        bias = np.abs(planned[:steps] - executed[:steps]).mean(axis=1)
        row[dims].plot(time, bias, color="black")
        row[dims].set_title(f"{label}: mean |planned - executed|", fontsize=9)
        row[dims].set_xlabel("step")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, out)


def plot_rollout(batch: Any, plans: list[Plan], out: str | Path, count: int, title: str) -> Path | None:
    """The figure of a finished episode batch: Maze2D paths (batches with ``executed_paths``), or Figure 5 for
    batches that record episode 0's states (``first_states``) when the planner made multi-step plans."""
    if hasattr(batch, "executed_paths"):
        return plot_episodes(batch.env_name, plans, batch.executed_paths(), batch.targets, out, count, title=title)
    if hasattr(batch, "first_states") and plans and len(plans[0].observations) > 1:
        traces = {title: (plans[0].observations, np.stack(batch.first_states))}
        return plot_planned_vs_executed(traces, out, f"{batch.env_name} {title}")
    return None
