"""rediffuser: reliable diffusion planning for offline reinforcement learning.

Diffuser (trajectory diffusion planning, Janner et al. 2022) and ReDiffuser (ICML 2024: an RND confidence
function over sampled decisions and planners that use it).
"""

from __future__ import annotations

__version__ = "0.1.0"

from rediffuser._registration import register_all as _register_all  # gymnasium.make works after import

_register_all()
