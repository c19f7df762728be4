"""ReDiffuser on locomotion: the paper's Table 3 (BC, Diffuser, ReDiffuser) on the D4RL-style datasets, resumable.

For every dataset: train (or reuse) the preset's Diffuser and value function, collect the value-guided historical
decisions (``candidates`` samples at environment reset states, the top ``keep`` by value: the reference code;
``keep = 1`` is the paper's sentence), train the confidence model, then for every seed run *paired* episodes (the
same reset states, ``1000 * seed + k``) with

* ``diffuser``: at every step, ``candidates`` value-guided plans from the current state, the first action of the
  best by value executed (Diffuser's locomotion protocol); every executed decision is scored by the confidence
  model (ReDiffuser with beta = 0 is exactly this planner, only annotated);
* ``rediffuser``: value-embedded planning (Sec. 3.3.2, Eq. 10-11): the same candidates, the top ``k`` by value
  kept, one drawn with probability ``softmax(-scaling * d)`` (the dataset's published k and scaling unless set).

Each seed's result is written as soon as it exists and reused when the experiment runs again with the same
settings (an interrupted experiment resumes; so do the training runs it starts); within a seed, each planner's
half is kept as soon as it exists, so an interruption loses at most one planner's episodes. Figures: Table 3 as bars
(``table3.png``) and, per dataset, the paper's Figure 5 (the plan made at t = 0 against the visited states, from a
short episode of each planner: ``figure5.png`` and its data).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from rediffuser._io import atomic_path, exclusive_lock
from rediffuser.confidence import DecisionSet, collect_decisions
from rediffuser.confidence.decisions import dataset_states
from rediffuser.confidence.identity import diffuser_identity
from rediffuser.config import apply_overrides, doc, to_dict
from rediffuser.data.hdf5 import load_d4rl
from rediffuser.data.registry import generate_once, recipe, resolve_dataset, write_locomotion
from rediffuser.envs.locomotion import MAX_EPISODE_STEPS, LocomotionEpisodes
from rediffuser.errors import ConfigError
from rediffuser.evaluation.calibration import fall_warning
from rediffuser.evaluation.harness import rollout_seed, rollout_shard
from rediffuser.evaluation.loading import build_planner
from rediffuser.evaluation.plots import plot_planned_vs_executed, pyplot, save_figure
from rediffuser.evaluation.results import spread_difference_test, summarize_seeds
from rediffuser.experiments._parallel import available_cores, core_shares, run_in_workers
from rediffuser.experiments._ranks import is_writer, log
from rediffuser.experiments._resume import (
    PRECISION_DOC,
    ensure_confidence,
    ensure_decisions,
    finished_run,
    open_experiment,
    shipped_if_preset,
    store_result,
    stored_result,
    with_precision,
    write_summary,
)
from rediffuser.planning.diffuser import DiffuserPlanner
from rediffuser.planning.options import GuideOptions, PlannerOptions
from rediffuser.planning.rediffuser import ReDiffuserPlanner, load_rediffuser_planner
from rediffuser.tasks import Task, dataset_level, task_of_dataset
from rediffuser.tasks.locomotion import ENVIRONMENTS, LEVELS
from rediffuser.training.checkpoint import (
    CHECKPOINT_DIR,
    load_checkpoint,
    require_same_data,
    resolve_checkpoint_dir,
    weights_digest,
)
from rediffuser.training.runs import prepare_diffuser_run, prepare_value_run
from rediffuser.training.trainer import distributed_rank

DATASETS = tuple(f"{env}-{level}-v2" for level in LEVELS for env in ENVIRONMENTS)
SUMMARY_LOCK = ".summary.lock"
"""The lock file, in the experiment folder, held while ``summary.json`` is merged with this run's rows and written."""


