"""``rediffuser experiment maze2d|locomotion|kuka``: the paper's experiment sets, resumable."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Any

import typer

from rediffuser.cli._app import experiment_app
from rediffuser.cli._common import DeviceOption, PresetPrecisionOption, ProgressOption, unique_seeds
from rediffuser.experiments import kuka as kuka_experiment
from rediffuser.experiments import locomotion as locomotion_experiment
from rediffuser.experiments import maze2d as maze2d_experiment
from rediffuser.experiments._ranks import is_writer
from rediffuser.hardware import check_precision
from rediffuser.outputs import EXPERIMENT, claim_output
from rediffuser.training.trainer import setup_device

RunsOption = Annotated[Path, typer.Option("--runs", help="Folder of the model runs (reused when present).")]


def with_changes(config: Any, changes: dict[str, Any]) -> Any:
    """The preset's config with the options the user gave (lists as tuples); options left unset keep the preset's."""
    chosen = {k: (tuple(v) if isinstance(v, list) else v) for k, v in changes.items() if v is not None}
    return dataclasses.replace(config, **chosen)


@experiment_app.command("maze2d")
def maze2d(
    preset: Annotated[str, typer.Option("--preset", help="quick (this machine), paper, or tiny (tests).")] = "quick",
    mazes: Annotated[list[str] | None, typer.Option("--mazes", help="Mazes to run (default all).")] = None,
    seeds: Annotated[list[int] | None, typer.Option("--seeds", help="Evaluation seeds (default the preset's).")] = None,
    episodes: Annotated[int | None, typer.Option("--episodes", help="Episodes per seed and mode.")] = None,
    modes: Annotated[list[str] | None, typer.Option("--modes", help="single and/or multi (default both).")] = None,
    sampler: Annotated[str | None, typer.Option("--sampler", help="ddpm or ddim (default the preset's).")] = None,
    sampling_steps: Annotated[int | None, typer.Option("--sampling-steps", help="Steps of the ddim sampler.")] = None,
    decisions: Annotated[int | None, typer.Option("--decisions", help="Historical decisions to collect.")] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Results folder (per-seed JSON, tables, figures). Default: results/maze2d/experiment-<preset>.",
        ),
    ] = None,
    precision: PresetPrecisionOption = None,
    runs: RunsOption = Path("runs"),
    device: DeviceOption = "auto",
    progress: ProgressOption = True,
) -> None:
    """Diffuser vs ReDiffuser (paired), the beta and p ablations, Figure 4, calibration and the fallback rule."""
    changes = {
        "mazes": mazes,
        "seeds": seeds,
        "episodes": episodes,
        "modes": modes,
        "sampler": sampler,
        "sampling_steps": sampling_steps,
        "decisions": decisions,
        "precision": precision,
    }
    run_experiment_command(maze2d_experiment, "maze2d", preset, out, runs, device, progress, changes)


@experiment_app.command("locomotion")
def locomotion(
    preset: Annotated[str, typer.Option("--preset", help="quick (this machine), paper, or tiny (tests).")] = "quick",
    datasets: Annotated[
        list[str] | None, typer.Option("--datasets", help="Datasets to run, e.g. hopper-medium-v2 (default all nine).")
    ] = None,
    seeds: Annotated[list[int] | None, typer.Option("--seeds", help="Evaluation seeds (default the preset's).")] = None,
    episodes: Annotated[int | None, typer.Option("--episodes", help="Episodes per seed.")] = None,
    candidates: Annotated[int | None, typer.Option("--candidates", help="Value-guided samples per decision.")] = None,
    sampler: Annotated[str | None, typer.Option("--sampler", help="ddpm, ddim or dpm++2m.")] = None,
    sampling_steps: Annotated[int | None, typer.Option("--sampling-steps", help="Model calls of ddim / dpm.")] = None,
    guide_scale: Annotated[
        float | None,
        typer.Option(
            "--guide-scale",
            help="Value-guidance step of both planners and the decisions (default: the preset's; quick 0: no "
            "guidance, candidates ranked by value; paper: the dataset's published one).",
        ),
    ] = None,
    diffuser: Annotated[
        str | None,
        typer.Option(
            "--diffuser",
            help="A trained Diffuser (run, checkpoint or shipped:NAME) instead of the preset's; one dataset.",
        ),
    ] = None,
    value: Annotated[
        str | None, typer.Option("--value", help="A trained value model instead of the preset's; one dataset.")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Results folder. Default: results/locomotion/experiment-<preset>, plus -dataset-states, "
            "-<confidence preset>, -top-k-K, -scaling-S, -elite-K and -expected-action where those differ from the "
            "preset's.",
        ),
    ] = None,
    precision: PresetPrecisionOption = None,
    conv: Annotated[
        str | None,
        typer.Option(
            "--conv",
            help="The denoiser's kernel-5 convolutions: direct, winograd (equal up to float32 rounding) or auto "
            "(on CPUs the faster of the two, measured at startup; direct on GPUs). "
            "Default: the preset's (quick: auto).",
        ),
    ] = None,
    compile_networks: Annotated[
        bool | None,
        typer.Option(
            "--compile/--no-compile",
            help="torch.compile the denoiser and value network (compiled twice: the first batch, then a dynamic "
            "batch as episodes end); recorded in each seed's result, not matched. Default: off.",
        ),
    ] = None,
    decision_states: Annotated[
        str | None,
        typer.Option(
            "--decision-states",
            help="Start states of the historical decisions: reset (the paper's environment reset states) or dataset "
            "(beyond the paper: states drawn from the offline dataset, covering mid-episode states; their own "
            "decisions file and confidence model; the default --out gains -dataset-states). Default: reset.",
        ),
    ] = None,
    confidence_preset: Annotated[
        str | None,
        typer.Option(
            "--confidence-preset",
            help="Preset of the confidence models: reference (the reference code's Euclidean norm on raw states, "
            "which its (k, scaling) were chosen with; also its augmentation, batch 512, 100 epochs) or quick / "
            "paper (the paper's squared distance on standardized inputs). Another experiment: the default --out "
            "gains -<preset>, and a folder of another confidence preset is refused. Default: the preset's (quick "
            "and paper: reference).",
        ),
    ] = None,
    top_k: Annotated[
        int | None,
        typer.Option(
            "--top-k",
            help="Value-embedded planning's k (candidates kept by value); another experiment: the default --out "
            "gains -top-k-K. Default: the dataset's published one.",
        ),
    ] = None,
    scaling: Annotated[
        float | None,
        typer.Option(
            "--scaling",
            help="Value-embedded planning's scaling of the RND distance (a vanishing one, e.g. 1e-9: uniform over "
            "the top k; 0: the Diffuser exactly); another experiment: the default --out gains -scaling-S. "
            "Default: the dataset's published one.",
        ),
    ] = None,
    elite: Annotated[
        int | None,
        typer.Option(
            "--elite",
            help="The Diffuser half executes the mean first action of its K best candidates by value (beyond the "
            "paper; ReDiffuser and the decisions unchanged); another experiment: the default --out gains -elite-K. "
            "Default 1: the best candidate's, as the paper.",
        ),
    ] = None,
    expected_action: Annotated[
        bool | None,
        typer.Option(
            "--expected-action/--drawn-action",
            help="The ReDiffuser half executes the first action averaged under its selection probabilities (the "
            "top k weighted by exp(-scaling d)) instead of the drawn candidate's (beyond the paper; the Diffuser "
            "half and the decisions unchanged); another experiment: the default --out gains -expected-action. "
            "Default: the drawn candidate's, as the paper.",
        ),
    ] = None,
    jobs: Annotated[
        int,
        typer.Option(
            "--jobs",
            help="Worker processes, each pinned to its share of the CPU cores, running the (dataset, seed) pairs "
            "side by side; a dataset's models are trained once, by the first worker that needs them. Default 1.",
        ),
    ] = 1,
    runs: RunsOption = Path("runs"),
    device: DeviceOption = "auto",
    progress: ProgressOption = True,
) -> None:
    """Diffuser vs ReDiffuser (value-embedded planning) on paired episodes: Table 3 beside the published columns."""
    changes = {"datasets": datasets, "episodes": episodes, "candidates": candidates}
    changes |= {"seeds": seeds, "sampler": sampler, "sampling_steps": sampling_steps, "precision": precision}
    changes |= {"guide_scale": guide_scale, "diffuser": diffuser, "value": value}
    changes |= {"conv": conv, "compile": compile_networks, "decision_states": decision_states}
    changes |= {"confidence_preset": confidence_preset, "top_k": top_k, "scaling": scaling, "elite": elite}
    changes |= {"expected_action": expected_action}
    run_experiment_command(locomotion_experiment, "locomotion", preset, out, runs, device, progress, changes, jobs=jobs)


@experiment_app.command("kuka")
def kuka(
    preset: Annotated[str, typer.Option("--preset", help="quick (this machine), paper, or tiny (tests).")] = "quick",
    seeds: Annotated[list[int] | None, typer.Option("--seeds", help="Evaluation seeds (default the preset's).")] = None,
    episodes: Annotated[int | None, typer.Option("--episodes", help="Paired episodes per seed and beta.")] = None,
    betas: Annotated[
        list[float] | None, typer.Option("--betas", help="The ablation's betas; must include 0 (Diffuser).")
    ] = None,
    sampler: Annotated[str | None, typer.Option("--sampler", help="ddpm, ddim or dpm++2m.")] = None,
    sampling_steps: Annotated[int | None, typer.Option("--sampling-steps", help="Model calls of ddim / dpm.")] = None,
    decisions: Annotated[int | None, typer.Option("--decisions", help="Historical decisions (multiple of 3).")] = None,
    diffuser: Annotated[
        str | None,
        typer.Option(
            "--diffuser",
            help="A trained KUKA Diffuser (run or checkpoint folder) instead of the preset's; it gets a confidence "
            "model of its own.",
        ),
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Results folder. Default: results/kuka/experiment-<preset> (with --diffuser: "
            "...-<preset>-diffuser-<digest>).",
        ),
    ] = None,
    precision: PresetPrecisionOption = None,
    runs: RunsOption = Path("runs"),
    device: DeviceOption = "auto",
    progress: ProgressOption = True,
) -> None:
    """Diffuser vs ReDiffuser with naive confidence on paired stacking episodes: Table 1's KUKA row and Table 4's
    beta ablation beside the published numbers."""
    changes = {"episodes": episodes, "betas": betas, "decisions": decisions, "diffuser": diffuser}
    changes |= {"seeds": seeds, "sampler": sampler, "sampling_steps": sampling_steps, "precision": precision}
    run_experiment_command(kuka_experiment, "kuka", preset, out, runs, device, progress, changes)


def run_experiment_command(
    module: Any, family: str, preset: str, out: Path | None, runs: Path, device: str, progress: bool,
    changes: dict[str, Any], **how: Any,
) -> None:  # fmt: skip
    """An experiment module's preset with the user's changes, run into ``out`` (default
    ``results/<family>/experiment-<preset>``; ``how``: options of the module's ``run_experiment`` that change how
    it runs, not what it measures; the module's ``output_suffix`` marks a default folder of other settings that make
    another experiment); prints its table."""
    if changes.get("seeds"):
        unique_seeds(changes["seeds"])
    if changes.get("precision"):
        check_precision(changes["precision"])
    config = with_changes(module.experiment_preset(preset), changes)
    suffix = module.output_suffix(preset, config) if hasattr(module, "output_suffix") else ""
    out = claim_output(out or Path("results") / family / f"experiment-{preset}{suffix}", EXPERIMENT)
    torch_device = setup_device(device)  # under torchrun: the process group (models train data-parallel)
    module.run_experiment(preset, out, runs, torch_device, config, progress and is_writer(), **how)
    if not is_writer():
        return
    typer.echo((out / "tables.md").read_text())
    figures = sorted(out.rglob("*.png"))
    also = f" and {len(figures)} figures under {out}" if figures else ""
    typer.echo(f"wrote {out / 'summary.json'}, {out / 'tables.md'}{also}")
