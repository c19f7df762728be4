"""The confidence function of ReDiffuser: RND networks, historical decisions, training (Sec. 3.2, 3.3.1).

Models never import planners: this package does not depend on :mod:`rediffuser.planning`.
"""

from rediffuser.confidence.config import CONFIDENCE_PRESETS, ConfidenceConfig, confidence_preset
from rediffuser.confidence.decisions import (
    DecisionSet,
    collect_decisions,
    decision_inputs,
    pad_with_target,
    rnd_layout,
    training_inputs,
    truncate,
)
from rediffuser.confidence.identity import diffuser_identity, require_same_diffuser
from rediffuser.confidence.rnd import ConfidenceModel, load_confidence_model
from rediffuser.confidence.training import train_confidence
from rediffuser.tasks import horizon_set

__all__ = [
    "CONFIDENCE_PRESETS",
    "ConfidenceConfig",
    "ConfidenceModel",
    "DecisionSet",
    "collect_decisions",
    "confidence_preset",
    "decision_inputs",
    "diffuser_identity",
    "horizon_set",
    "load_confidence_model",
    "pad_with_target",
    "require_same_diffuser",
    "rnd_layout",
    "train_confidence",
    "training_inputs",
    "truncate",
]
