"""Helpers shared by the command modules: dataset opening, config overrides and their help text."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from rediffuser.config import field_docs
from rediffuser.data.hdf5 import OfflineDataset, load_d4rl
from rediffuser.errors import ConfigError
from rediffuser.hardware import PRECISION_HELP
from rediffuser.planning.selection import BETA_HELP, SELECTIONS
from rediffuser.tasks import get_task, task_names


def open_dataset(spec: str, progress: bool = True) -> tuple[OfflineDataset, str]:
    """Load a dataset given as a file path, a known name (generated once and cached) or ``minari:<id>`` (a local
    Minari dataset); return it and its name."""
    from rediffuser.data.minari_io import load_minari, minari_id
    from rediffuser.data.registry import canonical_dataset_name, resolve_dataset

    if (dataset_id := minari_id(spec)) is not None:
        return load_minari(dataset_id), spec.strip()

    path = resolve_dataset(spec, progress=progress)
    return load_d4rl(path), canonical_dataset_name(spec) or path.name


def task_goal(task: str) -> np.ndarray | None:
    """The fixed goal (x, y) of a task whose datasets are re-segmented at it (Maze2D); ``None`` for other tasks."""
    return get_task(task).goal()


def unique_seeds(seeds: list[int], option: str = "--seeds") -> list[int]:
    """The seeds as given; a seed named twice would count one run as two, so it is refused."""
    repeated = sorted({seed for seed in seeds if seeds.count(seed) > 1})
    if repeated:
        raise ConfigError(f"{option} names seed {', '.join(map(str, repeated))} more than once; list each seed once")
    return list(seeds)


def overrides_help(config_cls: type) -> str:
    """The ``--set`` help: every config field with its type and documentation."""
    rows = "; ".join(f"{name} ({kind}): {text}" for name, kind, text in field_docs(config_cls))
    return f"Override a config field as section.field=value (repeatable). Fields: {rows}"


# ------------------------------------------------------------------------------------------ shared options
# Every command spells these the same way, with one help text each (names decided in DEVELOPMENT.md).
DeviceOption = Annotated[str, typer.Option("--device", help="auto (CUDA when available), cpu or cuda[:N].")]
ProgressOption = Annotated[bool, typer.Option("--progress/--no-progress", help="Show progress (steps, loss, ETA).")]
SeedsOption = Annotated[
    list[int] | None, typer.Option("--seeds", help="Evaluation seeds (repeat the option or list them).")
]
SamplerOption = Annotated[
    str,
    typer.Option("--sampler", help="ddpm (every diffusion step), ddim or dpm++2m (DPM-Solver++(2M), fewest steps)."),
]
SamplingStepsOption = Annotated[
    int | None, typer.Option("--sampling-steps", help="Model calls of the ddim / dpm++2m sampler.")
]
ConfidenceOption = Annotated[
    Path | None, typer.Option("--confidence", help="Confidence (RND) run or checkpoint folder (rediffuser planner).")
]
ValueOption = Annotated[
    Path | None,
    typer.Option("--value", help="Value run or checkpoint: guides the samples and ranks the candidates by value."),
]
BetaOption = Annotated[float | None, typer.Option("--beta", help=BETA_HELP)]
POption = Annotated[
    float | None,
    typer.Option(
        "--p", help="Horizon discount power p in [0, 1] of Eq. 9; default the task's (0.2 / 0.4 / 0.6 by maze)."
    ),
]
HorizonGapOption = Annotated[
    int | None, typer.Option("--horizon-gap", help="Gap between candidate horizons (default: the confidence model's).")
]
SamplesPerHorizonOption = Annotated[
    int | None,
    typer.Option(
        "--samples-per-horizon",
        help="Candidates sampled at each horizon (K). Default: the task's (Maze2D 16, KUKA 8, locomotion 64).",
    ),
]
SelectionOption = Annotated[
    str | None,
    typer.Option(
        "--selection",
        help=f"Selection rule: {', '.join(SELECTIONS)}. Default: the task's (Maze2D reference, KUKA "
        "reference-softmax, locomotion guidance = softmax(-scaling d) over the top k).",
    ),
]
ScalingOption = Annotated[
    float | None,
    typer.Option(
        "--scaling",
        help="Value-embedded planning (locomotion): pick among the top k with probability softmax(-scaling x RND "
        "distance), Eq. 11's beta. Default: the dataset's published one (e.g. hopper-medium 0.4).",
    ),
]
TaskOption = Annotated[
    str | None,
    typer.Option(
        "--task",
        help=f"The task this is for ({', '.join(task_names())}); inputs of another task are refused. "
        "Default: read from the input's name or header.",
    ),
]
PrecisionOption = Annotated[str, typer.Option("--precision", help=PRECISION_HELP)]


def bf16_override(task: str, precision: str, device: str) -> str:
    """The ``train.bf16=...`` override that ``--precision`` means for training ``task`` on ``device`` (``auto``:
    bf16 only on bf16 hardware and where the task's training check passed, ``Task.bf16_checks``)."""
    from rediffuser.training.trainer import pick_device

    resolved = get_task(task).precision(precision, pick_device(device), use="training")
    return f"train.bf16={resolved == 'bf16'}"


PresetPrecisionOption = Annotated[
    str | None, typer.Option("--precision", help=f"{PRECISION_HELP} Default: the preset's (fp32).")
]
InitFromOption = Annotated[
    str | None,
    typer.Option(
        "--init-from",
        help="Warm start: begin from this checkpoint's (EMA) weights, a run or a planning copy such as "
        "shipped:NAME of the same preset and dataset; fresh optimizer, --steps counted from here. Ignored when "
        "--out resumes.",
    ),
]
ConvOption = Annotated[
    str,
    typer.Option(
        "--conv",
        help="The denoiser's kernel-5 convolutions while planning: direct (PyTorch's), winograd (Winograd F(4, 5): "
        "2.5x fewer multiplications, equal up to float32 rounding; fp32 only) or auto (on CPUs the faster of the two, "
        "measured on the model at startup, Winograd only when 10% faster; direct on GPUs).",
    ),
]
CompileOption = Annotated[
    bool, typer.Option("--compile", help="torch.compile the networks (about a minute to compile; pays on long runs).")
]