@dataclass
class LocomotionExperimentConfig:
    """Settings of the locomotion experiment (Table 3)."""

    datasets: tuple[str, ...] = doc(DATASETS, "datasets to run (the nine D4RL-style names)")
    seeds: tuple[int, ...] = doc((0, 1, 2), "evaluation seeds")
    episodes: int = doc(10, "episodes per seed (the paper's 10)")
    max_episode_steps: int = doc(MAX_EPISODE_STEPS, "steps after which an episode ends (1000 as D4RL)")
    candidates: int = doc(64, "value-guided samples per decision, for both planners and the decisions")
    sampler: str = doc("ddpm", "sampler of both planners: ddpm (the reference), ddim or dpm++2m")
    sampling_steps: int | None = doc(None, "model calls of ddim / dpm++2m")
    precision: str = doc("fp32", PRECISION_DOC)
    conv: str = doc(
        "direct",
        "the denoiser's kernel-5 convolutions: direct, winograd (F(4, 5), equal up to float32 rounding) or auto "
        "(on CPUs the faster of the two, measured on the model at startup; direct on GPUs)",
    )
    compile: bool = doc(
        False,
        "torch.compile the denoiser and value network (two compilations: the first batch, then a dynamic batch as "
        "episodes end); recorded in each seed's result, not matched: a seed stored with or without it is reused",
    )
    guide_scale: float | None = doc(
        None,
        "value-guidance step of both planners and of the decisions (None: the dataset's published one; 0: no "
        "guidance, the candidates still ranked by value)",
    )
    decisions: int = doc(4096, "historical decisions for the confidence model (the paper's 4,096)")
    keep: int = doc(4, "decisions kept per start state, the top ones by value (the reference code 4; paper 1)")
    decision_states: str = doc(
        "reset",
        "start states of the historical decisions: reset (the paper: environment reset states) or dataset (beyond "
        "the paper: states drawn from the offline dataset, which cover the states planned from mid-episode)",
    )
    # the field's default stays "quick": a folder's experiment.json written before the field existed was made with it
    # (``_resume.check_same_experiment`` reads a missing field as this default); the presets set their own
    confidence_preset: str = doc(
        "quick",
        "preset of the confidence model: reference (the quick and paper presets' choice: the reference code's "
        "Euclidean norm on raw states, the distance its published (k, scaling) were chosen with; also its "
        "augmentation, batch 512 and 100 epochs) or quick / paper (the paper's squared distance on standardized "
        "inputs: with the published scaling a hard argmin over the top k)",
    )
    top_k: int | None = doc(None, "value-embedded planning's k (None: the dataset's published one)")
    scaling: float | None = doc(None, "value-embedded planning's scaling (None: the dataset's published one)")
    elite: int = doc(
        1,
        "the Diffuser half executes the mean first action of its elite best candidates by value (beyond the paper; "
        "1: the best one's, as the paper); ReDiffuser and the decisions are unchanged",
    )
    expected_action: bool = doc(
        False,
        "the ReDiffuser half executes the first action averaged under its selection probabilities (the top k "
        "weighted by exp(-scaling d)) instead of the drawn candidate's (beyond the paper); the Diffuser half and "
        "the decisions are unchanged",
    )
    diffuser: str | None = doc(
        None, "a trained Diffuser (run, checkpoint or shipped:NAME) instead of the preset's; one dataset only"
    )
    value: str | None = doc(None, "a trained value model instead of the preset's; one dataset only")
    diffuser_overrides: tuple[str, ...] = field(default=(), metadata={"help": "overrides of the Diffuser preset"})
    value_overrides: tuple[str, ...] = field(default=(), metadata={"help": "overrides of the value preset"})
    dataset_size: int | None = doc(None, "transitions of a smaller training dataset (None: the full named one)")


def experiment_preset(preset: str) -> LocomotionExperimentConfig:
    """``quick`` (this machine: DPM-Solver++ 5 steps, no value guidance), ``paper`` (the published protocol) or
    ``tiny`` (tests).

    The quick preset ranks unguided candidates by value: on the quick hopper-medium models, guidance at the published
    scale cost 16 points (57.3 guided against 73.6 unguided at 30k steps, ``results/locomotion/README.md``), and a
    zero scale skips the value gradients (3.45x cheaper per decision).

    It plans with the faster convolutions measured on the CPU (``conv="auto"``): Winograd on the AVX2-only AMD
    EPYC, 1.14x per hopper decision step there, 1.34x with ``compile``; direct on the AVX-512 AMD EPYC (Zen 5),
    where Winograd measured 0.83x (``benchmarks/locomotion_step.py``). The committed quick seeds ran Winograd
    (their ``settings.conv``); ``--conv winograd`` reproduces and resumes them on any CPU. Compiling is left off by
    default until it is measured on a quiet core with its compile time and a shrinking batch (two compilations of a
    few minutes each on one AMD core, then about 1.3x per decision on a shared core: ``DEVELOPMENT.md``).

    Both the quick and the paper preset score candidates with the ``reference`` confidence preset: the published
    (k, scaling) of every dataset were chosen with the reference code's distance (Euclidean, raw states), and on the
    nine quick datasets it scores 53.0 against the Diffuser's 51.8 where the paper's squared standardized distance
    scores 50.6 (``results/locomotion/README.md``). With it the choice among the top k is close to uniform
    (entropy / log k 0.98-1.00 in the selection probe), and its distance does not warn of falls; the squared
    distance (``confidence_preset="quick"``) does (AUROC 0.99-1.00)."""
    if preset == "quick":
        return LocomotionExperimentConfig(
            sampler="dpm++2m", sampling_steps=5, guide_scale=0.0, conv="auto", confidence_preset="reference"
        )
    if preset == "paper":
        return LocomotionExperimentConfig(confidence_preset="reference")
    if preset == "tiny":
        steps = ("train.steps=20", "train.save_every=20", "train.log_every=10")
        return LocomotionExperimentConfig(
            datasets=("hopper-medium-v2",),
            seeds=(0, 1),
            episodes=2,
            max_episode_steps=6,
            candidates=4,
            sampler="ddim",
            sampling_steps=2,
            decisions=8,
            keep=2,
            confidence_preset="tiny",
            diffuser_overrides=steps,
            value_overrides=steps,
            dataset_size=3000,
        )
    raise ConfigError(f"unknown experiment preset '{preset}'; choose quick, paper or tiny")


@dataclass
class DatasetModels:
    """What the planners of one dataset are built from."""

    diffuser_dir: Path
    value_dir: Path
    confidence_dir: Path
    decisions: DecisionSet
    diffuser: DiffuserPlanner
    rediffuser: ReDiffuserPlanner


def training_data(name: str, config: LocomotionExperimentConfig, runs: Path, progress: bool) -> Path:
    """The dataset's file: the cached named dataset, or a smaller one generated into ``runs`` (tests)."""
    if config.dataset_size is None:
        return resolve_dataset(name, progress=progress)
    return generate_once(
        runs / f"{name}-{config.dataset_size}.hdf5",
        lambda tmp: write_locomotion(tmp, recipe(name), size=config.dataset_size, progress=progress),
    )


