"""KUKA block stacking: Table 1's KUKA row (Diffuser vs ReDiffuser with naive confidence) and Table 4's beta
ablation, on paired episodes, resumable.

Pipeline: the demonstrations (the named ``kuka-stacking`` set, or ``dataset_size`` of them generated into the
dataset cache) -> the preset's Diffuser -> historical decisions from the model itself (pseudo-episodes of 3 plans
chained from reset states, Sec. 3.3.3) -> the confidence model -> for every seed, episodes with the same block
angles (episode ``k`` of seed ``s`` from ``(s, k)``) under every beta of the ablation:

* ``beta = 0`` is Diffuser: one sample per plan at the full horizon (every executed plan is scored by the
  confidence model, for the calibration);
* ``beta > 0`` is ReDiffuser with naive confidence: horizons 96..128 in steps of 8, ``samples_per_horizon`` plans
  each padded to 128 with the last state, ``u = d / (h / 128)^0.8``, a candidate drawn with ``softmax(-beta u)``
  within a horizon, the horizon with the lowest mean ``u`` (``beta = 20``: the paper's ReDiffuser).

Each seed's result is written as soon as it exists and reused when the experiment runs again with the same settings.
"""

from __future__ import annotations

import json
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
from rediffuser.data.kuka_generator import write_kuka
from rediffuser.data.registry import checksum_path, data_dir, generate_once, record_checksum, resolve_dataset
from rediffuser.errors import ConfigError
from rediffuser.evaluation.calibration import auroc
from rediffuser.evaluation.harness import rollout_shard
from rediffuser.evaluation.loading import build_planner
from rediffuser.evaluation.results import paired_gain, summarize_seeds
from rediffuser.experiments._ranks import is_writer, log
from rediffuser.experiments._resume import (
    PRECISION_DOC,
    ensure_confidence,
    ensure_decisions,
    finished_run,
    open_experiment,
    store_result,
    stored_result,
    with_precision,
    write_summary,
)
from rediffuser.planning.diffuser import DiffuserPlanner
from rediffuser.planning.options import PlannerOptions
from rediffuser.planning.rediffuser import ReDiffuserPlanner, load_rediffuser_planner
from rediffuser.tasks import get_task
from rediffuser.training.checkpoint import CHECKPOINT_DIR, load_checkpoint, resolve_checkpoint_dir, weights_digest
from rediffuser.training.runs import prepare_diffuser_run

ENV = "kuka-stacking-v0"
DATASET = "kuka-stacking"


@dataclass
class KukaExperimentConfig:
    """Settings of the KUKA experiment (Table 1's KUKA row, Table 4's beta ablation)."""

    seeds: tuple[int, ...] = doc((0, 1, 2), "evaluation seeds")
    episodes: int = doc(100, "paired episodes per seed and beta (the paper: 100 for Diffuser, 500 for ReDiffuser)")
    sampler: str = doc("ddim", "sampler of every plan: ddpm (the reference), ddim or dpm++2m")
    sampling_steps: int | None = doc(10, "model calls of ddim / dpm++2m")
    precision: str = doc("fp32", PRECISION_DOC)
    decisions: int = doc(3072, "historical decisions, a multiple of 3 (the paper's 49,152)")
    samples_per_horizon: int = doc(8, "ReDiffuser's plans per horizon (the paper's 8)")
    betas: tuple[float, ...] = doc(
        (0.0, 1.0, 2.0, 4.0, 10.0, 20.0), "the ablation's betas (Table 4's); 0 = Diffuser, 20 = the paper's ReDiffuser"
    )
    confidence_preset: str = doc("quick", "preset of the confidence model")
    diffuser_overrides: tuple[str, ...] = field(default=(), metadata={"help": "overrides of the Diffuser preset"})
    dataset_size: int | None = doc(4000, "demonstrations to train on (None: the named set of 12,000)")
    diffuser: str | None = doc(
        None, "a trained KUKA Diffuser (run or checkpoint folder) instead of the preset's; its own confidence model"
    )


