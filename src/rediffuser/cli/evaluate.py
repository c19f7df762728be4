"""``rediffuser eval``: evaluate a planner over seeds x episodes; table, JSON and plots."""

from __future__ import annotations

import platform
from pathlib import Path
from typing import Annotated

import torch
import typer

from rediffuser._io import write_json_atomic
from rediffuser.cli._app import app, command_line
from rediffuser.cli._common import unique_seeds
from rediffuser.errors import ConfigError
from rediffuser.evaluation.loading import PLANNERS, ConfidenceOptions, build_planner
from rediffuser.evaluation.maze2d import evaluate_maze2d
from rediffuser.evaluation.results import print_table
from rediffuser.outputs import PLOT, RESULT_JSON, claim_output
from rediffuser.planning.selection import BETA_HELP, SELECTIONS
from rediffuser.training.checkpoint import resolve_checkpoint_dir
from rediffuser.training.trainer import pick_device


def machine() -> dict[str, object]:
    """What a result was measured on."""
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cuda": torch.cuda.get_device_name() if torch.cuda.is_available() else None,
    }


@app.command("eval")
def evaluate(
    checkpoint: Annotated[Path, typer.Option("--checkpoint", help="Diffuser run or checkpoint folder.")],
    env: Annotated[str, typer.Option("--env", help="Environment, e.g. maze2d-umaze-v1.")],
    planner: Annotated[str, typer.Option("--planner", help=f"Planner: {', '.join(PLANNERS)}.")] = "diffuser",
    multi_task: Annotated[bool, typer.Option("--multi-task", help="A new random target every episode.")] = False,
    episodes: Annotated[int, typer.Option("--episodes", help="Episodes per seed (run in lockstep).")] = 100,
    seeds: Annotated[list[int] | None, typer.Option("--seeds", help="Evaluation seeds (repeat the option).")] = None,
    out: Annotated[Path, typer.Option("--out", help="Result JSON file; plots go beside it.")] = Path("results.json"),
    sampler: Annotated[str, typer.Option("--sampler", help="ddpm (all steps) or ddim (fewer steps).")] = "ddpm",
    sampling_steps: Annotated[int | None, typer.Option("--sampling-steps", help="Steps of the ddim sampler.")] = None,
    candidates: Annotated[int, typer.Option("--candidates", help="Samples per decision (diffuser).")] = 1,
    confidence: Annotated[
        Path | None, typer.Option("--confidence", help="Confidence (RND) checkpoint for --planner rediffuser.")
    ] = None,
    beta: Annotated[float | None, typer.Option("--beta", help=BETA_HELP)] = None,
    p: Annotated[
        float | None, typer.Option("--p", help="Horizon discount power p in [0, 1]; default 0.2 / 0.4 / 0.6 by maze.")
    ] = None,
    horizon_gap: Annotated[
        int | None, typer.Option("--horizon-gap", help="Gap between candidate horizons (default: the model's).")
    ] = None,
    samples_per_horizon: Annotated[
        int, typer.Option("--samples-per-horizon", help="Candidates sampled at each horizon.")
    ] = 16,
    selection: Annotated[
        str, typer.Option("--selection", help=f"Selection rule: {', '.join(SELECTIONS)}.")
    ] = "reference",
    plot: Annotated[bool, typer.Option("--plot/--no-plot", help="Plot a few episodes beside the JSON.")] = True,
    device: Annotated[str, typer.Option("--device", help="auto, cpu or cuda[:N].")] = "auto",
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Show progress.")] = True,
) -> None:
    """Evaluate a planner: per-seed and overall normalized score, success rate and time per decision."""
    seeds = unique_seeds(seeds or [0])
    out = claim_output(out, RESULT_JSON)
    if is_locomotion(env):
        _evaluate_locomotion(checkpoint, env, planner, episodes, seeds, out, device, progress)
        return
    if planner == "bc":
        raise ConfigError("--planner bc evaluates on the locomotion environments (hopper, walker2d, halfcheetah)")
    plot_path = claim_output(out.with_suffix(".png"), PLOT, option="the plot beside --out") if plot else None
    options = ConfidenceOptions(confidence, beta, p, horizon_gap, samples_per_horizon, selection)
    built = build_planner(
        planner,
        checkpoint,
        env,
        pick_device(device),
        sampler,
        sampling_steps,
        candidates,
        options,  # type: ignore[arg-type]
    )
    result = evaluate_maze2d(built, env, episodes, seeds, multi_task, progress, plot_path)
    result["checkpoint"] = str(resolve_checkpoint_dir(checkpoint))
    result["machine"] = machine()
    result["command"] = command_line()
    write_json_atomic(out, result)
    print_table([result], title=f"{planner} on {result['env']}")
    typer.echo(f"wrote {out}" + (f" and {plot_path}" if plot_path else ""))


def is_locomotion(env: str) -> bool:
    from rediffuser.envs.locomotion import locomotion_spec

    try:
        locomotion_spec(env)
    except ConfigError:
        return False
    return True


def _evaluate_locomotion(
    checkpoint: Path, env: str, planner: str, episodes: int, seeds: list[int], out: Path, device: str, progress: bool
) -> None:
    """Locomotion: behaviour cloning today; the Diffuser planners need value-guided replanning (not built yet)."""
    from rediffuser.baselines.bc import load_bc_policy
    from rediffuser.envs.locomotion import locomotion_spec
    from rediffuser.evaluation.locomotion import evaluate_locomotion
    from rediffuser.presets import require_task_dims

    if planner != "bc":
        raise ConfigError(
            f"--planner {planner} on {env} needs value-guided replanning at every step, which this version does "
            "not have yet; evaluate a behaviour-cloning run with --planner bc"
        )
    policy, meta = load_bc_policy(checkpoint, pick_device(device))
    spec = locomotion_spec(env)
    dataset = meta["dataset"]
    require_task_dims(spec.name, dataset["observation_dim"], dataset["action_dim"], f"the checkpoint {checkpoint}")
    if meta.get("task") != spec.name:
        raise ConfigError(f"the checkpoint was trained for '{meta.get('task')}', not for {spec.name}")
    description = {"planner": "bc", "dataset": dataset["name"], "step": meta.get("step")}
    result = evaluate_locomotion(policy.act, spec.name, episodes, seeds, description, progress)
    result["checkpoint"] = str(resolve_checkpoint_dir(checkpoint))
    result["machine"] = machine()
    result["command"] = command_line()
    write_json_atomic(out, result)
    print_table([result], title=f"bc on {result['env']}")
    typer.echo(f"wrote {out}")


@app.command("export")
def export(
    checkpoint: Annotated[Path, typer.Option("--checkpoint", help="Run or checkpoint folder to export.")],
    out: Annotated[Path, typer.Option("--out", help="Destination folder of the planning-only checkpoint.")],
) -> None:
    """Write a planning-only copy of a checkpoint (EMA weights + metadata, no optimizer state)."""
    from rediffuser.training.checkpoint import export_checkpoint

    typer.echo(f"exported to {export_checkpoint(checkpoint, out)}")