def ensure_models(
    name: str, preset: str, config: LocomotionExperimentConfig, out: Path, runs: Path, device: torch.device,
    progress: bool,
) -> DatasetModels:  # fmt: skip
    """Train (or reuse, or finish) the dataset's Diffuser, value function and confidence model (a Diffuser or value
    model given in ``config`` is used as it is, and so is a shipped one of exactly the preset's settings)."""
    task = task_of_dataset(name)
    diffuser_config = apply_overrides(task.diffuser_preset(preset), list(config.diffuser_overrides))
    value_config = apply_overrides(task.value_preset(preset), list(config.value_overrides))
    stem = name if config.dataset_size is None else f"{name}-{config.dataset_size}"
    own_diffuser, own_value = runs / f"{stem}-{preset}-diffuser", runs / f"{stem}-{preset}-value"
    confidence_dir = runs / (
        f"{stem}-{preset}-confidence{_states_suffix(config)}{_decisions_suffix(preset, config)}"
        f"{_confidence_suffix(preset, config)}"
    )
    shipped = name.removesuffix("-v2") + f"-{preset}" if config.dataset_size is None else ""
    if config.diffuser is not None:  # its own confidence model, beside the preset's
        diffuser_dir = _given_model(config.diffuser, name, "--diffuser")
        confidence_dir = confidence_dir.with_name(f"{confidence_dir.name}-{weights_digest(diffuser_dir)[:8]}")
    else:  # the package's own model of this preset when it ships one, else the run trained here
        diffuser_dir = shipped_if_preset(own_diffuser, to_dict(diffuser_config), f"{shipped}-diffuser")
    if config.value is not None:
        value_dir = _given_model(config.value, name, "--value")
    else:
        value_dir = shipped_if_preset(own_value, to_dict(value_config), f"{shipped}-value")
    # one process at a time trains, collects and fits a dataset's models (``--jobs``: the other workers of the
    # dataset wait here, then reuse them); under torchrun the ranks do it together, unlocked
    alone = distributed_rank()[1] == 1
    with exclusive_lock(runs / f".{stem}-{preset}.lock") if alone else contextlib.nullcontext():
        data = None
        if diffuser_dir == own_diffuser and not finished_run(diffuser_dir, to_dict(diffuser_config)):
            log(f"[{name}] training the {preset} Diffuser in {diffuser_dir}")
            data = load_d4rl(training_data(name, config, runs, progress))
            prepare_diffuser_run(
                data, name, task.name, diffuser_config, diffuser_dir, device, progress=progress
            ).trainer.fit()
        if value_dir == own_value and not finished_run(value_dir, to_dict(value_config)):
            log(f"[{name}] training the {preset} value function in {value_dir}")
            data = data or load_d4rl(training_data(name, config, runs, progress))
            run = prepare_value_run(
                data, name, task.name, value_config, value_dir, device, diffuser_checkpoint=diffuser_dir,
                progress=progress,
            )  # fmt: skip
            run.trainer.fit()
        diffuser = _diffuser_planner(diffuser_dir, value_dir, task, config, device)
        decisions_path = out / name / f"decisions{_states_suffix(config)}.safetensors"

        def starts() -> np.ndarray | None:  # drawn only when the decisions are collected
            if config.decision_states == "reset":
                return None
            training = data or load_d4rl(training_data(name, config, runs, progress))
            require_same_data(load_checkpoint(diffuser_dir).meta, training.fingerprint(), f"the dataset {name}")
            count = config.decisions // config.keep
            return dataset_states(training.observations, count, torch.Generator().manual_seed(0))

        decisions = _ensure_decisions(name, task, config, diffuser, diffuser_dir, decisions_path, progress, starts)
        ensure_confidence(name, decisions, config.confidence_preset, confidence_dir, device, progress)
    options = PlannerOptions(
        value=value_dir,
        samples_per_horizon=config.candidates,
        top_k=config.top_k,
        beta=config.scaling,
        expected_action=config.expected_action,
    ).resolved(task, name, confidence_planner=True)
    rediffuser = load_rediffuser_planner(diffuser, confidence_dir / CHECKPOINT_DIR, task.name, options)
    return DatasetModels(diffuser_dir, value_dir, confidence_dir / CHECKPOINT_DIR, decisions, diffuser, rediffuser)


def _confidence_suffix(preset: str, config: LocomotionExperimentConfig) -> str:
    """Run-folder suffix of a confidence model whose preset is not named like the experiment preset: its own
    folder, as :func:`ensure_confidence` would replace a model of other settings in a shared one; the names do not
    depend on which confidence preset an experiment preset defaults to."""
    return "" if config.confidence_preset == preset else f"-{config.confidence_preset}-preset"


def _decisions_suffix(preset: str, config: LocomotionExperimentConfig) -> str:
    """Run-folder suffix of a confidence model trained on decisions collected with other collection settings than
    the preset's (``-guide-<scale>``, ``-candidates-<n>``, ``-decisions-<n>``, ``-keep-<n>``): its own folder, as
    :func:`ensure_confidence` replaces a model of other decisions in a shared one, and an experiment of the
    preset's settings would then train its model again (other weights on another CPU kind: its seeds rerun)."""
    default = experiment_preset(preset)
    suffix = ""
    if config.guide_scale != default.guide_scale:
        suffix += "-guide-" + ("published" if config.guide_scale is None else f"{config.guide_scale:g}")
    for key in ("candidates", "decisions", "keep"):
        if getattr(config, key) != getattr(default, key):
            suffix += f"-{key}-{getattr(config, key)}"
    return suffix


IDENTITY = ("confidence_preset", "decision_states", "top_k", "scaling", "elite", "expected_action")
"""The config fields that make another experiment (its own folder: see :func:`output_suffix`) rather than a changed
run of this one."""


