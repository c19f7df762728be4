"""``rediffuser quickstart``: the main job on the embedded default (Maze2D umaze, generated locally).

Diffuser and ReDiffuser plan the same episodes (same seeds, starts and sampler), so the two rows of the table are
a paired comparison. ``--maze medium|large`` runs the same job on the other mazes: on their shipped quick models
where this version ships them (:func:`shipped_maze_models`), else with ``--from-scratch``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import torch
import typer

from rediffuser._io import write_json_atomic
from rediffuser.assets import SHIPPED, shipped_checkpoint
from rediffuser.cli._app import app
from rediffuser.cli._common import ConvOption, DeviceOption, PrecisionOption, ProgressOption, unique_seeds
from rediffuser.confidence import collect_decisions, confidence_preset, train_confidence
from rediffuser.data.hdf5 import load_d4rl
from rediffuser.data.registry import resolve_dataset
from rediffuser.envs.maze2d import goal_xy
from rediffuser.errors import ConfigError
from rediffuser.evaluation.loading import build_planner
from rediffuser.evaluation.maze2d import evaluate_maze2d
from rediffuser.evaluation.results import print_table
from rediffuser.hardware import machine
from rediffuser.outputs import PLOT, RESULT_JSON, claim_output
from rediffuser.planning.options import PlannerOptions
from rediffuser.presets import diffuser_preset
from rediffuser.training.checkpoint import CHECKPOINT_DIR
from rediffuser.training.runs import load_diffusion_model, prepare_diffuser_run
from rediffuser.training.trainer import pick_device

MAZES = ("umaze", "medium", "large")
# Hours of 2 idle AMD EPYC cores to train a maze's quick Diffuser + confidence model here (umaze measured; medium
# and large from their measured step cost, 2x and 3x umaze's, at their presets' steps).
FROM_SCRATCH_HOURS = {"umaze": "about 1 hour", "medium": "about 2.5 hours", "large": "about 4 hours"}


# Model calls per decision by sampler: the measured fastest settings within a point of DDPM on umaze
# (results/maze2d/diffuser-quick-umaze-single-dpm4.json, -ddim16.json).
QUICKSTART_STEPS = {"dpm++2m": 4, "ddim": 16}


def maze_names(maze: str) -> tuple[str, str]:
    """The environment id and task name of a maze (``umaze`` -> ``maze2d-umaze-v1``, ``maze2d-umaze``)."""
    if maze not in MAZES:
        raise ConfigError(f"--maze must be one of {', '.join(MAZES)}, got '{maze}'")
    return f"maze2d-{maze}-v1", f"maze2d-{maze}"


def shipped_maze_models(maze: str) -> tuple[Path, Path] | None:
    """The shipped quick Diffuser and confidence model of ``maze``, or ``None`` where this version ships none."""
    names = (f"maze2d-{maze}-quick-diffuser", f"maze2d-{maze}-quick-confidence")
    if not all(name in SHIPPED for name in names):
        return None
    diffuser, confidence = (shipped_checkpoint(name) for name in names)
    return diffuser, confidence


def train_from_scratch(maze: str, out: Path, device: torch.device, progress: bool) -> tuple[Path, Path]:
    """Train the maze's quick Diffuser, collect its decisions and train the confidence model (resumes from
    ``out`` when interrupted; :data:`FROM_SCRATCH_HOURS` says how long)."""
    env, task = maze_names(maze)
    data = load_d4rl(resolve_dataset(env, progress=progress))
    run = prepare_diffuser_run(
        data, env, task, diffuser_preset(task, "quick"), out / "diffuser", device, goal_xy(maze), progress
    )
    run.trainer.fit()
    diffuser_dir = run.trainer.checkpoint_dir
    planner = build_planner("diffuser", diffuser_dir, env, device, PlannerOptions(sampler="ddim", steps=16))
    _, meta = load_diffusion_model(diffuser_dir, device)
    decisions = collect_decisions(
        planner, task, 8192, 16, 64, torch.Generator().manual_seed(12345), progress=progress, source_meta=meta
    )
    train_confidence(decisions, confidence_preset("quick"), out / "confidence", device, progress)
    return diffuser_dir, out / "confidence" / CHECKPOINT_DIR


@app.command("quickstart")
def quickstart(
    out: Annotated[
        Path, typer.Option("--out", help="Folder for results, plots and (with --from-scratch) the runs.")
    ] = Path("quickstart"),
    maze: Annotated[
        str,
        typer.Option(
            "--maze",
            help="Maze2D maze: umaze, medium or large. Without --from-scratch it needs the maze's shipped quick "
            "models (this version ships umaze's and medium's).",
        ),
    ] = "umaze",
    from_scratch: Annotated[
        bool,
        typer.Option(
            "--from-scratch",
            help="Train the Diffuser and confidence model here instead of the shipped ones (umaze about 1 hour, "
            "medium about 2.5, large about 4 on 2 cores; resumes when run again).",
        ),
    ] = False,
    episodes: Annotated[int, typer.Option("--episodes", help="Episodes per seed.")] = 100,
    seeds: Annotated[list[int] | None, typer.Option("--seeds", help="Evaluation seeds.")] = None,
    sampler: Annotated[
        str,
        typer.Option(
            "--sampler",
            help="dpm++2m (DPM-Solver++(2M), default: 4 model calls, the DDPM score at 1/16 of the cost), ddim "
            "(default 16 steps) or ddpm (all 64 steps).",
        ),
    ] = "dpm++2m",
    sampling_steps: Annotated[
        int | None, typer.Option("--sampling-steps", help="Model calls of dpm++2m (default 4) or ddim (default 16).")
    ] = None,
    diffuser_only: Annotated[bool, typer.Option("--diffuser-only", help="Skip the ReDiffuser evaluation.")] = False,
    conv: ConvOption = "auto",
    precision: PrecisionOption = "auto",
    device: DeviceOption = "auto",
    progress: ProgressOption = True,
) -> None:
    """Generate the maze's dataset if missing, get Diffuser + confidence (shipped or trained), evaluate both on
    the same episodes, print the table and plot."""
    env, _ = maze_names(maze)
    shipped = None if from_scratch else shipped_maze_models(maze)
    if not from_scratch and shipped is None:
        raise ConfigError(
            f"this version ships no quick {maze} models; add --from-scratch to train them here "
            f"({FROM_SCRATCH_HOURS[maze]} on 2 cores) or use --maze umaze"
        )
    seeds = unique_seeds(seeds or [0, 1, 2])
    names = ("diffuser",) if diffuser_only else ("diffuser", "rediffuser")
    for name in names:  # every file it writes, checked before any work
        claim_output(out / f"{name}.json", RESULT_JSON)
        claim_output(out / f"{name}.png", PLOT, option="the plot")
    if sampler == "ddpm" and sampling_steps is not None:
        raise ConfigError("--sampling-steps applies to the ddim and dpm++2m samplers; drop it or pass --sampler ddim")
    steps = sampling_steps or QUICKSTART_STEPS.get(sampler)
    PlannerOptions(sampler=sampler, steps=steps, conv=conv, precision=precision)  # every option checked before any work
    dataset_path = resolve_dataset(env, progress=progress)
    torch_device = pick_device(device)
    if shipped is None:
        diffuser_dir, confidence_dir = train_from_scratch(maze, out, torch_device, progress)
    else:
        diffuser_dir, confidence_dir = shipped
    typer.echo(f"dataset: {dataset_path}\ndiffuser: {diffuser_dir}\nconfidence: {confidence_dir}")
    results = []
    options = PlannerOptions(sampler=sampler, steps=steps, confidence=confidence_dir, conv=conv, precision=precision)
    for name in names:
        planner = build_planner(name, diffuser_dir, env, torch_device, options)
        result = evaluate_maze2d(planner, env, episodes, seeds, progress=progress, plot_path=out / f"{name}.png")
        result.update(checkpoint=str(diffuser_dir), confidence=str(confidence_dir), machine=machine())
        write_json_atomic(out / f"{name}.json", result)
        results.append(result)
    print_table(results, title=f"quickstart: Maze2D {maze} (single task), paired episodes")
    if len(results) == 2:
        gain = results[1]["overall"]["mean"] - results[0]["overall"]["mean"]
        typer.echo(
            f"ReDiffuser - Diffuser: {gain:+.1f} normalized points on the same {len(seeds)} x {episodes} episodes"
        )
    written = ", ".join(str(out / f"{result['planner']['planner']}.json") for result in results)
    typer.echo(f"wrote {written} and the plots beside them")
