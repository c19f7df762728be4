"""``rediffuser quickstart``: the main job on the embedded default (Maze2D umaze, generated locally)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rediffuser._io import write_json_atomic
from rediffuser.assets import shipped_checkpoint
from rediffuser.cli._app import app
from rediffuser.cli.evaluate import machine
from rediffuser.data.hdf5 import load_d4rl
from rediffuser.data.registry import resolve_dataset
from rediffuser.envs.maze2d import goal_xy
from rediffuser.evaluation.loading import build_planner
from rediffuser.evaluation.maze2d import evaluate_maze2d
from rediffuser.evaluation.results import print_table
from rediffuser.presets import diffuser_preset
from rediffuser.training.runs import prepare_diffuser_run
from rediffuser.training.trainer import pick_device

ENV = "maze2d-umaze-v1"


@app.command("quickstart")
def quickstart(
    out: Annotated[
        Path, typer.Option("--out", help="Folder for results, plots and (with --from-scratch) the run.")
    ] = Path("quickstart"),
    from_scratch: Annotated[
        bool, typer.Option("--from-scratch", help="Train the quick preset here (~40 min) instead of the shipped model.")
    ] = False,
    episodes: Annotated[int, typer.Option("--episodes", help="Episodes per seed.")] = 100,
    seeds: Annotated[list[int] | None, typer.Option("--seeds", help="Evaluation seeds.")] = None,
    device: Annotated[str, typer.Option("--device", help="auto, cpu or cuda[:N].")] = "auto",
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show progress.")] = True,
) -> None:
    """Generate the umaze dataset if missing, get the Diffuser (shipped or trained), evaluate, print and plot."""
    seeds = seeds or [0, 1, 2]
    dataset_path = resolve_dataset(ENV, progress=progress)
    torch_device = pick_device(device)
    if from_scratch:
        data = load_d4rl(dataset_path)
        run = prepare_diffuser_run(
            data,
            ENV,
            "maze2d-umaze",
            diffuser_preset("maze2d-umaze", "quick"),
            out / "train",
            torch_device,
            goal_xy("umaze"),
            progress,
        )
        run.trainer.fit()
        checkpoint = run.trainer.checkpoint_dir
    else:
        checkpoint = shipped_checkpoint("maze2d-umaze-quick-diffuser")
    typer.echo(f"dataset: {dataset_path}\ncheckpoint: {checkpoint}")
    planner = build_planner("diffuser", checkpoint, ENV, torch_device)
    result = evaluate_maze2d(planner, ENV, episodes, seeds, progress=progress, plot_path=out / "diffuser.png")
    result["checkpoint"] = str(checkpoint)
    result["machine"] = machine()
    write_json_atomic(out / "diffuser.json", result)
    print_table([result], title="quickstart: Maze2D umaze (single task)")
    typer.echo(f"wrote {out / 'diffuser.json'} and {out / 'diffuser.png'}")