def output_suffix(preset: str, config: LocomotionExperimentConfig) -> str:
    """Suffix of the default experiment folder ``results/locomotion/experiment-<preset><suffix>`` for the
    :data:`IDENTITY` fields that differ from the preset's: ``-<states>-states``, ``-<confidence preset>``,
    ``-top-k-<k>``, ``-scaling-<scaling>``, ``-elite-<K>``, ``-expected-action`` (e.g. ``experiment-quick-quick``:
    the quick preset with the quick confidence preset)."""
    suffix = _states_suffix(config)  # every preset collects at reset states; refuses an unknown state set
    default = experiment_preset(preset)
    if config.confidence_preset != default.confidence_preset:
        suffix += f"-{config.confidence_preset}"
    if config.top_k != default.top_k:
        suffix += f"-top-k-{config.top_k}"
    if config.scaling != default.scaling:
        suffix += f"-scaling-{config.scaling:g}"
    if config.elite != default.elite:
        suffix += f"-elite-{config.elite}"
    if config.expected_action != default.expected_action:
        suffix += "-expected-action"
    return suffix


DECISION_STATES = ("reset", "dataset")


def _states_suffix(config: LocomotionExperimentConfig) -> str:
    """File-name suffix of the decisions and confidence model collected at other than reset states (their own
    files, so the reset states' ones, which stored seeds name, stay)."""
    if config.decision_states not in DECISION_STATES:
        raise ConfigError(
            f"unknown --decision-states '{config.decision_states}'; choose one of {', '.join(DECISION_STATES)}"
        )
    return "" if config.decision_states == "reset" else f"-{config.decision_states}-states"


def _given_model(path: str, dataset: str, option: str) -> Path:
    """The checkpoint folder of a model given by the user, refused unless it was trained on ``dataset``."""
    folder = resolve_checkpoint_dir(path)
    trained_on = load_checkpoint(folder).meta["dataset"]["name"]
    if trained_on != dataset:
        raise ConfigError(f"{option} {path} was trained on {trained_on}, not {dataset}; pass a model of {dataset}")
    return folder


def _diffuser_planner(
    diffuser_dir: Path, value_dir: Path, task: Task, config: LocomotionExperimentConfig, device: torch.device
) -> DiffuserPlanner:
    options = PlannerOptions(
        sampler=config.sampler,
        steps=config.sampling_steps,
        candidates=config.candidates,
        value=value_dir,
        guide=GuideOptions(scale=config.guide_scale),
        precision=config.precision,
        conv=config.conv,
        compile=config.compile,
        elite=config.elite,
    )
    planner = build_planner("diffuser", diffuser_dir, task.env_ids[0], device, options)
    assert isinstance(planner, DiffuserPlanner)
    return planner


