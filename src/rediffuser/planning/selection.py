"""Confidence guidance (ReDiffuser Eq. 5 and 9) and the pluggable rules that pick one decision per episode.

For a candidate ``tau_h`` of horizon ``h`` with RND distance ``d`` (confidence ``c = -d``, Eq. 7):

    alpha(h) = (h / h_N) ^ p                       confidence discount, p in [0, 1]        (Eq. 9)
    u = d / alpha(h)                               the reference code's discounted uncertainty
    g(tau_h | c) = exp(beta / alpha(h) * c) = exp(-beta u)                                  (Eq. 9)

Eq. 5 samples from ``p_theta(tau) g(tau | c)``: candidates drawn from the Diffuser, one kept with probability
proportional to ``g``. Every rule here reads the array ``u`` of shape ``[N episodes, n horizons, K candidates]``
(horizons in the planner's order, longest first) and returns one (horizon, candidate) pair per episode.

Rules (:func:`make_selection`):

* ``reference`` -- the reference procedure: within each horizon the candidate with the lowest ``u``; across
  horizons the horizon with the lowest *mean* ``u`` (ties: the longer horizon).
* ``reference-softmax`` -- the same, but within a horizon a candidate is sampled with probability
  ``softmax(-beta u)``, i.e. proportional to ``g`` (the reference's ``--prob_sample`` is ``beta = 1`` with the
  Euclidean-norm distance; its KUKA planner uses ``beta = 20``).
* ``guidance`` -- Eq. 5 literally: one candidate of any horizon sampled with probability proportional to ``g``.
* ``guidance-argmax`` -- the candidate of any horizon with the highest ``g`` (lowest ``u``).

Every rule also states the probability with which it picks each candidate (``probabilities``): the planner's
``expected_action`` option executes the first action averaged under them instead of one drawn candidate's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch

from rediffuser import randomness
from rediffuser.errors import ConfigError

SELECTIONS = ("reference", "reference-softmax", "guidance", "guidance-argmax")
# Rules that take the lowest u: exp(-beta u) is monotone in u, so every beta > 0 picks the same plan.
ARGMIN_SELECTIONS = ("reference", "guidance-argmax")
BETA_HELP = (
    "Confidence proportion beta >= 0 of Eq. 9, g = exp(beta / alpha(h) * c). 0 = plain Diffuser. With the argmin "
    f"rules ({', '.join(ARGMIN_SELECTIONS)}) every beta > 0 picks the same plan, so beta is only a switch there and "
    "a value other than 0 is refused; it sets the sampling temperature of reference-softmax and guidance. "
    "Default: 20 (the paper's)."
)


def check_beta(beta: float | None, selection: str, option: str = "--beta") -> None:
    """Refuse a beta that the selection rule would silently ignore (an explicit beta > 0 with an argmin rule)."""
    if beta is None:
        return
    if not (np.isfinite(beta) and beta >= 0):
        raise ConfigError(f"{option} (the confidence proportion of Eq. 9) must be a number >= 0, got {beta}")
    if beta > 0 and selection in ARGMIN_SELECTIONS:
        raise ConfigError(
            f"{option} {beta:g} changes nothing under --selection {selection} (it takes the lowest u, which every "
            "beta > 0 agrees on); drop --beta, pass --beta 0 for plain Diffuser, or choose --selection "
            "reference-softmax or guidance, where beta is the sampling temperature"
        )


def check_expected_action(selection: str | None, beta: float | None) -> None:
    """Refuse the expected action where it would equal the chosen candidate's (an argmin rule) or where the
    planner is the plain Diffuser (beta 0); ``None`` settings are the task's and are checked by the planner."""
    if selection in ARGMIN_SELECTIONS:
        raise ConfigError(
            f"--expected-action averages over the selection rule's probabilities, but --selection {selection} "
            "picks one candidate for sure; choose --selection guidance or reference-softmax"
        )
    if beta == 0:
        raise ConfigError(
            "--expected-action averages over the confidence's probabilities, but beta 0 is the plain Diffuser; "
            "give beta > 0 or use --planner diffuser --elite K"
        )


def confidence_discount(h: int | np.ndarray, longest: int, p: float) -> np.ndarray:
    """``alpha(h) = (h / h_N) ^ p`` (Eq. 9): 1 at the longest horizon, smaller for shorter ones when ``p > 0``."""
    return np.power(np.asarray(h, dtype=np.float64) / longest, p)


def log_guidance(c: np.ndarray, h: int | np.ndarray, longest: int, beta: float, p: float) -> np.ndarray:
    """``log g(tau_h | c) = beta / alpha(h) * c`` (Eq. 9), with ``c <= 0`` the confidence."""
    return beta / confidence_discount(h, longest, p) * np.asarray(c, dtype=np.float64)


def guidance(c: np.ndarray, h: int | np.ndarray, longest: int, beta: float, p: float) -> np.ndarray:
    """The confidence guidance ``g(tau_h | c) = exp(beta / alpha(h) * c)`` in (0, 1] (Eq. 9)."""
    return np.exp(log_guidance(c, h, longest, beta, p))


def uniforms(generator: torch.Generator, shape: tuple[int, ...]) -> np.ndarray:
    """Uniform draws in [0, 1) from ``generator`` (on its own device), as float64 numpy."""
    return randomness.uniform(shape, generator).cpu().numpy()


def softmax_probabilities(logits: np.ndarray) -> np.ndarray:
    """``softmax(logits)`` along the last axis; a ``-inf`` logit (an unscored candidate) gets probability 0."""
    weights = np.exp(logits - logits.max(axis=-1, keepdims=True))
    return weights / weights.sum(axis=-1, keepdims=True)


