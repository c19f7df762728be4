"""``rediffuser behaviour train|evaluate``: SAC behaviour policies for the locomotion datasets."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Annotated, Any

import typer

from rediffuser.cli._app import behaviour_app
from rediffuser.errors import ConfigError
from rediffuser.outputs import BEHAVIOUR_PACK, BEHAVIOUR_RUN, RESULT_JSON, claim_output


def _eta(seconds: float) -> str:
    minutes = int(seconds // 60)
    return f"{minutes // 60}h{minutes % 60:02d}m"


@behaviour_app.command("train")
def train(
    env: Annotated[str, typer.Option("--env", help="hopper, walker2d or halfcheetah (Gymnasium *-v4).")],
    out: Annotated[Path, typer.Option("--out", help="Run folder; an interrupted run in it is resumed.")],
    steps: Annotated[int, typer.Option("--steps", help="Environment steps in total.")] = 1_000_000,
    seed: Annotated[int, typer.Option("--seed", help="Seed of networks, exploration and environment.")] = 0,
    snapshot_every: Annotated[
        int, typer.Option("--snapshot-every", help="Save, export the actor and evaluate every this many steps.")
    ] = 10_000,
    eval_episodes: Annotated[int, typer.Option("--eval-episodes", help="Evaluation episodes per snapshot.")] = 10,
    learning_starts: Annotated[
        int, typer.Option("--learning-starts", help="Random-action steps before the first update.")
    ] = 10_000,
    updates_every: Annotated[
        int, typer.Option("--updates-every", help="Collect this many steps, then run as many updates at once.")
    ] = 8,
    rebuild_replay: Annotated[
        bool,
        typer.Option(
            "--rebuild-replay",
            help="Resuming a packed run (no replay chunks): refill the buffer by rolling out its snapshots "
            "(approximate; recorded in replay_rebuilds.json).",
        ),
    ] = False,
) -> None:
    """Train a Soft Actor-Critic behaviour policy (sbx-rl) that checkpoints, evaluates and exports its actor."""
    from rediffuser.behaviour.sac import BehaviourConfig, BehaviourRun

    config = BehaviourConfig(
        env=env,
        steps=steps,
        seed=seed,
        snapshot_every=snapshot_every,
        eval_episodes=eval_episodes,
        learning_starts=learning_starts,
        updates_every=updates_every,
    )
    run = BehaviourRun(config, claim_output(out, BEHAVIOUR_RUN))
    run.check_config()
    start = run.completed_step()
    if start:
        typer.echo(f"resuming {out} from step {start}")
    began = time.perf_counter()

    def report(row: dict[str, Any]) -> None:
        done = row["step"] - start
        eta = (time.perf_counter() - began) / max(done, 1) * (config.steps - row["step"])
        typer.echo(
            f"step {row['step']:>8d}/{config.steps}  return {row['return_mean']:8.1f} ± {row['return_std']:6.1f}"
            f"  normalized {row['normalized_mean']:5.1f}  speed {row['forward_speed']:5.2f} m/s"
            f"  falls {row['falls']}/{config.eval_episodes}  {row['steps_per_second']:.0f} steps/s  ETA {_eta(eta)}"
        )

    from rediffuser.data.locomotion_generator import generate_replay_dataset

    run.train(progress=report, rebuild_replay=generate_replay_dataset if rebuild_replay else None)
    typer.echo(f"done: {config.steps} steps; actors in {run.out / 'snapshots'}, curve in {run.out / 'curve.jsonl'}")


@behaviour_app.command("pack")
def pack(
    run: Annotated[Path, typer.Option("--run", help="The behaviour run folder to pack.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for the pack (replaced if it holds an earlier one).")],
    every: Annotated[
        int, typer.Option("--every", help="Keep the snapshot every this many steps (and the first and last).")
    ] = 50_000,
) -> None:
    """Pack a run to resume on another machine: config, curve, learner state and sparse snapshots (a few MB, no
    replay buffer); resume it with 'behaviour train --out PACK --rebuild-replay'."""
    from rediffuser.behaviour.sac import pack_run

    if not (run / "config.json").is_file():
        raise ConfigError(f"--run {run} is not a behaviour run (no config.json); give a 'behaviour train' --out")
    summary = pack_run(run, claim_output(out, BEHAVIOUR_PACK), every=every)
    typer.echo(
        f"packed {run} at step {summary['step']} into {out}: {len(summary['snapshots'])} snapshots, "
        f"{summary['bytes'] / 1e6:.1f} MB"
    )


@behaviour_app.command("evaluate")
def evaluate(
    actor: Annotated[Path, typer.Option("--actor", help="An exported actor (.safetensors).")],
    episodes: Annotated[int, typer.Option("--episodes", help="Episodes to roll out.")] = 10,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the resets and the action noise.")] = 0,
    deterministic: Annotated[
        bool, typer.Option("--deterministic/--sampled", help="Mean actions instead of sampled ones.")
    ] = False,
    out: Annotated[Path | None, typer.Option("--out", help="Also write the result as JSON here.")] = None,
) -> None:
    """Roll out an exported actor and print its return, normalized score, falls and forward speed."""
    from rediffuser.behaviour.actor import load_actor
    from rediffuser.behaviour.sac import evaluate_actor

    if episodes <= 0:
        raise ConfigError(f"--episodes must be positive, got {episodes}")
    out = claim_output(out, RESULT_JSON) if out is not None else None
    policy = load_actor(actor)
    env = str(policy.metadata.get("env", ""))
    if not env:
        raise ConfigError(f"{actor} does not name its environment in its metadata; re-export it")
    result = evaluate_actor(policy, env, episodes, seed, deterministic=deterministic)
    typer.echo(
        f"{env}: return {result['return_mean']:.1f} ± {result['return_std']:.1f}, normalized "
        f"{result['normalized_mean']:.1f}, falls {result['falls']}/{episodes}, speed {result['forward_speed']:.2f} m/s"
    )
    if out is not None:
        from rediffuser._io import write_json_atomic
        from rediffuser.cli._app import command_line
        from rediffuser.hardware import machine

        overall = {"normalized_mean": result["normalized_mean"], "episodes": episodes, "seed": seed}
        payload = {"command": command_line(), "actor": str(actor), "actor_metadata": policy.metadata,
                   "deterministic": deterministic, "overall": overall, "result": result,
                   "machine": machine()}  # fmt: skip
        write_json_atomic(out, payload)
