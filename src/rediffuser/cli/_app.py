"""The Typer application objects that the command modules attach to."""

from __future__ import annotations

import typer

# The command line being run (set by ``rediffuser.cli.main``), recorded in result files.
INVOCATION: list[str] = []


def command_line() -> str:
    """The current command as a shell line, e.g. ``rediffuser eval --checkpoint RUN ...``."""
    import shlex

    return shlex.join(["rediffuser", *INVOCATION])


app = typer.Typer(
    name="rediffuser",
    help="Reliable diffusion planning: Diffuser and ReDiffuser for offline RL.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
train_app = typer.Typer(
    help="Train models (diffusion planner, value function, confidence, behaviour cloning).", no_args_is_help=True
)
data_app = typer.Typer(help="Generate and inspect offline datasets.", no_args_is_help=True)
decisions_app = typer.Typer(help="Historical decisions for ReDiffuser's confidence function.", no_args_is_help=True)
app.add_typer(train_app, name="train")
app.add_typer(data_app, name="data")
app.add_typer(decisions_app, name="decisions")
experiment_app = typer.Typer(help="Reproduce the paper's experiments end to end.", no_args_is_help=True)
app.add_typer(experiment_app, name="experiment")
behaviour_app = typer.Typer(help="Behaviour policies (SAC) for the locomotion datasets.", no_args_is_help=True)
app.add_typer(behaviour_app, name="behaviour")
