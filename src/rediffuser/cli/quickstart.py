"""``rediffuser quickstart``: the main job on the embedded default (Maze2D umaze, generated locally).

Diffuser and ReDiffuser plan the same episodes (same seeds, starts and sampler), so the two rows of the table are
a paired comparison.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import torch
import typer

from rediffuser._io import write_json_atomic
from rediffuser.assets import shipped_checkpoint
from rediffuser.cli._app import app
from rediffuser.cli._common import ConvOption, DeviceOption, ProgressOption, unique_seeds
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

ENV = "maze2d-umaze-v1"
TASK = "maze2d-umaze"


# Model calls per decision by sampler: the measured fastest settings within a point of DDPM on umaze
# (results/maze2d/diffuser-quick-umaze-single-dpm4.json, -ddim16.json).
QUICKSTART_STEPS = {"dpm++2m": 4, "ddim": 16}


def train_from_scratch(out: Path, device: torch.device, progress: bool) -> tuple[Path, Path]:
    """Train the quick Diffuser, collect its decisions and train the confidence model (about 50 minutes)."""
    data = load_d4rl(resolve_dataset(ENV, progress=progress))
    run = prepare_diffuser_run(
        data, ENV, TASK, diffuser_preset(TASK, "quick"), out / "diffuser", device, goal_xy("umaze"), progress
    )
    run.trainer.fit()
    diffuser_dir = run.trainer.checkpoint_dir
    planner = build_planner("diffuser", diffuser_dir, ENV, device, PlannerOptions(sampler="ddim", steps=16))
    _, meta = load_diffusion_model(diffuser_dir, device)
    decisions = collect_decisions(
        planner, TASK, 8192, 16, 64, torch.Generator().manual_seed(12345), progress=progress, source_meta=meta
    )
    train_confidence(decisions, confidence_preset("quick"), out / "confidence", device, progress)
    return diffuser_dir, out / "confidence" / CHECKPOINT_DIR


@app.command("quickstart")
def quickstart(
    out: Annotated[
        Path, typer.Option("--out", help="Folder for results, plots and (with --from-scratch) the runs.")
    ] = Path("quickstart"),
    from_scratch: Annotated[
        bool, typer.Option("--from-scratch", help="Train everything here (~50 min) instead of the shipped models.")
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
    device: DeviceOption = "auto",
    progress: ProgressOption = True,
) -> None:
    """Generate the umaze dataset if missing, get Diffuser + confidence (shipped or trained), evaluate both on
    the same episodes, print the table and plot."""
    seeds = unique_seeds(seeds or [0, 1, 2])
    names = ("diffuser",) if diffuser_only else ("diffuser", "rediffuser")
    for name in names:  # every file it writes, checked before any work
        claim_output(out / f"{name}.json", RESULT_JSON)
        claim_output(out / f"{name}.png", PLOT, option="the plot")
    if sampler == "ddpm" and sampling_steps is not None:
        raise ConfigError("--sampling-steps applies to the ddim and dpm++2m samplers; drop it or pass --sampler ddim")
    steps = sampling_steps or QUICKSTART_STEPS.get(sampler)
    PlannerOptions(sampler=sampler, steps=steps, conv=conv)  # every option checked before any work
    dataset_path = resolve_dataset(ENV, progress=progress)
    torch_device = pick_device(device)
    if from_scratch:
        diffuser_dir, confidence_dir = train_from_scratch(out, torch_device, progress)
    else:
        diffuser_dir = shipped_checkpoint("maze2d-umaze-quick-diffuser")
        confidence_dir = shipped_checkpoint("maze2d-umaze-quick-confidence")
    typer.echo(f"dataset: {dataset_path}\ndiffuser: {diffuser_dir}\nconfidence: {confidence_dir}")
    results = []
    options = PlannerOptions(sampler=sampler, steps=steps, confidence=confidence_dir, conv=conv)
    for name in names:
        planner = build_planner(name, diffuser_dir, ENV, torch_device, options)
        result = evaluate_maze2d(planner, ENV, episodes, seeds, progress=progress, plot_path=out / f"{name}.png")
        result.update(checkpoint=str(diffuser_dir), confidence=str(confidence_dir), machine=machine())
        write_json_atomic(out / f"{name}.json", result)
        results.append(result)
    print_table(results, title="quickstart: Maze2D umaze (single task), paired episodes")
    if len(results) == 2:
        gain = results[1]["overall"]["mean"] - results[0]["overall"]["mean"]
        typer.echo(
            f"ReDiffuser - Diffuser: {gain:+.1f} normalized points on the same {len(seeds)} x {episodes} episodes"
        )
    written = ", ".join(str(out / f"{result['planner']['planner']}.json") for result in results)
    typer.echo(f"wrote {written} and the plots beside them")