def _ensure_decisions(
    name: str, task: Task, config: LocomotionExperimentConfig, planner: DiffuserPlanner, diffuser_dir: Path,
    path: Path, progress: bool, starts: Callable[[], np.ndarray | None],
) -> DecisionSet:  # fmt: skip
    """The value-guided historical decisions (collected unless a file of the same Diffuser and counts exists), at
    reset states or at ``starts()``."""
    meta = load_checkpoint(diffuser_dir).meta
    identity = diffuser_identity(planner.diffusion, meta)

    def fits(decisions: DecisionSet) -> bool:
        return (
            len(decisions) == config.decisions
            and decisions.samples_per_condition == config.keep
            and decisions.source.get("weights_sha256") == identity["weights_sha256"]
            and decisions.info.get("planner", {}).get("guide") == planner.describe()["guide"]
            and decisions.info.get("starts_from", "reset") == config.decision_states
        )

    def collect() -> DecisionSet:
        return collect_decisions(
            planner, task, config.decisions, config.candidates, max(1, 256 // config.candidates),
            torch.Generator().manual_seed(12345), progress=progress, source_meta=meta, keep=config.keep,
            starts=starts(), starts_from=config.decision_states,
        )  # fmt: skip

    ranked = "value-ranked (unguided)" if config.guide_scale == 0 else "value-guided"
    what = f"{config.decisions} {ranked} decisions (top {config.keep} of {config.candidates})"
    what += f" at {config.decision_states} states"
    return ensure_decisions(name, path, task.name, fits, collect, what)


def seed_settings(config: LocomotionExperimentConfig, models: DatasetModels) -> dict[str, Any]:
    """Everything a seed's results depend on besides the seed; stored results are reused only when it matches."""
    keys = ("episodes", "max_episode_steps", "candidates", "sampler", "sampling_steps")
    settings: dict[str, Any] = {key: getattr(config, key) for key in keys}
    settings = with_precision(settings, models.diffuser.precision)
    if config.guide_scale is not None:  # the published scale keeps the settings earlier results were stored with
        settings["guide_scale"] = config.guide_scale
    if models.diffuser.conv != "direct":  # direct convolutions keep the settings earlier results were stored with
        settings["conv"] = models.diffuser.conv
    if models.diffuser.elite != 1:  # the paper's single best keeps the settings earlier results were stored with
        settings["elite"] = models.diffuser.elite
    settings["rediffuser"] = {k: models.rediffuser.describe()[k] for k in ("beta", "top_k", "selection")}
    if models.rediffuser.expected_action:  # the drawn candidate keeps the settings earlier results were stored with
        settings["rediffuser"]["expected_action"] = True
    if config.decision_states != "reset":  # reset states keep the settings earlier results were stored with
        settings["decision_states"] = config.decision_states
    settings["decisions"] = models.decisions.fingerprint()
    folders = {"diffuser": models.diffuser_dir, "value": models.value_dir, "confidence": models.confidence_dir}
    for role, folder in folders.items():
        settings[role] = weights_digest(folder)[:16]
    return json.loads(json.dumps(settings))


def paired_planners(models: DatasetModels) -> dict[str, ReDiffuserPlanner]:
    """The two planners of a paired seed: ``diffuser`` (ReDiffuser's options at beta 0: the Diffuser, its top k
    scored, so that every executed decision has a confidence) and ``rediffuser``."""
    options = models.rediffuser.options.with_(beta=0.0, expected_action=False)
    scored_diffuser = ReDiffuserPlanner(models.diffuser, models.rediffuser.confidence, options)
    return {"diffuser": scored_diffuser, "rediffuser": models.rediffuser}


def variant_path(seed_path: Path, label: str) -> Path:
    """Where one planner's half of a seed is kept until the whole seed is stored (``seed0.diffuser.part.json``)."""
    return seed_path.with_name(f"{seed_path.stem}.{label}.part.json")


def run_seed(
    name: str,
    seed: int,
    config: LocomotionExperimentConfig,
    models: DatasetModels,
    progress: bool = False,
    keep: tuple[Path, dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """Both planners on the paired episodes of one seed (same reset states, same generator seed).

    With ``keep = (seed path, settings)`` each planner's result is stored beside the seed's path
    (:func:`variant_path`) as soon as it exists and reused when it was computed with those settings, so that an
    interrupted seed loses at most the planner it was running (each planner's episodes draw from their own
    streams: a reused half equals a recomputed one). The caller removes the halves once the seed is stored."""
    task = task_of_dataset(name)
    env = task.env_ids[0]
    variants = {}
    for label, planner in paired_planners(models).items():
        part = None if keep is None else variant_path(keep[0], label)
        part_settings = None if keep is None else {**keep[1], "compiled": config.compile}  # one flag per seed
        stored = None if part is None else stored_result(part, part_settings)
        if stored is not None:
            variants[label] = stored["variant"]
            continue

        def batch(first: int, count: int) -> LocomotionEpisodes:
            return LocomotionEpisodes(env, count, seed, max_steps=config.max_episode_steps, first=first)

        bar = f"{name} seed {seed} {label}" if progress else None
        variants[label], _, _ = rollout_shard(planner, task, env, config.episodes, seed, make_batch=batch, progress=bar)
        if part is not None:
            store_result(part, {"variant": variants[label]}, part_settings)
    return {
        "dataset": name,
        "env": env,
        "seed": seed,
        "episodes": config.episodes,
        # recorded, not matched, so that a folder's seeds may be planned compiled beside eager ones (float rounding
        # and time per decision differ; the summary counts compiled seeds). The convolution algorithm, which also
        # changes rounding only, stays matched: every seed of a folder plans with the same one.
        "compiled": config.compile,
        **({"short_kernels": True} if _takes_short_kernels(models) else {}),  # recorded as compiled is
        "variants": variants,
    }


def _takes_short_kernels(models: DatasetModels) -> bool:
    """Whether the Diffuser plans on the short-sequence kernels (HalfCheetah's 4-step U-Net since the fifteenth
    session; seeds stored before planned on oneDNN's convolutions, a difference of float rounding only)."""
    diffusion = models.diffuser.diffusion
    takes = getattr(diffusion.model, "takes_short_kernels", None)
    return bool(takes and takes(diffusion.horizon))


def figure5_traces(name: str, models: DatasetModels) -> dict[str, Any]:
    """The data of the paper's Figure 5: seed 0's first reset state, run for one plan's horizon by each planner (a
    short episode of its own, beside the scored seeds): the plan made at t = 0 and the states then visited."""
    task = task_of_dataset(name)
    env, horizon = task.env_ids[0], models.diffuser.horizon
    traces = {}
    for label, planner in paired_planners(models).items():
        _, plans, batch = rollout_seed(planner, task, env, 1, 0, batch=LocomotionEpisodes(env, 1, 0, max_steps=horizon))
        traces[label] = {
            "planned": np.round(plans[0].observations, 5).tolist(),
            "executed": np.round(np.stack(batch.first_states), 5).tolist(),
        }
    return {"dataset": name, "env": env, "seed": 0, "episode": 0, "steps": horizon, "traces": traces}


def write_figure5(name: str, folder: Path, models: DatasetModels, settings: dict[str, Any]) -> Path:
    """``figure5.json`` (reused while the seeds' settings hold) and ``figure5.png``: planned against executed
    states of both planners, per dimension and as the mean absolute bias over time."""
    path = folder / "figure5.json"
    data = stored_result(path, settings)
    if data is None:
        log(f"[{name}] Figure 5: one short episode per planner")
        data = store_result(path, figure5_traces(name, models), settings)
    traces = {label: (np.asarray(t["planned"]), np.asarray(t["executed"])) for label, t in data["traces"].items()}
    title = f"{name}: the plan made at t = 0 against the visited states (seed 0, first reset state)"
    return plot_planned_vs_executed(traces, folder / "figure5.png", title)


def plot_table3(summary: dict[str, Any], out: Path) -> Path:
    """Table 3 as bars per dataset: BC, Diffuser and ReDiffuser (ours; error bars: the spread across seeds) with
    the paper's numbers as black markers."""
    plt = pyplot()
    names = list(summary)
    columns = (("bc", "BC"), ("diffuser", "Diffuser"), ("rediffuser", "ReDiffuser"))
    width = 0.27
    fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(names) + 2), 4.2))
    for i, (key, label) in enumerate(columns):
        x = np.arange(len(names)) + (i - 1) * width
        ours = [summary[n].get(key, {}) for n in names]
        means = [o.get("mean", np.nan) for o in ours]
        spread = [o.get("std_across_seeds", 0.0) for o in ours]
        ax.bar(x, means, width, yerr=spread, capsize=2, label=f"{label} (ours)")
        paper = [summary[n]["published"].get(key, np.nan) for n in names]
        ax.scatter(x, paper, color="black", marker="_", s=120, zorder=3, label="paper" if i == 0 else None)
    ax.set_xticks(np.arange(len(names)), [n.removesuffix("-v2") for n in names], rotation=20, ha="right")
    ax.set_xlim(-0.6, len(names) - 0.4)
    ax.set_ylabel("normalized score")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save_figure(fig, out)