def guidance_logits(u: np.ndarray, beta: float) -> np.ndarray:
    """``log g = -beta u`` (Eq. 9), ``-inf`` where ``u`` is ``inf`` (a candidate outside the top k), also at beta 0."""
    finite = np.isfinite(u)
    logits = np.full(u.shape, -np.inf)
    logits[finite] = -beta * u[finite]
    return logits


def one_hot(index: np.ndarray, size: int) -> np.ndarray:
    """``[..., size]`` float rows with a 1 at ``index`` ``[...]``."""
    return (np.arange(size) == np.asarray(index)[..., None]).astype(np.float64)


def sample_categorical(logits: np.ndarray, draws: np.ndarray) -> np.ndarray:
    """Index sampled from ``softmax(logits)`` along the last axis, by inverting the CDF at ``draws`` (in [0, 1))."""
    weights = np.exp(logits - logits.max(axis=-1, keepdims=True))
    cdf = np.cumsum(weights, axis=-1)
    cdf /= cdf[..., -1:]
    index = (cdf <= draws[..., None]).sum(axis=-1)
    return np.minimum(index, logits.shape[-1] - 1)


@dataclass(frozen=True)
class Selection:
    """The chosen horizon (index into the planner's horizons) and candidate of every episode, both ``[N]``."""

    horizon_index: np.ndarray
    candidate_index: np.ndarray


class SelectionRule(Protocol):
    """Picks one candidate per episode from the discounted uncertainties ``u`` ``[N, n horizons, K]``."""

    name: str

    def select(self, u: np.ndarray, generator: torch.Generator) -> Selection:
        """The choice for every episode; may draw from ``generator``."""
        ...

    def probabilities(self, u: np.ndarray) -> np.ndarray:
        """``[N, n horizons, K]``: the probability that :meth:`select` picks each candidate (rows sum to 1)."""
        ...

    def describe(self) -> dict[str, Any]:
        """The rule's settings, for result files."""
        ...


@dataclass(frozen=True)
class ReferenceSelection:
    """The reference procedure: best candidate within each horizon, then the horizon with the lowest mean ``u``.

    Args:
        beta: the confidence proportion; only ``softmax`` uses it (probabilities ``softmax(-beta u)``, i.e.
            proportional to g of Eq. 9; the reference code's ``--prob_sample`` is ``softmax(-u)``, i.e. beta = 1).
            Without softmax the choice is an argmin, which any beta > 0 leaves unchanged.
        softmax: sample within a horizon instead of taking the lowest ``u``; then one uniform draw per
            (episode, horizon) is taken from the generator (none otherwise).
    """

    beta: float
    softmax: bool = False

    @property
    def name(self) -> str:
        return "reference-softmax" if self.softmax else "reference"

    def select(self, u: np.ndarray, generator: torch.Generator) -> Selection:
        episodes = np.arange(u.shape[0])
        if self.softmax:
            within = sample_categorical(-self.beta * u, uniforms(generator, u.shape[:2]))
        else:
            within = u.argmin(axis=-1)
        horizon = u.mean(axis=-1).argmin(axis=-1)
        return Selection(horizon, within[episodes, horizon])

    def probabilities(self, u: np.ndarray) -> np.ndarray:
        horizon = one_hot(u.mean(axis=-1).argmin(axis=-1), u.shape[1])  # [N, n horizons]
        if self.softmax:
            within = softmax_probabilities(guidance_logits(u, self.beta))
        else:
            within = one_hot(u.argmin(axis=-1), u.shape[2])
        return horizon[..., None] * within

    def describe(self) -> dict[str, Any]:
        return {"rule": self.name, "beta": self.beta}


@dataclass(frozen=True)
class GuidanceSelection:
    """Eq. 5 over every candidate of every horizon: sample proportionally to ``g = exp(-beta u)`` or take its max.

    Args:
        beta: the confidence proportion of Eq. 9.
        sample: draw one candidate per episode (one uniform each); otherwise take the highest ``g``.
    """

    beta: float
    sample: bool = True

    @property
    def name(self) -> str:
        return "guidance" if self.sample else "guidance-argmax"

    def select(self, u: np.ndarray, generator: torch.Generator) -> Selection:
        flat = u.reshape(u.shape[0], -1)
        if self.sample:
            index = sample_categorical(-self.beta * flat, uniforms(generator, (u.shape[0],)))
        else:
            index = flat.argmin(axis=-1)
        return Selection(index // u.shape[2], index % u.shape[2])

    def probabilities(self, u: np.ndarray) -> np.ndarray:
        flat = u.reshape(u.shape[0], -1)
        if self.sample:
            chosen = softmax_probabilities(guidance_logits(flat, self.beta))
        else:
            chosen = one_hot(flat.argmin(axis=-1), flat.shape[1])
        return chosen.reshape(u.shape)

    def describe(self) -> dict[str, Any]:
        return {"rule": self.name, "beta": self.beta}


def make_selection(name: str, beta: float) -> SelectionRule:
    """The rule called ``name`` (one of :data:`SELECTIONS`) with confidence proportion ``beta``."""
    rules: dict[str, SelectionRule] = {
        "reference": ReferenceSelection(beta),
        "reference-softmax": ReferenceSelection(beta, softmax=True),
        "guidance": GuidanceSelection(beta),
        "guidance-argmax": GuidanceSelection(beta, sample=False),
    }
    if name not in rules:
        raise ConfigError(f"unknown selection rule '{name}'; choose one of {', '.join(SELECTIONS)}")
    return rules[name]
