"""``rediffuser train diffuser|value``: train a model on a dataset with a named preset."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rediffuser.baselines.bc import BCConfig, bc_preset, prepare_bc_run
from rediffuser.cli._app import train_app
from rediffuser.cli._common import (
    CompileOption,
    DeviceOption,
    InitFromOption,
    PrecisionOption,
    ProgressOption,
    TaskOption,
    bf16_override,
    open_dataset,
    overrides_help,
    task_goal,
)
from rediffuser.config import DiffuserConfig, ValueConfig, apply_overrides
from rediffuser.outputs import TRAINING_RUN, claim_output
from rediffuser.presets import PRESETS, diffuser_preset, task_of, value_preset
from rediffuser.training.runs import TrainingRun, prepare_diffuser_run, prepare_value_run
from rediffuser.training.trainer import Trainer, setup_device

DatasetOption = Annotated[
    str, typer.Option("--dataset", help="A D4RL-layout HDF5 file, or a known dataset name (e.g. maze2d-umaze-v1).")
]
PresetOption = Annotated[str, typer.Option("--preset", help=f"Named settings: {', '.join(PRESETS)}.")]
StepsOption = Annotated[int | None, typer.Option("--steps", help="Optimizer steps (overrides the preset).")]
SeedOption = Annotated[int | None, typer.Option("--seed", help="Training seed (overrides the preset).")]
OutOption = Annotated[
    Path | None,
    typer.Option(
        "--out", help="Run folder; an interrupted run in it is resumed. Default: runs/<task>-<preset>-<kind>."
    ),
]
TensorboardOption = Annotated[bool, typer.Option("--tensorboard", help="Also log to TensorBoard.")]


def _configure(
    config,
    task: str,
    steps: int | None,
    seed: int | None,
    overrides: list[str],
    precision: str,
    compile_: bool,
    device: str,
):
    extra = [f"train.steps={steps}"] if steps is not None else []
    extra += [f"train.seed={seed}"] if seed is not None else []
    if precision != "fp32" or compile_:  # fp32 eager leaves the preset (and any --set) as it is
        extra += [bf16_override(task, precision, device), f"train.compile={compile_}"]
    return apply_overrides(config, list(overrides) + extra)


@train_app.command("diffuser")
def train_diffuser(
    dataset: DatasetOption,
    preset: PresetOption = "quick",
    task: TaskOption = None,
    steps: StepsOption = None,
    seed: SeedOption = None,
    out: OutOption = None,
    overrides: Annotated[list[str] | None, typer.Option("--set", help=overrides_help(DiffuserConfig))] = None,
    device: DeviceOption = "auto",
    progress: ProgressOption = True,
    tensorboard: TensorboardOption = False,
    precision: PrecisionOption = "fp32",
    compile_: CompileOption = False,
    init_from: InitFromOption = None,
) -> None:
    """Train the Diffuser trajectory model (temporal U-Net, cosine-schedule Gaussian diffusion, EMA)."""
    task = task or task_of(dataset)
    config = _configure(diffuser_preset(task, preset), task, steps, seed, overrides or [], precision, compile_, device)
    out = claim_output(out or Path("runs") / f"{task}-{preset}-diffuser", TRAINING_RUN)
    data, name = open_dataset(dataset, progress)
    goal = task_goal(task)
    run = prepare_diffuser_run(data, name, task, config, out, setup_device(device), goal, progress, tensorboard)
    _fit(run, init_from)


@train_app.command("value")
def train_value(
    dataset: DatasetOption,
    preset: PresetOption = "quick",
    task: TaskOption = None,
    steps: StepsOption = None,
    seed: SeedOption = None,
    out: OutOption = None,
    diffuser: Annotated[
        Path | None,
        typer.Option(
            "--diffuser", "--checkpoint", help="Diffuser run or checkpoint this value model must pair with (checked)."
        ),
    ] = None,
    overrides: Annotated[list[str] | None, typer.Option("--set", help=overrides_help(ValueConfig))] = None,
    device: DeviceOption = "auto",
    progress: ProgressOption = True,
    tensorboard: TensorboardOption = False,
    precision: PrecisionOption = "fp32",
    compile_: CompileOption = False,
    init_from: InitFromOption = None,
) -> None:
    """Train the value function J(x_t, t) on noisy trajectories (for value-guided sampling)."""
    task = task or task_of(dataset)
    config = _configure(value_preset(task, preset), task, steps, seed, overrides or [], precision, compile_, device)
    out = claim_output(out or Path("runs") / f"{task}-{preset}-value", TRAINING_RUN)
    data, name = open_dataset(dataset, progress)
    goal = task_goal(task)
    run = prepare_value_run(data, name, task, config, out, setup_device(device), goal, diffuser, progress, tensorboard)
    _fit(run, init_from)


@train_app.command("bc")
def train_bc(
    dataset: DatasetOption,
    preset: Annotated[str, typer.Option("--preset", help="Named settings: paper, quick, tiny.")] = "quick",
    task: TaskOption = None,
    steps: StepsOption = None,
    seed: SeedOption = None,
    out: OutOption = None,
    overrides: Annotated[list[str] | None, typer.Option("--set", help=overrides_help(BCConfig))] = None,
    device: DeviceOption = "auto",
    progress: ProgressOption = True,
    tensorboard: TensorboardOption = False,
    precision: PrecisionOption = "fp32",
    compile_: CompileOption = False,
) -> None:
    """Train the behaviour-cloning baseline (MLP, tanh actions, MSE to the dataset's actions)."""
    task = task or task_of(dataset)
    config = _configure(bc_preset(preset), task, steps, seed, overrides or [], precision, compile_, device)
    out = claim_output(out or Path("runs") / f"{task}-{preset}-bc", TRAINING_RUN)
    data, name = open_dataset(dataset, progress)
    trainer = prepare_bc_run(data, name, task, config, out, setup_device(device), progress, tensorboard)
    _report(trainer, trainer.fit())


def _fit(run: TrainingRun, init_from: str | None = None) -> None:
    """Train to the end (resuming when the folder holds an interrupted run, else warm-started from ``init_from``
    when given) and say where the checkpoint is."""
    if init_from is not None and not run.trainer.warm_start(init_from) and run.trainer.rank == 0:
        typer.echo(f"note: {run.trainer.out_dir} resumes at step {run.trainer.step}; --init-from is not applied again")
    _report(run.trainer, run.trainer.fit())


def _report(trainer: Trainer, metrics: dict[str, float]) -> None:
    if trainer.rank == 0:  # one line per run, not per process
        loss = f", last loss {metrics['loss']:.4f}" if metrics else ""
        typer.echo(f"trained to step {trainer.step}{loss}; checkpoint: {trainer.checkpoint_dir}")
