"""The console script's entry point: Ctrl-C while the heavy modules (PyTorch, MuJoCo) import is a clean stop."""

from __future__ import annotations

import sys

from rediffuser.errors import INTERRUPTED


def main() -> None:
    """Import the command line (seconds: PyTorch) and run it; a SIGINT during the import exits 130 with one line."""
    try:
        from rediffuser.cli import main as run
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        raise SystemExit(130) from None
    run()
