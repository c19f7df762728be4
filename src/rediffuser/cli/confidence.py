"""``rediffuser decisions collect|probe`` and ``rediffuser train confidence``: ReDiffuser's confidence function.

1. ``decisions collect`` samples historical decisions from a trained Diffuser on random Maze2D tasks.
2. ``train confidence`` trains the RND confidence function on them (truncation-augmented).
3. ``decisions probe`` plans a few random tasks with adaptive horizons and prints what the confidence chose.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import numpy as np
import torch
import typer

from rediffuser.cli._app import decisions_app, train_app
from rediffuser.cli._common import (
    BetaOption,
    DeviceOption,
    HorizonGapOption,
    POption,
    PrecisionOption,
    ProgressOption,
    SamplerOption,
    SamplesPerHorizonOption,
    SelectionOption,
    TaskOption,
    ValueOption,
    bf16_override,
    overrides_help,
)
from rediffuser.cli._common import SamplingStepsOption as StepsOption
from rediffuser.confidence.config import CONFIDENCE_PRESETS, ConfidenceConfig, confidence_preset
from rediffuser.confidence.decisions import (
    DecisionSet,
    check_counts,
    collect_decisions,
    random_conditions,
    reference_box,
)
from rediffuser.confidence.identity import diffuser_identity, require_same_diffuser
from rediffuser.config import apply_overrides
from rediffuser.data.normalizers import normalizer_from_dict
from rediffuser.errors import ConfigError
from rediffuser.evaluation.loading import value_guide
from rediffuser.outputs import DECISIONS, TRAINING_RUN, claim_output
from rediffuser.planning.diffuser import DiffuserPlanner
from rediffuser.planning.options import PlannerOptions
from rediffuser.planning.rediffuser import load_rediffuser_planner
from rediffuser.training.runs import load_diffusion_model
from rediffuser.training.trainer import pick_device, setup_device

CheckpointOption = Annotated[
    Path, typer.Option("--checkpoint", "--diffuser", help="Diffuser run or checkpoint folder.")
]
SeedOption = Annotated[int, typer.Option("--seed", help="Seed of the random tasks and the diffusion noise.")]


def _diffuser(
    checkpoint: Path, device: str, sampler: str, steps: int | None, value: Path | None = None, precision: str = "fp32"
) -> tuple[DiffuserPlanner, dict[str, Any]]:
    """The Diffuser planner of a checkpoint (value-guided with ``value``), and the checkpoint's metadata."""
    from rediffuser.tasks import get_task

    options = PlannerOptions(sampler=sampler, steps=steps, value=value, precision=precision)  # checked first
    torch_device = pick_device(device)
    diffusion, meta = load_diffusion_model(checkpoint, torch_device)
    normalizer = normalizer_from_dict(meta["normalizer"])
    guide = None if value is None else value_guide(value, meta, options, torch_device)
    resolved = get_task(meta["task"]).precision(precision, torch_device, use="planning")
    planner = DiffuserPlanner(
        diffusion,
        normalizer,
        sampler=sampler,  # type: ignore[arg-type]
        steps=steps,
        guide=guide,
        precision=resolved,
    )
    return planner, meta