def experiment_preset(preset: str) -> KukaExperimentConfig:
    """``quick`` (this machine), ``paper`` (the published protocol) or ``tiny`` (tests)."""
    if preset == "quick":
        return KukaExperimentConfig()
    if preset == "paper":
        return KukaExperimentConfig(
            seeds=(0, 1, 2, 3, 4), sampler="ddpm", sampling_steps=None, decisions=49_152, confidence_preset="paper",
            dataset_size=None,
        )  # fmt: skip
    if preset == "tiny":
        return KukaExperimentConfig(
            seeds=(0, 1), episodes=2, sampling_steps=2, decisions=6, samples_per_horizon=2, betas=(0.0, 20.0),
            confidence_preset="tiny", diffuser_overrides=("train.steps=20", "train.save_every=20"), dataset_size=3,
        )  # fmt: skip
    raise ConfigError(f"unknown experiment preset '{preset}'; choose quick, paper or tiny")


def output_suffix(preset: str, config: KukaExperimentConfig) -> str:
    """Suffix of the default experiment folder ``results/kuka/experiment-<preset><suffix>``: ``-diffuser-<digest>``
    for a Diffuser given with ``--diffuser`` (its seeds never replace the preset model's)."""
    return "" if config.diffuser is None else f"-diffuser-{weights_digest(given_diffuser(config.diffuser))[:8]}"


@dataclass
class KukaModels:
    """What the planners are built from."""

    diffuser_dir: Path
    confidence_dir: Path
    decisions: DecisionSet
    diffuser: DiffuserPlanner
    rediffuser: ReDiffuserPlanner


def training_data(config: KukaExperimentConfig, progress: bool) -> Path:
    """The demonstrations: the named set, or ``dataset_size`` of them in the dataset cache (generated once)."""
    if config.dataset_size is None:
        return resolve_dataset(DATASET, progress=progress)
    path = data_dir() / f"{DATASET}-n{config.dataset_size}-s0.hdf5"

    def write(tmp: Path) -> None:
        log(f"[kuka] generating {config.dataset_size} demonstrations into {path}")
        write_kuka(tmp, config.dataset_size, 0, progress=progress)

    generate_once(path, write)
    if not checksum_path(path).exists():
        record_checksum(path)
    return path


def ensure_models(
    preset: str, config: KukaExperimentConfig, out: Path, runs: Path, device: torch.device, progress: bool
) -> KukaModels:
    """Train (or reuse, or finish) the Diffuser; collect the decisions; train the confidence model."""
    task = get_task("kuka")
    diffuser_config = apply_overrides(task.diffuser_preset(preset), list(config.diffuser_overrides))
    stem = DATASET if config.dataset_size is None else f"{DATASET}-{config.dataset_size}"
    diffuser_dir = runs / f"{stem}-{preset}-diffuser"
    confidence_dir = runs / f"{stem}-{preset}-confidence"
    if config.diffuser is not None:  # the user's model as it is, and a confidence model of its own beside the preset's
        diffuser_dir = given_diffuser(config.diffuser)
        confidence_dir = confidence_dir.with_name(f"{confidence_dir.name}-{weights_digest(diffuser_dir)[:8]}")
    elif not finished_run(diffuser_dir, to_dict(diffuser_config)):
        log(f"[kuka] training the {preset} Diffuser in {diffuser_dir}")
        data = load_d4rl(training_data(config, progress))
        run = prepare_diffuser_run(data, DATASET, task.name, diffuser_config, diffuser_dir, device, progress=progress)
        run.trainer.fit()
    options = PlannerOptions(
        sampler=config.sampler, steps=config.sampling_steps, candidates=1, precision=config.precision
    )
    diffuser = build_planner("diffuser", diffuser_dir, ENV, device, options)
    assert isinstance(diffuser, DiffuserPlanner)
    decisions = _ensure_decisions(config, diffuser, diffuser_dir, out / "decisions.safetensors", progress)
    ensure_confidence("kuka", decisions, config.confidence_preset, confidence_dir, device, progress)
    rediffuser = load_rediffuser_planner(
        diffuser, confidence_dir / CHECKPOINT_DIR, task.name,
        PlannerOptions(samples_per_horizon=config.samples_per_horizon).resolved(task, DATASET, confidence_planner=True),
    )  # fmt: skip
    return KukaModels(diffuser_dir, confidence_dir / CHECKPOINT_DIR, decisions, diffuser, rediffuser)