def summarize(results: list[dict[str, Any]], bc_dir: Path | None = None) -> dict[str, Any]:
    """Per dataset and planner: score statistics over seeds, falls, ms per step, beside the published columns."""
    summary: dict[str, Any] = {}
    for name in dict.fromkeys(r["dataset"] for r in results):
        rows = [r for r in results if r["dataset"] == name]
        task = task_of_dataset(name)
        level = dataset_level(name) or ""
        entry: dict[str, Any] = {"published": dict(task.published.get(level, {})), "seeds": [r["seed"] for r in rows]}
        entry["compiled_seeds"] = sum(map(was_compiled, rows))
        short = sum(bool(r.get("short_kernels")) for r in rows)
        if short:  # only HalfCheetah's seeds since the fifteenth session: earlier rows stay as they were written
            entry["short_kernel_seeds"] = short
        for label in ("diffuser", "rediffuser"):
            seeds = [r["variants"][label] for r in rows]
            stats = summarize_seeds([s["normalized_scores"] for s in seeds])
            stats["falls"] = int(sum(s["falls"] for s in seeds))
            stats["ms_per_decision"] = 1000 * float(np.mean([s["timing"]["seconds_per_decision"] for s in seeds]))
            stats["ms_per_call"] = 1000 * float(np.mean([s["timing"]["seconds_per_call"] for s in seeds]))
            stats["per_seed_means"] = [float(np.mean(s["normalized_scores"])) for s in seeds]
            stats["per_seed_scores"] = [[float(x) for x in s["normalized_scores"]] for s in seeds]
            stats["fall_warning"] = fall_warning(
                [c for s in seeds for c in s["executed_confidences"]],
                [n for s in seeds for n in s["lengths"]],
                [f for s in seeds for f in s["fell"]],
            )
            entry[label] = stats
        bc_path = None if bc_dir is None else bc_dir / f"{name}.json"
        if bc_path is not None and bc_path.exists():
            entry["bc"] = json.loads(bc_path.read_text())["overall"]
        summary[name] = entry
    return summary


def table3_totals(summary: dict[str, Any]) -> dict[str, Any]:
    """Table 3's bottom line over the datasets that ``summary`` holds: the average score of each planner (and of BC
    and the published columns over the same datasets), how many datasets the Diffuser beats BC on, on how many
    ReDiffuser scores at least the Diffuser and has the smaller spread across seeds (the paper's reliability claim),
    and the average spreads (the spread counted over the datasets with at least two seeds)."""
    names = list(summary)
    with_bc = [n for n in names if "bc" in summary[n]]
    several_seeds = [n for n in names if summary[n]["diffuser"].get("seeds", 2) > 1]  # a spread needs two seeds

    def average(values: list[float]) -> float | None:
        return float(np.mean(values)) if values else None

    def spread(name: str, label: str) -> float:
        return summary[name][label]["std_across_seeds"]

    published = {
        label: average([summary[n]["published"][label] for n in names])
        if all(label in summary[n]["published"] for n in names)
        else None
        for label in ("bc", "diffuser", "rediffuser")
    }
    return {
        "datasets": len(names),
        "diffuser_mean": average([summary[n]["diffuser"]["mean"] for n in names]),
        "rediffuser_mean": average([summary[n]["rediffuser"]["mean"] for n in names]),
        "bc_mean": average([summary[n]["bc"]["mean"] for n in with_bc]) if len(with_bc) == len(names) else None,
        "published": published,
        "diffuser_beats_bc": sum(summary[n]["diffuser"]["mean"] > summary[n]["bc"]["mean"] for n in with_bc),
        "datasets_with_bc": len(with_bc),
        "rediffuser_at_least_diffuser": sum(
            summary[n]["rediffuser"]["mean"] >= summary[n]["diffuser"]["mean"] for n in names
        ),
        "rediffuser_smaller_spread": sum(spread(n, "rediffuser") < spread(n, "diffuser") for n in several_seeds),
        "datasets_with_several_seeds": len(several_seeds),
        "diffuser_mean_spread": average([spread(n, "diffuser") for n in names]),
        "rediffuser_mean_spread": average([spread(n, "rediffuser") for n in names]),
        "spread_test": spread_test(summary, several_seeds),
    }


def spread_test(summary: dict[str, Any], names: list[str]) -> dict[str, Any] | None:
    """:func:`~rediffuser.evaluation.results.spread_difference_test` of ReDiffuser against the Diffuser over the
    datasets of ``names`` whose rows keep their episode scores (``per_seed_scores``; rows summarized before the
    thirty-third session lack them and are left out), or None when there is none."""
    pairs, tested = [], []
    for name in names:
        scores = [summary[name][label].get("per_seed_scores") for label in ("diffuser", "rediffuser")]
        if all(scores) and len(scores[0]) == len(scores[1]) and len({len(s) for seeds in scores for s in seeds}) == 1:
            pairs.append(np.array(scores))
            tested.append(name)
    return {"tested": tested, **spread_difference_test(pairs)} if pairs else None


