"""Aggregating episode results into per-seed and overall scores, and showing them as a table."""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np


def check_protocol(episodes: int, seeds: Sequence[int]) -> None:
    """Refuse an evaluation of no episode or no seed (one line, exit 2 from the command line)."""
    from rediffuser.errors import ConfigError

    if episodes < 1:
        raise ConfigError(f"--episodes must be at least 1, got {episodes}")
    if not seeds:
        raise ConfigError("give at least one seed (--seeds 0 1 2)")


def summarize_seeds(per_seed_scores: Sequence[Sequence[float]]) -> dict[str, float]:
    """Overall statistics of normalized scores grouped by seed.

    ``mean`` is over all episodes; ``std_across_seeds`` is the standard deviation of the per-seed means (the
    spread the paper's reliability claim is about); ``sem`` is the standard error of the mean over episodes;
    ``std_episodes`` the spread over all episodes.
    """
    flat = np.concatenate([np.asarray(s, dtype=np.float64) for s in per_seed_scores])
    seed_means = np.array([np.mean(s) for s in per_seed_scores])
    return {
        "mean": float(flat.mean()),
        "std_episodes": float(flat.std(ddof=1)) if flat.size > 1 else 0.0,
        "sem": float(flat.std(ddof=1) / math.sqrt(flat.size)) if flat.size > 1 else 0.0,
        "std_across_seeds": float(seed_means.std(ddof=1)) if seed_means.size > 1 else 0.0,
        "episodes": int(flat.size),
        "seeds": int(seed_means.size),
    }


def paired_gain(scores: Sequence[Sequence[float]], base: Sequence[Sequence[float]]) -> dict[str, float]:
    """The paired gain of ``scores`` over ``base`` (both grouped by seed, episode k of a seed paired with episode k
    of the same seed): ``gain`` = the mean per-episode difference, ``gain_sem`` its standard error."""
    gains = np.concatenate(
        [np.asarray(s, dtype=np.float64) - np.asarray(b, dtype=np.float64) for s, b in zip(scores, base, strict=True)]
    )
    sem = float(gains.std(ddof=1) / math.sqrt(gains.size)) if gains.size > 1 else 0.0
    return {"gain": float(gains.mean()), "gain_sem": sem}


def spread_difference_test(
    paired_scores: Sequence[np.ndarray], rounds: int = 4000, seed: int = 0
) -> dict[str, float | int]:
    """Is planner B's spread across seeds (``std_across_seeds``) smaller or larger than planner A's beyond chance?

    ``paired_scores``: per dataset an array ``[2, seeds, episodes]`` of planner A's and B's scores, episode ``i`` of
    seed ``s`` of both started from the same state. The statistic is the mean over datasets of spread(B) -
    spread(A) (the paper's reliability claim says < 0 for B = ReDiffuser). Under "equally reliable" the two scores
    of a pair are exchangeable, so the null distribution comes from swapping them in random pairs (a sign-flip
    permutation test, ``rounds`` draws from ``seed``). Returns the observed ``difference``, the null's standard
    deviation ``null_sd`` (what this protocol can resolve), ``p_smaller`` (the share of draws at most the observed
    difference: small when B is the more reliable) and ``p_two_sided``.
    """
    arrays = [np.asarray(a, dtype=np.float64) for a in paired_scores]
    for a in arrays:
        if a.ndim != 3 or a.shape[0] != 2 or a.shape[1] < 2:
            raise ValueError(f"each dataset needs scores of shape [2, seeds >= 2, episodes], got {a.shape}")

    def difference(pairs: list[np.ndarray]) -> float:
        spreads = [a.mean(axis=-1).std(axis=-1, ddof=1) for a in pairs]
        return float(np.mean([b - a for a, b in spreads]))

    observed = difference(arrays)
    rng = np.random.default_rng(seed)
    null = np.empty(rounds)
    for r in range(rounds):
        flipped = []
        for a in arrays:
            swap = rng.random(a.shape[1:]) < 0.5
            flipped.append(np.stack([np.where(swap, a[1], a[0]), np.where(swap, a[0], a[1])]))
        null[r] = difference(flipped)
    tolerance = 1e-12  # a draw equal to the observed difference counts as at least as extreme
    return {
        "datasets": len(arrays),
        "difference": observed,
        "null_sd": float(null.std(ddof=1)),
        "p_smaller": float(np.mean(null <= observed + tolerance)),
        "p_two_sided": float(np.mean(np.abs(null) >= abs(observed) - tolerance)),
        "rounds": rounds,
        "seed": seed,
    }


def strip_timing(result: Any) -> Any:
    """A copy of a result payload without wall-clock fields (``timing`` keys), for comparing runs."""
    if isinstance(result, dict):
        return {k: strip_timing(v) for k, v in result.items() if k != "timing"}
    if isinstance(result, list):
        return [strip_timing(v) for v in result]
    return result


def print_table(results: Sequence[dict[str, Any]], title: str = "results") -> None:
    """A terminal table: one row per result (planner on environment), scores with spread and time per decision;
    Maze2D results add the share of plans that cross a wall, locomotion results the decisions and ms per step."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=title)
    walls = all("plans_crossing_walls" in result["overall"] for result in results)
    per_step = all("seconds_per_step" in result["timing"] for result in results)
    columns = ("env", "planner", "seeds x episodes", "normalized score", "std (seeds)", "success", "ms / decision")
    columns += ("plans in walls",) if walls else ()
    columns += ("decisions / step", "ms / step") if per_step else ()
    for column in columns:
        table.add_column(column, justify="right" if column not in ("env", "planner") else "left")
    for result in results:
        overall, timing = result["overall"], result["timing"]
        extra = (f"{100 * overall['plans_crossing_walls']:.0f}%",) if walls else ()
        if per_step:
            extra += (f"{timing['decisions_per_step']:.2f}", f"{1000 * timing['seconds_per_step']:.0f}")
        table.add_row(
            result["env"] + (" (multi)" if result.get("multi_task") else ""),
            result["planner"]["planner"],
            f"{overall['seeds']} x {result['episodes']}",
            f"{overall['mean']:.1f} ± {overall['sem']:.1f}",
            f"{overall['std_across_seeds']:.2f}",
            f"{100 * overall['success_rate']:.0f}%",
            f"{1000 * timing['seconds_per_decision']:.0f}",
            *extra,
        )
    Console(width=None if sys.stdout.isatty() else 160).print(table)