def given_diffuser(path: str) -> Path:
    """The checkpoint folder of the Diffuser given with ``--diffuser``, refused unless it is a KUKA Diffuser."""
    folder = resolve_checkpoint_dir(path)
    meta = load_checkpoint(folder).meta
    if (meta.get("kind"), meta.get("task")) != ("diffuser", "kuka"):
        raise ConfigError(
            f"--diffuser {path} is a {meta.get('kind')} model of task {meta.get('task')}, not a KUKA Diffuser; pass a "
            "run of 'rediffuser train diffuser --task kuka'"
        )
    return folder


def _ensure_decisions(
    config: KukaExperimentConfig, planner: DiffuserPlanner, diffuser_dir: Path, path: Path, progress: bool
) -> DecisionSet:
    """The chained historical decisions (collected unless a file of the same Diffuser and count exists)."""
    meta = load_checkpoint(diffuser_dir).meta
    identity = diffuser_identity(planner.diffusion, meta)
    return ensure_decisions(
        "kuka", path, "kuka",
        lambda d: len(d) == config.decisions and d.source.get("weights_sha256") == identity["weights_sha256"],
        lambda: collect_decisions(
            planner, "kuka", config.decisions, 1, 64, torch.Generator().manual_seed(12345), progress=progress,
            source_meta=meta,
        ),
        f"{config.decisions} decisions chained from the model's own plans",
    )  # fmt: skip


def seed_settings(config: KukaExperimentConfig, models: KukaModels) -> dict[str, Any]:
    """Everything a seed's results depend on besides the seed; stored results are reused only when it matches."""
    keys = ("episodes", "sampler", "sampling_steps", "samples_per_horizon", "betas")
    settings: dict[str, Any] = {key: getattr(config, key) for key in keys}
    settings = with_precision(settings, models.diffuser.precision)
    settings["decisions"] = models.decisions.fingerprint()
    for role, folder in (("diffuser", models.diffuser_dir), ("confidence", models.confidence_dir)):
        settings[role] = weights_digest(folder)[:16]
    return json.loads(json.dumps(settings))


def beta_label(beta: float) -> str:
    return f"beta={beta:g}"


def run_seed(
    seed: int, config: KukaExperimentConfig, models: KukaModels, figure: Path | None = None, progress: bool = False
) -> dict[str, Any]:
    """Every beta of the ablation on the paired episodes of one seed (same block angles, same generator seed);
    with ``figure``, renders of the first episodes' final scenes under each beta; ``progress``: a bar per beta."""
    task = get_task("kuka")
    variants, renders = {}, {}
    for beta in config.betas:
        planner = ReDiffuserPlanner(models.diffuser, models.rediffuser.confidence, models.rediffuser.options, beta=beta)
        bar = f"seed {seed}, {beta_label(beta)}" if progress else None
        result, _, batch = rollout_shard(planner, task, ENV, config.episodes, seed, progress=bar)
        if figure is not None:
            renders[beta_label(beta)] = [(scene.render(), score) for scene, score in
                                         zip(batch.scenes[:4], result["normalized_scores"], strict=False)]  # fmt: skip
        batch.close()
        variants[beta_label(beta)] = result
    if figure is not None:
        plot_final_scenes(renders, figure)
    return {"env": ENV, "seed": seed, "episodes": config.episodes, "variants": variants}


def plot_final_scenes(renders: dict[str, list[tuple[np.ndarray, float]]], out: Path) -> Path:
    """A grid of final scenes: one row per beta, one column per episode, each titled with its score."""
    from rediffuser.evaluation.plots import pyplot, save_figure

    plt = pyplot()
    rows, columns = len(renders), max(len(images) for images in renders.values())
    fig, axes = plt.subplots(rows, columns, figsize=(2.6 * columns, 2.2 * rows), squeeze=False)
    for axis in axes.flat:
        axis.axis("off")
    for r, (label, images) in enumerate(renders.items()):
        for c, (image, score) in enumerate(images):
            axes[r, c].imshow(image)
            axes[r, c].set_title(f"{label}, episode {c}: {score:.0f}", fontsize=8)
    fig.tight_layout()
    return save_figure(fig, out)


