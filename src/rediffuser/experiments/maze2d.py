"""ReDiffuser on Maze2D: the paper's Tables 2, 4 and 5 and Figure 4, plus calibration and the fallback rule.

For every maze: train (or reuse) the Diffuser of the preset, collect its historical decisions, train the
confidence model, then for every task mode (single, multi) and seed run *paired* episodes (the same starts and
targets) with

* ``diffuser``: the Diffuser planner (one sample at horizon H), its decisions scored by the confidence model;
* ``rediffuser``: adaptive-horizon planning (beta 20, the paper's p, the reference selection rule);
* ``beta=b``: the beta ablation, sampling with probability proportional to g = exp(beta / alpha(h) c) (Eq. 9);
* ``p=x``: the p ablation with the reference rule;
* ``fallback``: ReDiffuser plus extra candidates for decisions whose confidence is below a low percentile of the
  historical decisions' confidence.

All ReDiffuser variants of a seed choose from the *same* proposals (candidates of every horizon), so they differ
only in the selection. Each seed's results are written as soon as they exist and are reused when the experiment is
run again (an interrupted experiment resumes).
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rediffuser._io import atomic_path
from rediffuser.confidence import DecisionSet, collect_decisions
from rediffuser.confidence.identity import diffuser_identity
from rediffuser.config import apply_overrides, doc, to_dict
from rediffuser.data.hdf5 import load_d4rl
from rediffuser.data.maze2d_generator import write_maze2d
from rediffuser.data.registry import generate_once, resolve_dataset
from rediffuser.envs.maze2d import env_name_for, goal_xy
from rediffuser.errors import ConfigError
from rediffuser.evaluation.calibration import calibration_report, plot_reliability
from rediffuser.evaluation.harness import episode_shard, gather_shards
from rediffuser.evaluation.loading import build_planner
from rediffuser.evaluation.maze2d import execute_plans, goal_states, make_episodes
from rediffuser.evaluation.results import paired_gain, summarize_seeds
from rediffuser.experiments._ranks import is_writer, log
from rediffuser.experiments._resume import (
    PRECISION_DOC,
    ensure_decisions,
    open_experiment,
    shipped_confidence_if_same,
    shipped_if_preset,
    store_result,
    stored_result,
    with_precision,
    write_summary,
)
from rediffuser.experiments._resume import ensure_confidence as ensure_confidence_run
from rediffuser.planning.base import Plan
from rediffuser.planning.diffuser import DiffuserPlanner
from rediffuser.planning.fallback import ConfidenceFallback
from rediffuser.planning.options import PlannerOptions
from rediffuser.planning.rediffuser import ReDiffuserPlanner, load_rediffuser_planner
from rediffuser.presets import diffuser_preset
from rediffuser.randomness import EpisodeStreams, StreamView
from rediffuser.tasks import get_task
from rediffuser.tasks.maze2d import MAZES
from rediffuser.training.checkpoint import CHECKPOINT_DIR, WEIGHTS_FILE, load_checkpoint
from rediffuser.training.runs import load_diffusion_model, prepare_diffuser_run
from rediffuser.training.trainer import same_run_setting

MODES = ("single", "multi")


@dataclass
class Maze2DExperimentConfig:
    """Settings of the Maze2D experiment set."""

    mazes: tuple[str, ...] = doc(MAZES, "mazes to run")
    modes: tuple[str, ...] = doc(MODES, "task modes: single (fixed G goal) and multi (random target)")
    seeds: tuple[int, ...] = doc((0, 1, 2), "evaluation seeds")
    episodes: int = doc(100, "episodes per seed and mode")
    decisions: int | None = doc(8192, "historical decisions collected from the Diffuser (None: the paper's)")
    samples_per_condition: int = doc(16, "plans per (start, target) condition when collecting decisions")
    confidence_preset: str = doc("quick", "preset of the confidence model")
    samples_per_horizon: int = doc(16, "ReDiffuser candidates per horizon")
    betas: tuple[float, ...] = doc((0.0, 1.0, 2.0, 4.0, 10.0, 20.0), "beta ablation values (0 = Diffuser)")
    ps: tuple[float, ...] = doc((0.0, 0.2, 0.4, 0.6, 0.8, 1.0), "p ablation values")
    beta_selection: str = doc("guidance", "selection rule of the beta ablation (sampling by g)")
    fallback_percentile: float = doc(10.0, "fallback threshold: this percentile of the historical confidences")
    fallback_rounds: int = doc(2, "extra candidate rounds of the fallback")
    diffuser_overrides: tuple[str, ...] = field(default=(), metadata={"help": "overrides of the Diffuser preset"})
    sampler: str = doc("ddpm", "sampler of every planner and of the decision collection: ddpm or ddim")
    sampling_steps: int | None = doc(None, "steps of the ddim sampler")
    precision: str = doc("fp32", PRECISION_DOC)
    dataset_size: int | None = doc(None, "transitions of the training dataset (default: D4RL's size, cached)")


def experiment_preset(preset: str) -> Maze2DExperimentConfig:
    """``quick`` (this machine), ``paper`` (the published protocol sizes) or ``tiny`` (tests)."""
    if preset == "quick":
        return Maze2DExperimentConfig()
    if preset == "paper":
        return Maze2DExperimentConfig(seeds=tuple(range(5)), episodes=1000, decisions=None, confidence_preset="paper")
    if preset == "tiny":
        return Maze2DExperimentConfig(
            mazes=("umaze",),
            seeds=(0,),
            episodes=3,
            decisions=32,
            samples_per_condition=4,
            confidence_preset="tiny",
            samples_per_horizon=2,
            betas=(0.0, 20.0),
            ps=(0.2, 1.0),
            diffuser_overrides=("train.steps=30", "train.save_every=30"),
            dataset_size=30_000,
        )
    raise ConfigError(f"unknown experiment preset '{preset}'; choose quick, paper or tiny")


@dataclass
class MazeModels:
    """What the planners of one maze are built from."""

    diffuser_dir: Path
    confidence_dir: Path
    decisions: DecisionSet
    threshold: float
    history: np.ndarray  # confidences c(tau) of the historical decisions
    rediffuser: ReDiffuserPlanner  # over the maze's Diffuser planner (``rediffuser.diffuser``)


def _diffuser_planner(
    diffuser_dir: Path, maze: str, config: Maze2DExperimentConfig, device: torch.device
) -> DiffuserPlanner:
    options = PlannerOptions(sampler=config.sampler, steps=config.sampling_steps, precision=config.precision)
    planner = build_planner("diffuser", diffuser_dir, env_name_for(maze), device, options)
    assert isinstance(planner, DiffuserPlanner)
    return planner


def ensure_diffuser(
    maze: str, preset: str, config: Maze2DExperimentConfig, runs: Path, device: torch.device, progress: bool
) -> Path:
    """The maze's Diffuser run folder; trains (or finishes training) the preset when needed. A model the package
    ships with exactly the preset's settings (``maze2d-<maze>-<preset>-diffuser``) is used instead of training it,
    unless ``runs`` already holds a run of the maze (or the experiment trains on a smaller dataset)."""
    folder = runs / f"maze2d-{maze}-{preset}-diffuser"
    train_config = apply_overrides(diffuser_preset(f"maze2d-{maze}", preset), list(config.diffuser_overrides))
    if config.dataset_size is None:
        shipped = shipped_if_preset(folder, to_dict(train_config), f"maze2d-{maze}-{preset}-diffuser")
        if shipped != folder:
            return shipped
    meta_path = folder / CHECKPOINT_DIR / "meta.json"
    if meta_path.exists():
        stored = load_checkpoint(folder).meta
        if not same_run_setting(stored.get("config"), json.loads(json.dumps(to_dict(train_config)))):
            raise ConfigError(
                f"{folder} holds a Diffuser trained with other settings than the {preset} preset asks for; "
                "pass another --runs folder or move that run away"
            )
        if stored.get("step", 0) >= train_config.train.steps:
            return folder
    log(f"[{maze}] training the {preset} Diffuser in {folder}")
    env_name = env_name_for(maze)
    if config.dataset_size is None:
        path = resolve_dataset(env_name, progress=progress)
    else:
        path = generate_once(
            runs / f"{env_name}-{config.dataset_size}.hdf5",
            lambda tmp: write_maze2d(tmp, env_name, size=config.dataset_size, seed=0, progress=progress),
        )
    data = load_d4rl(path)
    run = prepare_diffuser_run(data, env_name, f"maze2d-{maze}", train_config, folder, device, goal_xy(maze), progress)
    run.trainer.fit()
    return folder


def ensure_confidence(
    maze: str,
    preset: str,
    config: Maze2DExperimentConfig,
    diffuser_dir: Path,
    out: Path,
    runs: Path,
    device: torch.device,
    progress: bool,
) -> MazeModels:
    """Collect the historical decisions and train the confidence model, unless their files exist."""
    task = f"maze2d-{maze}"
    wanted = config.decisions or get_task(task).confidence.paper_decisions
    decisions_path = out / maze / "decisions.safetensors"
    model, meta = load_diffusion_model(diffuser_dir, device)
    identity = diffuser_identity(model, meta)

    def collect() -> DecisionSet:
        planner = _diffuser_planner(diffuser_dir, maze, config, device)
        return collect_decisions(
            planner, task, wanted, config.samples_per_condition, 64, torch.Generator().manual_seed(12345),
            progress=progress, source_meta=meta,
        )  # fmt: skip

    decisions = ensure_decisions(
        maze, decisions_path, task, lambda d: _decisions_fit(d, wanted, config, identity), collect,
        f"{wanted} historical decisions",
    )  # fmt: skip
    confidence_dir = runs / f"maze2d-{maze}-{preset}-confidence"
    checkpoint = shipped_confidence_if_same(
        confidence_dir, decisions, config.confidence_preset, f"maze2d-{maze}-{config.confidence_preset}-confidence"
    )
    if checkpoint is None:  # not the package's own model of these decisions: trained (or reused) in runs/
        ensure_confidence_run(maze, decisions, config.confidence_preset, confidence_dir, device, progress)
        checkpoint = confidence_dir / CHECKPOINT_DIR
    planner = load_rediffuser_planner(
        _diffuser_planner(diffuser_dir, maze, config, device),
        checkpoint,
        task,
        samples_per_horizon=config.samples_per_horizon,
    )
    history = -planner.confidence.distance(decisions.inputs())
    threshold = float(np.percentile(history, config.fallback_percentile))
    return MazeModels(diffuser_dir, checkpoint, decisions, threshold, history, planner)


def _decisions_fit(decisions: DecisionSet, wanted: int, config: Maze2DExperimentConfig, identity: dict) -> bool:
    """Whether stored decisions are the ones this configuration would collect (count, samples, Diffuser)."""
    return (
        len(decisions) == wanted
        and decisions.samples_per_condition == config.samples_per_condition
        and decisions.source.get("weights_sha256") == identity["weights_sha256"]
    )


def seed_settings(config: Maze2DExperimentConfig, models: MazeModels) -> dict[str, Any]:
    """Everything a seed's results depend on besides the seed; stored results are reused only when it matches."""
    keys = (
        "episodes",
        "samples_per_horizon",
        "betas",
        "ps",
        "beta_selection",
        "fallback_percentile",
        "fallback_rounds",
        "sampler",
        "sampling_steps",
    )
    settings: dict[str, Any] = {key: getattr(config, key) for key in keys}
    settings = with_precision(settings, models.rediffuser.diffuser.precision)
    settings["decisions"] = models.decisions.fingerprint()
    weights = (models.confidence_dir / WEIGHTS_FILE).read_bytes()
    settings["confidence"] = hashlib.sha256(weights).hexdigest()[:16]
    return json.loads(json.dumps(settings))