def was_compiled(result: dict[str, Any]) -> bool:
    """Whether a stored seed planned compiled: its ``compiled`` flag, or ``compile`` in the settings of a seed
    stored before that flag."""
    return bool(result.get("compiled", result.get("settings", {}).get("compile", False)))


def row_config(config: dict[str, Any]) -> dict[str, Any]:
    """What makes rows of different runs comparable: the experiment config (as stored in JSON) without the
    datasets and seeds it ran, and without ``compile`` and ``conv`` (they change float rounding only; each seed
    records the convolutions it planned with)."""
    return {
        k: v for k, v in json.loads(json.dumps(config)).items() if k not in ("datasets", "seeds", "compile", "conv")
    }


def with_earlier_datasets(
    summary: dict[str, Any], out: Path, preset: str, config: LocomotionExperimentConfig
) -> dict[str, Any]:
    """``summary``, each row marked with its :func:`row_config` and seeds, with the rows of the datasets that an
    earlier run summarized in ``out`` and this run did not name, when that run's preset and row config are this
    run's (so that a folder filled one dataset at a time shows every row; a row of other planner settings is left
    out, its seed files stay), in :data:`DATASETS` order."""
    path = out / "summary.json"
    earlier = json.loads(path.read_text()) if path.exists() else {}
    current = row_config(config.__dict__)
    for row in summary.values():
        row["config"] = current
    rows = earlier.get("summary", {}) if earlier.get("preset") == preset else {}
    file_config = row_config(earlier.get("config", {}))  # the rows written before rows carried their config
    kept = {
        name: row
        for name, row in rows.items()
        if name not in summary and row_config(row.get("config", file_config)) == current
    }
    merged = {**kept, **summary}
    order = {name: i for i, name in enumerate(DATASETS)}
    return dict(sorted(merged.items(), key=lambda item: order.get(item[0], len(order))))