@decisions_app.command("collect")
def collect(
    checkpoint: CheckpointOption,
    out: Annotated[Path, typer.Option("--out", help="Decisions file to write (safetensors).")],
    n: Annotated[
        int, typer.Option("--n", help="Number of decisions (the paper: 262,144 / 524,288 / 1,048,576).")
    ] = 4096,
    samples_per_condition: Annotated[
        int | None,
        typer.Option(
            "--samples-per-condition",
            help="Plans sampled per condition. Default: the task's (Maze2D 16 per random start and target, "
            "locomotion 64 per reset state, KUKA 1 per plan of a pseudo-episode).",
        ),
    ] = None,
    batch_conditions: Annotated[int, typer.Option("--batch-conditions", help="Conditions per model call.")] = 64,
    keep: Annotated[
        int | None,
        typer.Option("--keep", help="Keep the top k plans by value per condition (locomotion; needs --value)."),
    ] = None,
    value: ValueOption = None,
    states: Annotated[
        str,
        typer.Option(
            "--states",
            help="Locomotion: start states of the decisions: reset (the paper's environment reset states) or dataset "
            "(beyond the paper: n / keep states drawn from the Diffuser's training dataset).",
        ),
    ] = "reset",
    dataset: Annotated[
        str | None,
        typer.Option(
            "--dataset",
            help="With --states dataset: the Diffuser's training data (name or file; default: the name its checkpoint "
            "records). Refused unless it is the data the Diffuser was trained on.",
        ),
    ] = None,
    seed: SeedOption = 0,
    sampler: SamplerOption = "ddpm",
    sampling_steps: StepsOption = None,
    precision: PrecisionOption = "fp32",
    device: DeviceOption = "auto",
    progress: ProgressOption = True,
) -> None:
    """Sample historical decisions of a Diffuser with its task's collector (Sec. 3.3): Maze2D between random
    starts and targets; locomotion value-guided at environment reset states (or dataset states), the top --keep by
    value; KUKA pseudo-episodes of 3 plans chained from reset states."""
    from rediffuser.tasks import get_task

    if states not in ("reset", "dataset"):
        raise ConfigError(f"unknown --states '{states}'; choose reset or dataset")
    if dataset is not None and states != "dataset":
        raise ConfigError("--dataset names where --states dataset draws its start states: add --states dataset")
    out = claim_output(out, DECISIONS)
    planner, meta = _diffuser(checkpoint, device, sampler, sampling_steps, value, precision)
    if samples_per_condition is None:
        samples_per_condition = get_task(meta["task"]).confidence.collect_samples
    check_counts(n, samples_per_condition, batch_conditions, samples_per_condition if keep is None else keep)
    generator = torch.Generator().manual_seed(seed)
    starts = None
    if states == "dataset":
        if get_task(meta["task"]).confidence.collector != "value_top_k":
            raise ConfigError(f"--states dataset is for locomotion's value-ranked decisions, not for {meta['task']}")
        starts = _training_states(meta, dataset, n // (samples_per_condition if keep is None else keep), generator)
    decisions = collect_decisions(
        planner,
        meta["task"],
        n,
        samples_per_condition,
        batch_conditions,
        generator,
        progress,
        source_meta=meta,
        keep=keep,
        starts=starts,
        starts_from=states,
    )
    decisions.save(out)
    typer.echo(f"collected {len(decisions)} decisions of horizon {decisions.horizon} for {decisions.task}: {out}")


def _training_states(meta: dict[str, Any], dataset: str | None, n: int, generator: torch.Generator) -> np.ndarray:
    """``n`` states drawn from the dataset the Diffuser was trained on (``dataset`` or the name its checkpoint
    records; refused unless its fingerprint is the checkpoint's)."""
    from rediffuser.confidence.decisions import dataset_states
    from rediffuser.data.hdf5 import load_d4rl
    from rediffuser.data.registry import resolve_dataset
    from rediffuser.training.checkpoint import require_same_data

    data = load_d4rl(resolve_dataset(dataset or meta["dataset"]["name"]))
    require_same_data(meta, data.fingerprint(), f"the dataset {dataset or meta['dataset']['name']}")
    return dataset_states(data.observations, n, generator)


@train_app.command("confidence")
def train_confidence_command(
    decisions: Annotated[Path, typer.Option("--decisions", help="Decisions file from 'rediffuser decisions collect'.")],
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Run folder (checkpoint/ goes in it). Default: runs/<task>-<preset>-confidence."),
    ] = None,
    preset: Annotated[
        str, typer.Option("--preset", help=f"Named settings: {', '.join(CONFIDENCE_PRESETS)}.")
    ] = "quick",
    task: TaskOption = None,
    diffuser: Annotated[
        Path | None, typer.Option("--diffuser", help="Require the decisions to come from this Diffuser checkpoint.")
    ] = None,
    overrides: Annotated[list[str] | None, typer.Option("--set", help=overrides_help(ConfidenceConfig))] = None,
    precision: PrecisionOption = "fp32",
    device: DeviceOption = "auto",
    progress: ProgressOption = True,
) -> None:
    """Train the RND confidence function c(tau) = -d(f_hat(tau), f(tau)) on historical decisions (Eq. 4-7)."""
    from rediffuser.confidence.training import train_confidence

    data = DecisionSet.load(decisions, task=task)
    if diffuser is not None:
        model, meta = load_diffusion_model(diffuser)
        require_same_diffuser(data.source, diffuser_identity(model, meta), f"the decisions file {decisions}")
    extra = [] if precision == "fp32" else [bf16_override(data.task, precision, device)]  # fp32: the preset's
    config = apply_overrides(confidence_preset(preset), list(overrides or []) + extra)
    out = claim_output(out or Path("runs") / f"{data.task}-{preset}-confidence", TRAINING_RUN)
    _, history = train_confidence(data, config, out, setup_device(device), progress)
    typer.echo(f"trained for {len(history)} epochs, last loss {history[-1]:.4g}; checkpoint: {out / 'checkpoint'}")


@decisions_app.command("probe")
def probe(
    checkpoint: CheckpointOption,
    confidence: Annotated[Path, typer.Option("--confidence", help="Confidence run or checkpoint folder.")],
    episodes: Annotated[int, typer.Option("--episodes", help="Random tasks to plan (in one batch).")] = 4,
    beta: BetaOption = None,
    p: POption = None,
    horizon_gap: HorizonGapOption = None,
    samples_per_horizon: SamplesPerHorizonOption = None,
    selection: SelectionOption = None,
    seed: SeedOption = 0,
    sampler: SamplerOption = "ddpm",
    sampling_steps: StepsOption = None,
    device: DeviceOption = "auto",
) -> None:
    """Plan random start/target pairs with adaptive horizons; print each chosen horizon and its confidence."""
    if episodes < 1:
        raise ConfigError(f"--episodes must be at least 1, got {episodes}")
    options = PlannerOptions(
        sampler=sampler,
        steps=sampling_steps,
        beta=beta,
        p=p,
        horizon_gap=horizon_gap,
        samples_per_horizon=samples_per_horizon,
        selection=selection,
    )
    diffuser, meta = _diffuser(checkpoint, device, sampler, sampling_steps)
    planner = load_rediffuser_planner(diffuser, confidence, meta["task"], options)
    generator = torch.Generator().manual_seed(seed)
    starts, targets = random_conditions(episodes, reference_box(meta["task"]), generator)
    plans = planner.plan(starts, targets, generator)
    horizons = plans[0].info["horizons"]
    typer.echo("episode  start -> target            horizon  confidence  mean u per horizon " + str(horizons))
    for i, plan in enumerate(plans):
        route = f"({starts[i, 0]:.2f}, {starts[i, 1]:.2f}) -> ({targets[i, 0]:.2f}, {targets[i, 1]:.2f})"
        mean_u = " ".join(f"{value:.3g}" for value in np.asarray(plan.info["mean_u"]))
        typer.echo(f"{i:7d}  {route:26s}  {plan.horizon:7d}  {plan.confidence:10.4g}  {mean_u}")
