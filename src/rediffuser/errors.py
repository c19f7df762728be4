"""User-facing errors.

Every error a user can cause (bad file, wrong shape, impossible option, mismatched checkpoint) is raised as a
:class:`RediffuserError` whose message names the problem and the fix in one line. The command line prints that
line to stderr and exits with status 2, without a traceback.
"""

from __future__ import annotations

INTERRUPTED = (
    "interrupted: files are written atomically, so nothing is half-written; run the same command again to "
    "resume (training and experiments continue from their last checkpoint)"
)


class RediffuserError(Exception):
    """A problem the user can fix; the message says what it is and how to fix it."""


class DatasetError(RediffuserError):
    """A dataset file is missing, corrupt, or does not have the expected layout."""


class ConfigError(RediffuserError):
    """An option or a combination of options that cannot work."""


class CheckpointError(RediffuserError):
    """A checkpoint is missing, corrupt, or incompatible with what it is used with."""


class DivergenceError(RediffuserError):
    """Training produced a NaN or infinite loss (the settings, not the code, are the usual cause)."""
