"""``rediffuser eval``: evaluate a planner over seeds x episodes; table, JSON and plots."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from rediffuser import __version__
from rediffuser._io import write_json_atomic
from rediffuser.cli._app import app, command_line
from rediffuser.cli._common import (
    BetaOption,
    CompileOption,
    ConfidenceOption,
    ConvOption,
    DeviceOption,
    HorizonGapOption,
    POption,
    PrecisionOption,
    ProgressOption,
    SamplerOption,
    SamplesPerHorizonOption,
    SamplingStepsOption,
    ScalingOption,
    SeedsOption,
    SelectionOption,
    ValueOption,
    unique_seeds,
)
from rediffuser.errors import ConfigError
from rediffuser.evaluation.harness import Execution, check_execution
from rediffuser.evaluation.harness import evaluate as evaluate_planner
from rediffuser.evaluation.loading import PLANNERS, build_planner
from rediffuser.evaluation.results import print_table
from rediffuser.evaluation.seed_files import SeedFiles, parts_folder
from rediffuser.hardware import machine
from rediffuser.outputs import PLOT, RESULT_JSON, claim_output
from rediffuser.planning.options import GuideOptions, PlannerOptions
from rediffuser.tasks import task_of_env
from rediffuser.training.checkpoint import resolve_checkpoint_dir, weights_digest
from rediffuser.training.trainer import distributed_rank, setup_device


@app.command("eval")
def evaluate(
    checkpoint: Annotated[
        Path,
        typer.Option("--checkpoint", "--diffuser", help="The run to evaluate: a Diffuser (or BC) run or checkpoint."),
    ],
    env: Annotated[str, typer.Option("--env", help="Environment, e.g. maze2d-umaze-v1 or hopper.")],
    planner: Annotated[str, typer.Option("--planner", help=f"Planner: {', '.join(PLANNERS)}.")] = "diffuser",
    multi_task: Annotated[
        bool, typer.Option("--multi-task", help="Maze2D: a new random target every episode.")
    ] = False,
    episodes: Annotated[int, typer.Option("--episodes", help="Episodes per seed (run in lockstep).")] = 100,
    seeds: SeedsOption = None,
    out: Annotated[Path, typer.Option("--out", help="Result JSON file; the plot goes beside it.")] = Path(
        "results.json"
    ),
    sampler: SamplerOption = "ddpm",
    sampling_steps: SamplingStepsOption = None,
    candidates: Annotated[
        int, typer.Option("--candidates", help="Samples per decision (diffuser); with --value the best by value.")
    ] = 1,
    value: ValueOption = None,
    guide_scale: Annotated[
        float | None,
        typer.Option("--guide-scale", help="Step size of value guidance. Default: the dataset's (mostly 0.1)."),
    ] = None,
    guide_steps: Annotated[int, typer.Option("--guide-steps", help="Guidance gradient steps per reverse step.")] = 2,
    t_stopgrad: Annotated[
        int | None,
        typer.Option("--t-stopgrad", help="No guidance below this diffusion step. Default: the dataset's (mostly 2)."),
    ] = None,
    scale_grad_by_std: Annotated[
        bool, typer.Option("--scale-grad-by-std", help="Scale the value gradient by the posterior std, not variance.")
    ] = False,
    confidence: ConfidenceOption = None,
    beta: BetaOption = None,
    p: POption = None,
    horizon_gap: HorizonGapOption = None,
    samples_per_horizon: SamplesPerHorizonOption = None,
    selection: SelectionOption = None,
    top_k: Annotated[
        int | None,
        typer.Option(
            "--top-k",
            help="Keep the top k candidates by value before the confidence chooses. Default with --value: the "
            "dataset's published k (e.g. hopper-medium 2).",
        ),
    ] = None,
    scaling: ScalingOption = None,
    elite: Annotated[
        int,
        typer.Option(
            "--elite",
            help="Diffuser planner with --value: execute the mean first action of the K best candidates by value "
            "(1: the best one's, the paper's).",
        ),
    ] = 1,
    expected_action: Annotated[
        bool,
        typer.Option(
            "--expected-action",
            help="Planner rediffuser: execute the first action averaged under the selection's probabilities (with "
            "--value: the top k weighted by exp(-scaling d)) instead of the drawn candidate's (beyond the paper).",
        ),
    ] = False,
    precision: PrecisionOption = "fp32",
    compile_: CompileOption = False,
    conv: ConvOption = "auto",
    execute_actions: Annotated[
        int,
        typer.Option(
            "--execute-actions",
            help="Locomotion: execute up to K actions of each plan before replanning (1: replan at every step, the "
            "paper's protocol).",
        ),
    ] = 1,
    gate_confidence: Annotated[
        float | None,
        typer.Option(
            "--gate-confidence",
            help="With --execute-actions K > 1: execute a plan's next action only while the confidence of the rest "
            "of the plan from the state reached is at least this (c <= 0; needs --planner rediffuser).",
        ),
    ] = None,
    plot: Annotated[
        bool,
        typer.Option(
            "--plot/--no-plot",
            "--figure5",
            help="Plot beside the JSON: Maze2D planned and executed paths (Figure 4); locomotion planned vs executed "
            "states of the first episode (Figure 5; --figure5 is the same switch).",
        ),
    ] = True,
    device: DeviceOption = "auto",
    progress: ProgressOption = True,
) -> None:
    """Evaluate a planner with the task's control scheme (Maze2D: plan once and follow; locomotion: replan every
    step): per-seed and overall normalized score, success rate and time per decision."""
    seeds = unique_seeds(seeds or [0])
    if scaling is not None and beta is not None:
        raise ConfigError("--scaling is Eq. 11's beta for value-embedded planning: give --scaling or --beta, not both")
    beta = scaling if scaling is not None else beta
    options = PlannerOptions(
        sampler=sampler,
        steps=sampling_steps,
        candidates=candidates,
        value=value,
        guide=GuideOptions(guide_scale, guide_steps, t_stopgrad, scale_grad_by_std),
        confidence=confidence,
        beta=beta,
        p=p,
        horizon_gap=horizon_gap,
        samples_per_horizon=samples_per_horizon,
        selection=selection,
        top_k=top_k,
        precision=precision,
        compile=compile_,
        conv=conv,
        elite=elite,
        expected_action=expected_action,
    )
    execution = Execution(execute_actions, gate_confidence)
    task = task_of_env(env)
    check_execution(execution, task.control, has_confidence=planner == "rediffuser")
    if multi_task and not task.goal_conditioned:
        raise ConfigError(f"--multi-task draws random goals; {task.name} has none, drop it")
    torch_device = setup_device(device)  # under torchrun: the process group; every rank runs its share of episodes
    rank, _ = distributed_rank()
    if rank > 0:  # rank 0 alone writes; the others plan their episodes and hand the results over
        built = build_planner(planner, checkpoint, env, torch_device, options)
        evaluate_planner(built, env, episodes, seeds, multi_task, False, None, task=task, execution=execution)
        return
    out = claim_output(out, RESULT_JSON)
    plot_path = claim_output(out.with_suffix(".png"), PLOT, option="the plot beside --out") if plot else None
    built = build_planner(planner, checkpoint, env, torch_device, options)
    seed_files = None
    if distributed_rank()[1] == 1:  # one process: finished seeds are kept, and read back when run again
        models = {"checkpoint": checkpoint, "value": value, "confidence": confidence}
        key = {
            "version": __version__,
            "planner": built.describe(),
            "env": env,
            "episodes": episodes,
            "multi_task": multi_task,
            "execution": execution.describe(),
            "device": torch_device.type,
            "weights": {role: weights_digest(path) for role, path in models.items() if path is not None},
        }
        seed_files = SeedFiles.open(parts_folder(out), key)
    result = evaluate_planner(
        built, env, episodes, seeds, multi_task, progress, plot_path, task=task, execution=execution,
        seed_files=seed_files,
    )  # fmt: skip
    result["checkpoint"] = str(resolve_checkpoint_dir(checkpoint))
    result["machine"] = machine()
    result["command"] = command_line()
    write_json_atomic(out, result)
    if seed_files is not None:
        seed_files.remove()
    print_table([result], title=f"{planner} on {result['env']}")
    wrote_plot = plot_path is not None and plot_path.exists()
    typer.echo(f"wrote {out}" + (f" and {plot_path}" if wrote_plot else ""))


@app.command("export")
def export(
    checkpoint: Annotated[Path, typer.Option("--checkpoint", help="Run or checkpoint folder to export.")],
    out: Annotated[Path, typer.Option("--out", help="Destination folder of the planning-only checkpoint.")],
) -> None:
    """Write a planning-only copy of a checkpoint (EMA weights + metadata, no optimizer state)."""
    from rediffuser.training.checkpoint import export_checkpoint

    typer.echo(f"exported to {export_checkpoint(checkpoint, out)}")