def _variant(
    env_name: str, episodes: int, seed: int, multi: bool, plans: list[Plan], seconds: float, first: int = 0
) -> dict:
    batch, _, _ = make_episodes(env_name, episodes, seed, multi, first=first)
    result = execute_plans(batch, plans)
    result["seconds_per_decision"] = seconds
    return result


def run_seed(
    maze: str,
    mode: str,
    seed: int,
    config: Maze2DExperimentConfig,
    diffuser: DiffuserPlanner,
    rediffuser: ReDiffuserPlanner,
    threshold: float,
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Every variant on the paired episodes of one seed; returns (JSON-ready results, paths and plans). Under
    ``torchrun`` each rank plans its shard of the episodes; the results are merged on every rank, the paths and
    plans stay the rank's own."""
    env_name, multi = env_name_for(maze), mode == "multi"
    first, episodes = episode_shard(config.episodes)
    _, starts, targets = make_episodes(env_name, episodes, seed, multi, first=first)
    goals = goal_states(targets)
    variants: dict[str, dict[str, Any]] = {}
    extras: dict[str, Any] = {}

    def record(name: str, plans: list[Plan], seconds: float) -> None:
        result = _variant(env_name, episodes, seed, multi, plans, seconds, first)
        extras[name] = {"paths": result.pop("paths"), "plans": plans}
        variants[name] = result

    def streams(offset: int = 0) -> StreamView:  # each episode's own stream (offset: a separate draw's)
        return EpisodeStreams(offset + seed, range(first, first + episodes)).view(range(episodes))

    began = time.perf_counter()
    scored_diffuser = ReDiffuserPlanner(
        diffuser,
        rediffuser.confidence,
        beta=0.0,
        p=rediffuser.p,
        horizon_gap=rediffuser.horizon_gap,
        samples_per_horizon=rediffuser.samples_per_horizon,
    )
    record(
        "diffuser",
        scored_diffuser.plan(starts, goals, streams()),
        (time.perf_counter() - began) / episodes,
    )

    began = time.perf_counter()
    generator = streams()
    proposals = rediffuser.propose(starts, goals, generator)
    main_plans = rediffuser.choose(proposals, generator)
    main_seconds = (time.perf_counter() - began) / episodes
    record("rediffuser", main_plans, main_seconds)

    for beta in config.betas:
        if beta > 0:
            plans = rediffuser.choose(proposals, streams(1000), beta=beta, selection=config.beta_selection)
            record(f"beta={beta:g}", plans, main_seconds)
    for p in config.ps:
        record(f"p={p:g}", rediffuser.choose(proposals, streams(2000), p=p), main_seconds)

    began = time.perf_counter()
    fallback = ConfidenceFallback(rediffuser, threshold, config.fallback_rounds)
    fallback_plans = fallback.improve(starts, goals, proposals, main_plans, streams(3000))
    record("fallback", fallback_plans, main_seconds + (time.perf_counter() - began) / episodes)
    variants["fallback"]["rounds"] = [p.info["fallback_rounds"] for p in fallback_plans]
    variants["fallback"]["low_confidence"] = [p.info["low_confidence"] for p in fallback_plans]
    payload = {
        "maze": maze,
        "env": env_name,
        "mode": mode,
        "seed": seed,
        "episodes": episodes,
        "threshold": threshold,
        "scoring_seconds_per_decision": proposals.scoring_seconds,
        "proposal_seconds_per_decision": proposals.seconds,
        "variants": variants,
    }
    return (gather_shards(payload, episodes) if config.episodes != episodes else payload), extras


def plot_paired_paths(env_name: str, extras: dict[str, Any], out: Path, count: int = 4) -> Path:
    """Figure 4: Diffuser's and ReDiffuser's planned and executed paths from the same starts."""
    from rediffuser.envs.maze2d import plot_maze
    from rediffuser.evaluation.plots import pyplot, save_figure

    plt = pyplot()

    count = min(count, len(extras["diffuser"]["plans"]))
    fig, axes = plt.subplots(2, count, figsize=(3.6 * count, 7.2), squeeze=False)
    for row, name in enumerate(("diffuser", "rediffuser")):
        paths, plans = extras[name]["paths"], extras[name]["plans"]
        for i in range(count):
            plan = plans[i]
            title = f"{name}: h = {plan.horizon}, c = {plan.confidence:.3g}"
            plot_maze(
                axes[row][i],
                env_name,
                paths={"planned": plan.observations[:, :2], "executed": paths[i]},
                start=paths[i, 0],
                goal=plan.observations[-1, :2],
                title=title,
            )
    fig.tight_layout()
    return save_figure(fig, out, dpi=80)


# Escalation thresholds: these percentiles of the historical decisions' confidences.
ESCALATION_PERCENTILES = (10, 25, 50, 75)


def escalation(seeds: list[dict[str, Any]], history: np.ndarray) -> dict[str, Any]:
    """Acting on confidence: plan with the (cheap) Diffuser and escalate to ReDiffuser only when the Diffuser's
    decision has confidence below a threshold. Computed exactly from the paired episodes: an escalated episode
    gets ReDiffuser's result, the cost is the Diffuser's time plus ReDiffuser's for the escalated fraction."""
    rows = {}
    for percentile in ESCALATION_PERCENTILES:
        threshold = float(np.percentile(history, percentile))
        scores, triggered, success, seconds = [], [], [], []
        for result in seeds:
            first, escalated = result["variants"]["diffuser"], result["variants"]["rediffuser"]
            low = np.array(first["confidences"]) < threshold
            scores.append(np.where(low, escalated["normalized_scores"], first["normalized_scores"]))
            success.append(np.where(low, escalated["success"], first["success"]).mean())
            triggered.append(low.mean())
            seconds.append(first["seconds_per_decision"] + low.mean() * escalated["seconds_per_decision"])
        rows[f"p{percentile}"] = {
            **summarize_seeds(scores),
            "threshold": threshold,
            "escalated": float(np.mean(triggered)),
            "success_rate": float(np.mean(success)),
            "seconds_per_decision": float(np.mean(seconds)),
        }
    return rows


def summarize(results: list[dict[str, Any]], history: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
    """Per (maze, mode): every variant's score over seeds, paired gains over Diffuser, calibration, timing."""
    summary: dict[str, Any] = {}
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for result in results:
        groups.setdefault((result["maze"], result["mode"]), []).append(result)
    for (maze, mode), seeds in groups.items():
        names = list(seeds[0]["variants"])
        entry: dict[str, Any] = {"seeds": [r["seed"] for r in seeds], "episodes": seeds[0]["episodes"], "variants": {}}
        base = [np.array(r["variants"]["diffuser"]["normalized_scores"]) for r in seeds]
        for name in names:
            scores = [np.array(r["variants"][name]["normalized_scores"]) for r in seeds]
            stats = summarize_seeds(scores)
            gain = paired_gain(scores, base)
            stats["gain_over_diffuser"], stats["gain_sem"] = gain["gain"], gain["gain_sem"]
            stats["success_rate"] = float(np.mean([np.mean(r["variants"][name]["success"]) for r in seeds]))
            stats["seconds_per_decision"] = float(np.mean([r["variants"][name]["seconds_per_decision"] for r in seeds]))
            if all("plan_crosses_wall" in r["variants"][name] for r in seeds):
                stats["plans_crossing_walls"] = float(
                    np.mean(np.concatenate([r["variants"][name]["plan_crosses_wall"] for r in seeds]))
                )
            stats["horizon_counts"] = {
                str(h): int(c)
                for h, c in zip(
                    *np.unique(
                        np.concatenate([r["variants"][name]["plan_horizons"] for r in seeds]), return_counts=True
                    ),
                    strict=True,
                )
            }
            entry["variants"][name] = stats
        calibration = {}
        for name in ("diffuser", "rediffuser"):
            confidences = np.concatenate([r["variants"][name]["confidences"] for r in seeds])
            success = np.concatenate([r["variants"][name]["success"] for r in seeds])
            calibration[name] = calibration_report(confidences, success)
        entry["calibration"] = calibration
        entry["scoring_fraction_of_decision"] = float(
            np.mean([r["scoring_seconds_per_decision"] / r["proposal_seconds_per_decision"] for r in seeds])
        )
        entry["fallback"] = {
            "threshold": seeds[0]["threshold"],
            "decisions_with_extra_rounds": float(
                np.mean([np.mean(np.array(r["variants"]["fallback"]["rounds"]) > 0) for r in seeds])
            ),
            "still_low_confidence": float(
                np.mean([np.mean(r["variants"]["fallback"]["low_confidence"]) for r in seeds])
            ),
        }
        if history is not None and maze in history:
            entry["escalation"] = escalation(seeds, history[maze])
        summary[f"{maze}/{mode}"] = entry
    return summary


def tables_markdown(summary: dict[str, Any], config: Maze2DExperimentConfig, preset: str) -> str:
    """The paper-shaped tables (2, 4, 5), calibration and fallback, as Markdown."""
    lines = [f"# Maze2D experiments, preset `{preset}`", ""]
    lines += [
        "## Table 2: Diffuser vs ReDiffuser (normalized score, mean ± s.e. over all episodes; spread = std of",
        "per-seed means; gain = paired per-episode difference)",
        "",
        "| maze | mode | seeds x episodes | Diffuser | spread | ReDiffuser | spread | gain | ms/decision D / R |"
        " plans in walls D / R |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]

    def walls(stats: dict[str, Any]) -> str:
        rate = stats.get("plans_crossing_walls")
        return "n/a" if rate is None else f"{100 * rate:.0f}%"

    for key, entry in summary.items():
        maze, mode = key.split("/")
        d, r = entry["variants"]["diffuser"], entry["variants"]["rediffuser"]
        lines.append(
            f"| {maze} | {mode} | {len(entry['seeds'])} x {entry['episodes']} | {d['mean']:.1f} ± {d['sem']:.1f} | "
            f"{d['std_across_seeds']:.1f} | {r['mean']:.1f} ± {r['sem']:.1f} | {r['std_across_seeds']:.1f} | "
            f"{r['gain_over_diffuser']:+.1f} ± {r['gain_sem']:.1f} | "
            f"{1000 * d['seconds_per_decision']:.0f} / {1000 * r['seconds_per_decision']:.0f} | "
            f"{walls(d)} / {walls(r)} |"
        )

    def ablation(title: str, prefix: str, values: tuple[float, ...], zero_is_diffuser: bool) -> None:
        lines.extend(
            [
                "",
                f"## {title}",
                "",
                "| maze | mode | " + " | ".join(f"{prefix}={v:g}" for v in values) + " |",
                "|---|---|" + "---|" * len(values),
            ]
        )
        for key, entry in summary.items():
            maze, mode = key.split("/")
            cells = []
            for v in values:
                name = "diffuser" if zero_is_diffuser and v == 0 else f"{prefix}={v:g}"
                stats = entry["variants"][name]
                cells.append(f"{stats['mean']:.1f} ± {stats['sem']:.1f}")
            lines.append(f"| {maze} | {mode} | " + " | ".join(cells) + " |")

    ablation(
        f"Table 4: beta ablation (selection '{config.beta_selection}'; beta = 0 is Diffuser)",
        "beta",
        config.betas,
        True,
    )
    ablation("Table 5: p ablation (beta 20, reference selection)", "p", config.ps, False)
    lines += [
        "",
        "## Confidence as a failure predictor and the fallback rule",
        "",
        "| maze | mode | AUROC Diffuser | AUROC ReDiffuser | ReDiffuser | + fallback | ms/decision R / R+fallback |"
        " decisions with extra rounds | scoring share of a decision |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for key, entry in summary.items():
        maze, mode = key.split("/")
        cal = entry["calibration"]
        r, f = entry["variants"]["rediffuser"], entry["variants"]["fallback"]

        def fmt(value: float | None) -> str:
            return "n/a" if value is None else f"{value:.2f}"

        lines.append(
            f"| {maze} | {mode} | {fmt(cal['diffuser']['auroc'])} | {fmt(cal['rediffuser']['auroc'])} | "
            f"{r['mean']:.1f} | {f['mean']:.1f} | {1000 * r['seconds_per_decision']:.0f} / "
            f"{1000 * f['seconds_per_decision']:.0f} | {100 * entry['fallback']['decisions_with_extra_rounds']:.0f}% | "
            f"{100 * entry['scoring_fraction_of_decision']:.1f}% |"
        )
    lines += [
        "",
        "## Acting on confidence: Diffuser first, ReDiffuser only when the Diffuser's decision has c below a "
        "percentile of the historical decisions' confidences",
        "",
        "| maze | mode | percentile | threshold c | escalated | score | success | ms/decision |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for key, entry in summary.items():
        maze, mode = key.split("/")
        for name, row in entry.get("escalation", {}).items():
            lines.append(
                f"| {maze} | {mode} | {name[1:]} | {row['threshold']:.3g} | {100 * row['escalated']:.0f}% | "
                f"{row['mean']:.1f} ± {row['sem']:.1f} | {100 * row['success_rate']:.0f}% | "
                f"{1000 * row['seconds_per_decision']:.0f} |"
            )
    return "\n".join(lines) + "\n"


def run_experiment(
    preset: str,
    out: Path,
    runs: Path,
    device: torch.device,
    config: Maze2DExperimentConfig | None = None,
    progress: bool = True,
    report: Callable[[str], None] = log,
) -> dict[str, Any]:
    """Run (or resume) the whole experiment set and write per-seed JSON, summary.json, tables.md and figures."""
    config = config or experiment_preset(preset)
    for maze in config.mazes:
        if maze not in MAZES:
            raise ConfigError(f"unknown maze '{maze}'; choose from {', '.join(MAZES)}")
    for mode in config.modes:
        if mode not in MODES:
            raise ConfigError(f"unknown mode '{mode}'; choose single or multi")
    open_experiment(out, preset, config)
    writer = is_writer()
    results = []
    history: dict[str, np.ndarray] = {}
    for maze in config.mazes:
        diffuser_dir = ensure_diffuser(maze, preset, config, runs, device, progress)
        models = ensure_confidence(maze, preset, config, diffuser_dir, out, runs, device, progress)
        history[maze] = models.history
        rediffuser = models.rediffuser
        diffuser = rediffuser.diffuser
        for mode in config.modes:
            for seed in config.seeds:
                path = out / maze / mode / f"seed{seed}.json"
                settings = seed_settings(config, models)
                result = stored_result(path, settings)
                if result is None:
                    report(f"[{maze}/{mode}] seed {seed}: {config.episodes} paired episodes")
                    result, extras = run_seed(maze, mode, seed, config, diffuser, rediffuser, models.threshold)
                    store_result(path, result, settings)
                    if seed == config.seeds[0] and writer:
                        plot_paired_paths(env_name_for(maze), extras, out / maze / f"figure4-{mode}.png")
                results.append(result)
    summary = summarize(results, history)
    if not writer:
        return summary
    write_summary(out, preset, config, summary)
    with atomic_path(out / "tables.md") as tmp:
        tmp.write_text(tables_markdown(summary, config, preset))
    for key, entry in summary.items():
        maze, mode = key.split("/")
        plot_reliability(entry["calibration"], out / maze / f"reliability-{mode}.png", title=f"{maze} ({mode})")
    return summary