def summarize(results: list[dict[str, Any]], config: KukaExperimentConfig) -> dict[str, Any]:
    """Per beta: the score over seeds (partial credit), full towers, ms per decision, and whether a low confidence
    of the first plan flags an episode that ends below a full tower."""
    summary: dict[str, Any] = {"published": dict(get_task("kuka").published["stacking"])}
    base = [r["variants"][beta_label(0.0)]["normalized_scores"] for r in results]
    for beta in config.betas:
        seeds = [r["variants"][beta_label(beta)] for r in results]
        stats = summarize_seeds([s["normalized_scores"] for s in seeds])
        stats |= paired_gain([s["normalized_scores"] for s in seeds], base)  # over Diffuser (beta 0), per episode
        stats["full_towers"] = float(np.mean([s["success_rate"] for s in seeds]))
        stats["reference_rule"] = summarize_seeds([s["reference_rule_scores"] for s in seeds])["mean"]
        stats["ms_per_decision"] = 1000 * float(np.mean([s["timing"]["seconds_per_decision"] for s in seeds]))
        stats["per_seed_means"] = [float(np.mean(s["normalized_scores"])) for s in seeds]
        confidences = [c for s in seeds for c in s["confidences"]]
        failed = [score < 100.0 for s in seeds for score in s["normalized_scores"]]
        if confidences and all(c is not None for c in confidences):  # low confidence should flag a failure
            stats["first_plan_confidence_auroc"] = auroc(-np.asarray(confidences), np.asarray(failed))
        summary[beta_label(beta)] = stats
    return summary


def table_markdown(summary: dict[str, Any], preset: str, config: KukaExperimentConfig) -> str:
    """Table 1's KUKA row and Table 4's beta ablation beside the published numbers."""
    published = summary["published"]
    lines = [
        f"KUKA stacking, preset {preset}: {len(config.seeds)} seeds x {config.episodes} paired episodes, sampler "
        f"{config.sampler}"
        + (f" ({config.sampling_steps} steps)" if config.sampling_steps else "")
        + f"; paper: Diffuser {published['diffuser']:.1f}, ReDiffuser {published['rediffuser']:.1f}",
        "",
        "| beta | planner | score (mean ± spread across seeds) | paired gain over Diffuser (± s.e.) | full towers | "
        "reference reward rule | ms / decision |",
        "|---|---|---|---|---|---|---|",
    ]
    for beta in config.betas:
        stats = summary[beta_label(beta)]
        planner = "Diffuser" if beta == 0 else ("ReDiffuser (paper's beta)" if beta == 20 else "ReDiffuser")
        lines.append(
            f"| {beta:g} | {planner} | {stats['mean']:.1f} ± {stats['std_across_seeds']:.1f} | "
            f"{stats['gain']:+.1f} ± {stats['gain_sem']:.1f} | {100 * stats['full_towers']:.0f}% | "
            f"{stats['reference_rule']:.1f} | {stats['ms_per_decision']:.0f} |"
        )
    return "\n".join(lines) + "\n"


def run_experiment(
    preset: str,
    out: Path,
    runs: Path,
    device: torch.device,
    config: KukaExperimentConfig | None = None,
    progress: bool = True,
    report: Callable[[str], None] = log,
) -> dict[str, Any]:
    """Run (or resume) the experiment and write per-seed JSON, ``summary.json`` and ``tables.md``."""
    config = config or experiment_preset(preset)
    if 0.0 not in config.betas:
        raise ConfigError("the beta ablation needs beta 0 (Diffuser) as its baseline; add 0 to --betas")
    open_experiment(out, preset, config)
    models = ensure_models(preset, config, out, runs, device, progress)
    settings = seed_settings(config, models)
    results = []
    for seed in config.seeds:
        path = out / f"seed{seed}.json"
        result = stored_result(path, settings)
        if result is None:
            report(f"[kuka] seed {seed}: {config.episodes} paired episodes x {len(config.betas)} betas")
            figure = out / "final-scenes.png" if seed == config.seeds[0] and is_writer() else None
            result = store_result(path, run_seed(seed, config, models, figure, progress), settings)
        results.append(result)
    summary = summarize(results, config)
    if not is_writer():
        return summary
    write_summary(out, preset, config, summary)
    with atomic_path(out / "tables.md") as tmp:
        tmp.write_text(table_markdown(summary, preset, config))
    return summary
