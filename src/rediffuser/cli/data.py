"""``rediffuser data ...`` commands: ``generate`` a Maze2D dataset locally, ``info`` on any D4RL-layout file.

User errors raise :class:`~rediffuser.errors.RediffuserError` subclasses; ``rediffuser.cli.main`` prints them as
one line on stderr and exits with status 2. Files are written atomically, so a failed or interrupted run leaves
no partial file behind.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from rediffuser.cli._app import data_app
from rediffuser.cli._common import ProgressOption
from rediffuser.errors import ConfigError, DatasetError
from rediffuser.outputs import DATASET, claim_output

_KUKA_NAMES = tuple(f"q{j}" for j in range(1, 8)) + tuple(
    f"b{i}.{part}" for i in range(4) for part in ("x", "y", "z", "qx", "qy", "qz", "qw", "att")
)
_OBS_NAMES = {4: ("x", "y", "vx", "vy"), 39: _KUKA_NAMES}


def _default_out(name: str, size: int, seed: int) -> Path:
    """The cache file for the default size and seed, else a size- and seed-tagged file beside it."""
    from rediffuser.data.registry import KNOWN_DATASETS, data_dir

    known = KNOWN_DATASETS[name]
    if size == known.size and seed == known.seed:
        return data_dir() / known.filename
    return data_dir() / f"{name}-n{size}-s{seed}.hdf5"


@data_app.command("generate")
def generate(
    name: Annotated[
        str,
        typer.Argument(
            help="Dataset to generate: maze2d-umaze / -medium / -large (-v1 optional), or <env>-<level>-v2 with env "
            "hopper, walker2d, halfcheetah and level medium, expert, medium-expert, medium-replay, or kuka-stacking."
        ),
    ],
    size: Annotated[
        int | None,
        typer.Option(
            "--size",
            help="Number of transitions (default D4RL's: Maze2D 1M / 2M / 4M, locomotion 1M); for kuka-stacking the "
            "number of pick-and-place demonstrations (default 12,000, about the reference's 11,649).",
        ),
    ] = None,
    seed: Annotated[
        int, typer.Option("--seed", help="Random seed for resets, targets, waypoint and action noise.")
    ] = 0,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Output HDF5 file (default: the dataset cache, $REDIFFUSER_DATA or ~/.cache/rediffuser/datasets; "
            "non-default --size/--seed get a tagged file name there).",
        ),
    ] = None,
    actor: Annotated[
        Path | None,
        typer.Option(
            "--actor",
            help="Locomotion: roll out this behaviour actor (.safetensors from 'rediffuser behaviour train') instead "
            "of the shipped one; the file then goes beside the cache under a tagged name.",
        ),
    ] = None,
    workers: Annotated[
        int | None,
        typer.Option("--workers", help="kuka-stacking: worker processes building towers (default: one per core)."),
    ] = None,
    progress: ProgressOption = True,
) -> None:
    """Generate a dataset offline: Maze2D with D4RL's waypoint-expert recipe, locomotion by rolling out a
    behaviour actor with sampled actions (D4RL's layout and flags), KUKA stacking with the inverse-kinematics
    expert (in parallel; a validation JSON beside the file)."""
    from rediffuser.data.maze2d_generator import check_size, write_maze2d
    from rediffuser.data.registry import recipe, record_checksum

    known = recipe(name)
    if workers is not None and known.family != "kuka":
        raise ConfigError("--workers applies to kuka-stacking only; the other generators run in one process")
    if known.family == "locomotion":
        _generate_locomotion(known, size, seed, out, actor, progress)
        return
    if known.family == "kuka":
        if actor is not None:
            raise ConfigError("--actor applies to the locomotion datasets only; KUKA uses the IK expert")
        _generate_kuka(known, size, seed, out, workers, progress)
        return
    if actor is not None:
        raise ConfigError("--actor applies to the locomotion datasets only; Maze2D uses the waypoint expert")
    size = check_size(known.size if size is None else size)
    target = claim_output(out if out is not None else _default_out(known.name, size, seed), DATASET)
    path, stats = write_maze2d(target, known.name, size=size, seed=seed, progress=progress)
    record_checksum(path)
    megabytes = path.stat().st_size / 2**20
    typer.echo(
        f"wrote {path} ({size:,} transitions, {megabytes:.1f} MB) in {stats.seconds:.1f} s "
        f"({stats.steps_per_second:,.0f} steps/s)"
    )


def _generate_locomotion(known, size: int | None, seed: int, out: Path | None, actor: Path | None, progress: bool):
    from rediffuser.data.registry import data_dir, file_sha256, record_checksum, write_locomotion

    if known.level in ("medium-expert", "medium-replay") and (actor is not None or size is not None):
        what = "joins the medium and expert datasets" if known.level == "medium-expert" else "replays the run"
        raise ConfigError(f"{known.name} {what} as D4RL does; it takes neither --actor nor --size")
    if size is not None and size < 1:
        raise ConfigError(f"--size must be at least 1, got {size}")
    if out is None and actor is not None:
        tag = file_sha256(actor.expanduser())[:8] if actor.expanduser().is_file() else "missing"
        out = data_dir() / f"{known.name}-actor{tag}-n{size or known.size}-s{seed}.hdf5"
    target = claim_output(out if out is not None else _default_out(known.name, size or known.size, seed), DATASET)
    stats = write_locomotion(target, known, actor, size, seed, progress)
    record_checksum(target)
    summary = ", ".join(f"{k} {v:.1f}" if isinstance(v, float) else f"{k} {v}" for k, v in stats.items())
    typer.echo(f"wrote {target} ({target.stat().st_size / 2**20:.1f} MB): {summary}")


def _generate_kuka(known, size: int | None, seed: int, out: Path | None, workers: int | None, progress: bool):
    import json

    from rediffuser._io import write_json_atomic
    from rediffuser.data.kuka_generator import write_kuka
    from rediffuser.data.registry import record_checksum

    size = known.size if size is None else size
    if size < 1:
        raise ConfigError(f"--size must be at least 1 demonstration, got {size}")
    target = claim_output(out if out is not None else _default_out(known.name, size, seed), DATASET)
    path, stats = write_kuka(target, size, seed, workers, progress)
    record_checksum(path)
    validation = path.with_name(path.name.removesuffix(".hdf5") + ".validation.json")
    write_json_atomic(validation, {"dataset": str(path), "seed": seed, **stats})
    typer.echo(json.dumps({k: round(v, 3) if isinstance(v, float) else v for k, v in stats.items()}))
    typer.echo(f"wrote {path} ({path.stat().st_size / 2**20:.1f} MB) and {validation}")


@data_app.command("export")
def export(
    dataset: Annotated[str, typer.Option("--dataset", help="A D4RL-layout HDF5 file or a known dataset name.")],
    out: Annotated[str, typer.Option("--out", help="The new Minari dataset id, e.g. rediffuser/hopper/medium-v0.")],
    format_: Annotated[str, typer.Option("--format", help="Target format: minari.")] = "minari",
    env: Annotated[
        str | None, typer.Option("--env", help="Gymnasium id recorded with it (default: the task's, e.g. Hopper-v4).")
    ] = None,
    progress: ProgressOption = True,
) -> None:
    """Export a dataset to Minari's format (into $MINARI_DATASETS_PATH or ~/.minari/datasets)."""
    from rediffuser.cli._common import open_dataset
    from rediffuser.data.minari_io import export_minari
    from rediffuser.tasks import task_of_dataset

    if format_ != "minari":
        raise ConfigError(f"unknown --format '{format_}'; the one export format is minari")
    data, name = open_dataset(dataset, progress)
    env_id = env or task_of_dataset(name).env_ids[0]
    exported = export_minari(data, out, env_id, f"{name}, exported by rediffuser")
    typer.echo(
        f"exported {name} ({len(data)} transitions) as the Minari dataset {exported}; load it as minari:{exported}"
    )


@data_app.command("info")
def info(
    path: Annotated[
        str, typer.Argument(help="A D4RL-layout HDF5 file, or the name of a cached dataset such as maze2d-umaze.")
    ],
    as_json: Annotated[bool, typer.Option("--json", help="Print the statistics as JSON instead of a table.")] = False,
) -> None:
    """Print a dataset's size, goal switches, rewards, coverage per observation dimension and attributes."""
    import json

    from rediffuser.data.registry import cache_path, canonical_dataset_name, dataset_info

    file = Path(path).expanduser()
    if not file.exists() and canonical_dataset_name(path) is not None:
        file = cache_path(path)
        if not file.exists():
            raise DatasetError(f"{path} is not generated yet; run: rediffuser data generate {path}")
    stats = dataset_info(file)
    typer.echo(json.dumps(stats, indent=2, default=str) if as_json else format_info(stats))


def format_info(stats: dict[str, Any]) -> str:
    """A readable table of :func:`rediffuser.data.registry.dataset_info`'s statistics."""
    rows: list[tuple[str, str]] = [
        ("file", f"{stats['path']} ({stats['file_mb']:.1f} MB)"),
        ("transitions", f"{stats['size']:,}"),
        ("obs / act dim", f"{stats['observation_dim']} / {stats['action_dim']}"),
        ("timeouts", f"{stats['goal_switches']:,} (goal switches in Maze2D)"),
        ("terminals", f"{stats['terminals']:,}"),
        ("reward sum", f"{stats['reward_sum']:,.1f} (mean {stats['reward_mean']:.4f})"),
    ]
    if "velocity_abs_max" in stats:
        rows.append(("|v| max", f"{stats['velocity_abs_max']:.4f}"))
        rows.append(("diffuser paths", f"{stats['diffuser_paths']:,} (goal exits, G = {tuple(stats['goal'])})"))
    rows.append(("fingerprint", stats["fingerprint"]))
    width = max(len(key) for key, _ in rows)
    lines = [f"{key:<{width}}  {value}" for key, value in rows]
    names = _OBS_NAMES.get(stats["observation_dim"], tuple(f"o{k}" for k in range(stats["observation_dim"])))
    lines += ["", f"{'obs':<7} {'min':>10} {'max':>10}"]
    lines += [
        f"{n:<7} {low:>10.4f} {high:>10.4f}"
        for n, low, high in zip(names, stats["observation_min"], stats["observation_max"], strict=True)
    ]
    lines += [
        f"{'a' + str(k):<7} {low:>10.4f} {high:>10.4f}"
        for k, (low, high) in enumerate(zip(stats["action_min"], stats["action_max"], strict=True))
    ]
    if stats["attrs"]:
        lines += ["", "attributes"] + [f"  {key} = {value}" for key, value in sorted(stats["attrs"].items())]
    return "\n".join(lines)
