"""``rediffuser data ...`` commands (generate, info)."""

from __future__ import annotations
