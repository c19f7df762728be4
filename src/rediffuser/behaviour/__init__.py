"""Behaviour policies for locomotion datasets: Soft Actor-Critic training (sbx-rl) and the exported actors.

``actor`` has no dependency beyond NumPy and safetensors (shipped actors roll out anywhere); ``sac`` needs the
optional ``behaviour`` extra (``pip install -e ".[behaviour]"``).
"""

from rediffuser.behaviour.actor import TanhGaussianActor, load_actor, save_actor

__all__ = ["TanhGaussianActor", "load_actor", "save_actor"]
