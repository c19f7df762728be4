"""The ``rediffuser`` command line: thin wiring over the library modules.

Every user error (:class:`rediffuser.errors.RediffuserError`) is printed as one line on stderr with exit code 2.
"""

from __future__ import annotations

import os
import sys

import typer

from rediffuser.cli import behaviour as _behaviour
from rediffuser.cli import confidence as _confidence
from rediffuser.cli import data as _data
from rediffuser.cli import evaluate as _evaluate
from rediffuser.cli import experiment as _experiment
from rediffuser.cli import quickstart as _quickstart
from rediffuser.cli import train as _train
from rediffuser.cli._app import INVOCATION, app
from rediffuser.errors import INTERRUPTED, RediffuserError

__all__ = ["app", "main"]
_registered = (_behaviour, _confidence, _data, _evaluate, _experiment, _quickstart, _train)


# Options that take several values after one flag (``--seeds 0 1 2``); Click wants the flag repeated.
MULTI_VALUE_OPTIONS = ("--seeds", "--betas", "--ps", "--mazes", "--modes", "--datasets")


def expand_multi_value_options(argv: list[str]) -> list[str]:
    """Rewrite ``--seeds 0 1 2`` as ``--seeds 0 --seeds 1 --seeds 2`` (values run until the next ``-`` flag)."""
    expanded: list[str] = []
    option: str | None = None
    for token in argv:
        if token in MULTI_VALUE_OPTIONS:
            option = token
            continue
        if option is not None and not token.startswith("--"):
            expanded += [option, token]
            continue
        option = None
        expanded.append(token)
    return expanded


def _refuse_torchrun_outside_training(argv: list[str]) -> None:
    """Under ``torchrun`` only ``train`` (data-parallel), ``eval`` and ``experiment`` (episodes sharded) run; every
    other command would run N times side by side."""
    from rediffuser.training.trainer import refuse_torchrun

    command = next((token for token in argv if not token.startswith("-")), None)
    if command not in (None, "train", "eval", "experiment"):
        refuse_torchrun(f"rediffuser {command}")


def _exit_now_if_a_process_group_broke(code: int) -> None:
    """Under torchrun, leave at once after the one-line error: a gloo group whose peer died can abort the
    interpreter in its destructor at exit (SIGABRT instead of ``code``). Files are written atomically, so
    skipping the interpreter's clean-up loses nothing."""
    dist = sys.modules.get("torch.distributed")
    if dist is not None and dist.is_available() and dist.is_initialized():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)


def _close_process_group() -> None:
    """After a command that ran under ``torchrun``: destroy its process group (imports nothing otherwise)."""
    if "torch.distributed" in sys.modules:
        from rediffuser.training.trainer import close_process_group

        close_process_group()


def _say_interrupted() -> None:
    print(INTERRUPTED, file=sys.stderr)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the console script; turns user errors into one line on stderr and exit code 2."""
    argv = expand_multi_value_options(sys.argv[1:] if argv is None else list(argv))
    INVOCATION[:] = argv
    try:
        _refuse_torchrun_outside_training(argv)
        code = app(args=argv, standalone_mode=False)
        _close_process_group()
    except RediffuserError as error:
        print(f"error: {error}", file=sys.stderr)
        _exit_now_if_a_process_group_broke(2)
        raise SystemExit(2) from None
    except typer.Exit as done:
        if done.exit_code == 130:  # Typer's translation of Ctrl-C (SIGINT)
            _say_interrupted()
        elif not done.exit_code:
            _close_process_group()
        raise SystemExit(done.exit_code) from None
    except (typer.Abort, KeyboardInterrupt):
        _say_interrupted()
        raise SystemExit(130) from None
    except typer.TyperException as error:  # usage errors: unknown option, missing value, ...
        show = getattr(error, "show", None)
        if show is None:
            raise
        show()
        raise SystemExit(getattr(error, "exit_code", 2) or 2) from None
    if isinstance(code, int) and code:
        if code == 130:  # Ctrl-C inside a command, returned as an exit code by Typer
            _say_interrupted()
        raise SystemExit(code)