def table_markdown(
    summary: dict[str, Any], preset: str, config: LocomotionExperimentConfig, totals: dict[str, Any] | None = None
) -> str:
    """Table 3 beside the published columns (normalized score, mean +- spread across seeds); ``totals``: its
    :func:`table3_totals`, when the caller has them (the spread test is not cheap)."""
    lines = [
        f"Locomotion, preset {preset}: paired episodes, {config.candidates} candidates, sampler {config.sampler}"
        + (f" ({config.sampling_steps} steps)" if config.sampling_steps else "")
        + (", value guidance at the published scales" if config.guide_scale is None else "")
        + (f", guide scale {config.guide_scale:g}" if config.guide_scale else "")
        + (", no guidance (the candidates ranked by value)" if config.guide_scale == 0 else "")
        + (f", historical decisions at {config.decision_states} states" if config.decision_states != "reset" else "")
        + f", confidence preset {config.confidence_preset}"
        + (f", top k {config.top_k} on every dataset" if config.top_k is not None else "")
        + (f", scaling {config.scaling:g} on every dataset" if config.scaling is not None else "")
        + (f", the Diffuser executing the mean first action of its {config.elite} best" if config.elite > 1 else "")
        + (", ReDiffuser executing its expected first action" if config.expected_action else ""),
        "",
        "| dataset | seeds x episodes | BC (ours) | Diffuser (ours) | ReDiffuser (ours) | "
        "BC / Diffuser / ReDiffuser (paper) | ms per decision, batched (Diffuser / ReDiffuser) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, entry in summary.items():
        published = entry["published"]
        paper = " / ".join(f"{published[k]:.1f}" if k in published else "-" for k in ("bc", "diffuser", "rediffuser"))
        bc = f"{entry['bc']['mean']:.1f}" if "bc" in entry else "-"

        def cell(stats: dict[str, Any]) -> str:
            return f"{stats['mean']:.1f} ± {stats['std_across_seeds']:.1f}"

        seeds = entry["diffuser"]["seeds"]
        compiled, short = entry.get("compiled_seeds", 0), entry.get("short_kernel_seeds", 0)
        lines.append(
            f"| {name} | {seeds} x {entry['diffuser']['episodes'] // seeds} | {bc} | {cell(entry['diffuser'])} | "
            f"{cell(entry['rediffuser'])} | {paper} | "
            f"{entry['diffuser']['ms_per_decision']:.0f} / {entry['rediffuser']['ms_per_decision']:.0f}"
            + (f" ({compiled} of {seeds} seeds compiled)" if compiled else "")
            + (f" ({short} of {seeds} seeds on the short kernels)" if short else "")
            + " |"
        )
    if len(summary) > 1:
        totals = table3_totals(summary) if totals is None else totals
        lines.append(totals_row(totals))
        if totals["spread_test"] is not None:
            lines += ["", spread_test_line(totals["spread_test"])]
    return "\n".join(lines) + "\n"


def spread_test_line(test: dict[str, Any]) -> str:
    """The reliability claim as a test: the spread difference, what the protocol resolves, its p-values."""
    return (
        f"Spread across seeds, ReDiffuser - Diffuser, mean over {test['datasets']} "
        f"dataset{'' if test['datasets'] == 1 else 's'}: {test['difference']:+.2f} "
        f"(< 0: ReDiffuser the more reliable); sign-flip test over the paired episodes ({test['rounds']} draws): "
        f"null sd {test['null_sd']:.2f}, p (ReDiffuser smaller) {test['p_smaller']:.2f}, "
        f"two-sided p {test['p_two_sided']:.2f}."
    )


def totals_row(totals: dict[str, Any]) -> str:
    """The bottom row of Table 3: averages over the datasets, and the counts that the issue's targets name."""

    def number(value: float | None) -> str:
        return "-" if value is None else f"{value:.1f}"

    n = totals["datasets"]
    paper = " / ".join(number(totals["published"][k]) for k in ("bc", "diffuser", "rediffuser"))
    return (
        f"| **average of {n}** (Diffuser > BC on {totals['diffuser_beats_bc']} of {totals['datasets_with_bc']}; "
        f"ReDiffuser >= Diffuser on {totals['rediffuser_at_least_diffuser']} of {n}, smaller spread on "
        f"{totals['rediffuser_smaller_spread']} of {totals['datasets_with_several_seeds']}) | - | "
        f"{number(totals['bc_mean'])} | "
        f"{number(totals['diffuser_mean'])} ± {number(totals['diffuser_mean_spread'])} | "
        f"{number(totals['rediffuser_mean'])} ± {number(totals['rediffuser_mean_spread'])} | {paper} | - |"
    )


def run_experiment(
    preset: str,
    out: Path,
    runs: Path,
    device: torch.device,
    config: LocomotionExperimentConfig | None = None,
    progress: bool = True,
    report: Callable[[str], None] = log,
    bc_dir: Path | None = Path("results/locomotion/bc"),
    jobs: int = 1,
    tables: bool = True,
) -> dict[str, Any]:
    """Run (or resume) the experiment and write per-seed JSON, ``summary.json``, ``tables.md``, ``table3.png`` and
    each dataset's Figure 5 (``figure5.json`` / ``.png``).

    ``jobs > 1`` runs every (dataset, seed) in that many worker processes, each pinned to its share of the cores
    (:mod:`rediffuser.experiments._parallel`), then summarizes here as one process would. A dataset's models are
    trained once, by the first worker that needs them, under a lock, on that worker's share (its other seeds'
    workers wait; other datasets' go on); the thread count changes float rounding, so such models are not
    bit-identical to ones trained with all cores. ``tables=False`` (the workers) leaves out the summary, tables
    and figures."""
    config = config or experiment_preset(preset)
    # a bad guide scale, state set or job count is refused before any training (every other setting:
    # open_experiment's check)
    GuideOptions(scale=config.guide_scale)
    if jobs != 1:
        core_shares(jobs, available_cores())
        if distributed_rank()[1] > 1:
            raise ConfigError("--jobs starts worker processes of its own: run it without torchrun")
    _states_suffix(config)
    if (config.diffuser or config.value) and len(config.datasets) != 1:
        raise ConfigError("--diffuser / --value name the models of one dataset: pass exactly one --datasets")
    for given, option in ((config.diffuser, "--diffuser"), (config.value, "--value")):
        if given is not None:  # a missing checkpoint or one of another dataset is refused up front
            _given_model(given, config.datasets[0], option)
    for name in config.datasets:
        if name not in DATASETS:
            raise ConfigError(f"'{name}' is not one of the locomotion datasets; choose from {', '.join(DATASETS)}")
    open_experiment(out, preset, config, IDENTITY)
    if jobs > 1:
        units = [
            (preset, out, runs, device, dataclasses.replace(config, datasets=(name,), seeds=(seed,)), bc_dir)
            for seed in config.seeds
            for name in config.datasets  # round robin: the first workers train different datasets' models
        ]
        run_in_workers(run_unit, units, jobs, report)
    results = []
    for name in config.datasets:
        models = ensure_models(name, preset, config, out, runs, device, progress)
        settings = seed_settings(config, models)
        for seed in config.seeds:
            path = out / name / f"seed{seed}.json"
            result = stored_result(path, settings, ignore=("compile",))  # matched by seeds stored before it was
            if result is None:  # recorded as ``compiled`` instead (twelfth session)
                report(f"[{name}] seed {seed}: {config.episodes} paired episodes")
                seed_result = run_seed(name, seed, config, models, progress, keep=(path, settings))
                result = store_result(path, seed_result, settings)
            if is_writer():  # the halves of an interrupted run, now in the seed's file
                for part in path.parent.glob(variant_path(path, "*").name):
                    part.unlink(missing_ok=True)
            results.append(result)
        if is_writer() and tables:
            write_figure5(name, out / name, models, settings)
    if not tables:
        return {}
    with exclusive_lock(out / SUMMARY_LOCK):  # one process per dataset may share the folder: no row is lost
        summary = with_earlier_datasets(summarize(results, bc_dir), out, preset, config)
        if not is_writer():
            return summary
        totals = table3_totals(summary)
        write_summary(out, preset, config, summary, totals=totals)
        with atomic_path(out / "tables.md") as tmp:
            tmp.write_text(table_markdown(summary, preset, config, totals))
        plot_table3(summary, out / "table3.png")
    return summary


def run_unit(unit: tuple[str, Path, Path, torch.device, LocomotionExperimentConfig, Path | None]) -> str:
    """One worker's unit of :func:`run_experiment` with ``jobs``: one dataset's seed, without the summary."""
    preset, out, runs, device, config, bc_dir = unit
    began = time.perf_counter()
    run_experiment(preset, out, runs, device, config, progress=False, bc_dir=bc_dir, tables=False)
    minutes = (time.perf_counter() - began) / 60
    return f"[{config.datasets[0]}] seed {config.seeds[0]}: done ({minutes:.1f} min in its worker)"
