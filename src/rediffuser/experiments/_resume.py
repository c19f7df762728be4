"""What every experiment pipeline shares: its folder is marked as its own, a seed's stored result is reused only
when it was computed with the same settings, and model runs are reused or finished when their settings match (so
an interrupted experiment resumes where it stopped)."""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from rediffuser._io import write_json_atomic
from rediffuser.confidence import DecisionSet, confidence_preset, train_confidence
from rediffuser.config import to_dict
from rediffuser.errors import ConfigError
from rediffuser.experiments._ranks import is_writer, log, sync
from rediffuser.hardware import machine
from rediffuser.outputs import EXPERIMENT, claim_output
from rediffuser.planning.options import PlannerOptions
from rediffuser.training.checkpoint import CHECKPOINT_DIR, WEIGHTS_FILE, load_checkpoint
from rediffuser.training.trainer import same_run_setting

COUNTS = ("episodes", "candidates", "decisions", "keep", "max_episode_steps", "top_k", "samples_per_horizon",
          "samples_per_condition", "dataset_size", "elite")  # fmt: skip
"""An experiment config's fields (those it has) that must be at least 1 where set."""


def check_experiment_settings(config: Any) -> None:
    """Refuse impossible seeds, counts, planner settings or confidence preset of an experiment ``config`` before any
    model is trained: the experiment would otherwise meet them only after its models and decisions, hours later."""
    seeds = tuple(config.seeds)
    if not seeds or min(seeds) < 0 or len(set(seeds)) < len(seeds):
        raise ConfigError(f"--seeds must be distinct integers >= 0, got {' '.join(map(str, seeds)) or 'none'}")
    for name in COUNTS:
        value = getattr(config, name, None)
        if value is not None and value < 1:
            raise ConfigError(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    for name in ("datasets", "mazes", "modes"):
        if hasattr(config, name) and not tuple(getattr(config, name)):
            raise ConfigError(f"--{name} names nothing; list at least one")
    decisions = getattr(config, "decisions", None)
    kept = getattr(config, "keep", None) or getattr(config, "samples_per_condition", None)  # per start state
    if decisions is not None and kept is not None and decisions % kept:
        raise ConfigError(
            f"--decisions {decisions} is not a multiple of the {kept} decisions kept per start state; "
            f"use {max(kept, decisions - decisions % kept)}"
        )
    scaling = getattr(config, "scaling", None)
    if scaling is not None and not (math.isfinite(scaling) and scaling >= 0):
        raise ConfigError(f"--scaling must be a number >= 0 (0: the Diffuser exactly), got {scaling}")
    candidates = getattr(config, "candidates", None)
    for name in ("keep", "top_k", "elite"):
        value = getattr(config, name, None)
        if candidates is not None and value is not None and value > candidates:
            raise ConfigError(f"--{name.replace('_', '-')} {value} exceeds --candidates {candidates}; lower it")
    PlannerOptions(
        sampler=config.sampler,
        steps=config.sampling_steps,
        precision=config.precision,
        conv=getattr(config, "conv", "direct"),
        beta=scaling,  # checked against expected_action: scaling 0 is the plain Diffuser
        expected_action=getattr(config, "expected_action", False),
    )
    confidence_preset(config.confidence_preset)


def open_experiment(out: Path, preset: str, config: Any, identity: tuple[str, ...] = ()) -> None:
    """Check the settings (:func:`check_experiment_settings`) and that ``out`` may hold this experiment, then mark it
    (``experiment.json``) as the experiment's output.

    ``identity``: the config fields that make another experiment rather than a changed run of this one (e.g. the
    locomotion confidence preset); a folder marked with other values of them is refused
    (:func:`check_same_experiment`), as resuming there would replace its stored seeds."""
    check_experiment_settings(config)
    claim_output(out, EXPERIMENT, quiet=True)
    check_same_experiment(out, config, identity)
    sync("checking the output folder")  # every rank checked it before rank 0 writes into it
    if is_writer() and not (out / "experiment.json").exists():
        write_json_atomic(out / "experiment.json", {"preset": preset, "config": config.__dict__})


def check_same_experiment(out: Path, config: Any, identity: tuple[str, ...]) -> None:
    """Refuse ``out`` when its ``experiment.json`` records other values of the ``identity`` fields than ``config``
    (a field that the file lacks, written before the field existed, counts as the field's default)."""
    marker = out / "experiment.json"
    if not identity or not marker.exists():
        return
    stored = json.loads(marker.read_text()).get("config", {})
    defaults = {field.name: field.default for field in dataclasses.fields(config)}
    for name in identity:
        had, wanted = stored.get(name, defaults[name]), getattr(config, name)
        if had != wanted:
            option = f"--{name.replace('_', '-')}"
            raise ConfigError(
                f"{out} holds the experiment with {option} {had}, not {wanted}: resuming there would replace its "
                f"seeds; pass another --out (or {option} {had})"
            )


def write_summary(out: Path, preset: str, config: Any, summary: dict[str, Any], **extra: Any) -> None:
    """``summary.json``: the preset, config, summary, any ``extra`` sections (e.g. the locomotion ``totals``) and
    the machine it was measured on (its timings' CPU)."""
    payload = {"preset": preset, "config": config.__dict__, "summary": summary, **extra, "machine": machine()}
    write_json_atomic(out / "summary.json", payload)


def stored_result(path: Path, settings: dict[str, Any], ignore: tuple[str, ...] = ()) -> dict[str, Any] | None:
    """The result stored at ``path`` if it was computed with ``settings`` (else None: compute it again); keys in
    ``ignore`` of the stored settings (ones that no longer decide reuse) are left out of the comparison."""
    if not path.exists():
        return None
    stored = json.loads(path.read_text())
    kept = {k: v for k, v in stored.get("settings", {}).items() if k not in ignore}
    return stored if "settings" in stored and kept == settings else None


def store_result(path: Path, result: dict[str, Any], settings: dict[str, Any]) -> dict[str, Any]:
    """Write ``result`` with the ``settings`` it was computed with (atomically, on rank 0); returns it."""
    result["settings"] = settings
    if is_writer():
        write_json_atomic(path, result)
    return result


PRECISION_DOC = (
    "precision of the planners' sampling and scoring: fp32, bf16 or auto (bf16 where the hardware computes it and "
    "the task's bf16 check passed); the models the experiment trains stay fp32"
)


def with_precision(settings: dict[str, Any], precision: str) -> dict[str, Any]:
    """A seed's stored settings with the planners' resolved ``precision`` added when it is not fp32 (fp32 runs keep
    the settings that earlier results were stored with, so they are still reused)."""
    return settings if precision == "fp32" else {**settings, "precision": precision}


def finished_run(folder: Path, wanted: dict[str, Any]) -> bool:
    """Whether ``folder`` holds a run of exactly these settings that reached its last step (else: train it)."""
    meta_path = folder / CHECKPOINT_DIR / "meta.json"
    if not meta_path.exists():
        return False
    stored = load_checkpoint(folder).meta
    if not same_run_setting(stored.get("config"), json.loads(json.dumps(wanted))):
        raise ConfigError(
            f"{folder} holds a run trained with other settings than this experiment asks for; pass another "
            "--runs folder or move that run away"
        )
    return stored.get("step", 0) >= wanted["train"]["steps"]


def _shipped_instead_of(folder: Path, shipped_name: str) -> tuple[Path, dict[str, Any]] | None:
    """The shipped checkpoint ``shipped_name`` and its meta, when the package ships it and the run ``folder`` holds
    no run yet (a run of the experiment's own is always kept); else None."""
    from rediffuser.assets import SHIPPED, shipped_checkpoint

    if (folder / CHECKPOINT_DIR / "meta.json").exists() or shipped_name not in SHIPPED:
        return None
    shipped = shipped_checkpoint(shipped_name)
    return shipped, json.loads((shipped / "meta.json").read_text())


def shipped_if_preset(folder: Path, wanted: dict[str, Any], shipped_name: str) -> Path:
    """The shipped checkpoint ``shipped_name`` in place of the run ``folder`` when ``folder`` holds no run yet and the
    shipped model was trained with exactly ``wanted`` for all its steps (so an experiment does not train again what
    the package ships); else ``folder`` (trained, resumed or reused as before)."""
    found = _shipped_instead_of(folder, shipped_name)
    if found is None:
        return folder
    shipped, meta = found
    wanted = json.loads(json.dumps(wanted))
    same = same_run_setting(meta.get("config"), wanted) and meta.get("step", 0) >= wanted["train"]["steps"]
    return shipped if same else folder


def shipped_confidence_if_same(folder: Path, decisions: DecisionSet, preset: str, shipped_name: str) -> Path | None:
    """The shipped confidence checkpoint ``shipped_name`` when ``folder`` holds no run yet and the shipped model was
    trained on exactly these ``decisions`` (their fingerprint) with the ``preset``'s settings; else None."""
    found = _shipped_instead_of(folder, shipped_name)
    if found is None:
        return None
    shipped, meta = found
    trained_on = meta.get("info", {}).get("decisions", {}).get("fingerprint")
    wanted = json.loads(json.dumps(to_dict(confidence_preset(preset))))
    return shipped if trained_on == decisions.fingerprint() and same_run_setting(meta.get("config"), wanted) else None


def ensure_confidence(
    name: str, decisions: DecisionSet, preset: str, folder: Path, device: torch.device, progress: bool
) -> None:
    """Train the confidence model on ``decisions`` in ``folder`` unless a finished run of the same decisions and
    preset is there, weights included; an unfinished one resumes. A run of other settings there is the experiment's
    own: it is replaced; so is a meta without its weights (``wip/`` may keep a large model's meta only), trained
    again from the decisions (on the same CPU kind and thread count: the same weights)."""
    meta_path = folder / CHECKPOINT_DIR / "meta.json"
    stored = json.loads(meta_path.read_text()) if meta_path.exists() else {}
    trained_on = stored.get("info", {}).get("decisions", {})
    wanted = confidence_preset(preset)
    same = trained_on.get("fingerprint") == decisions.fingerprint() and same_run_setting(
        stored.get("config"), json.loads(json.dumps(to_dict(wanted)))
    )
    weights = (folder / CHECKPOINT_DIR / WEIGHTS_FILE).exists()
    if same and weights and stored.get("step") in (None, stored.get("train_steps")):
        return
    if same and weights:
        log(f"[{name}] resuming the confidence model in {folder}")
    else:  # other settings, or a meta without weights: start afresh
        if is_writer() and folder.exists():
            shutil.rmtree(folder)
        sync(f"removing {folder}")
        log(f"[{name}] training the confidence model in {folder}")
    train_confidence(decisions, wanted, folder, device, progress)


def ensure_decisions(
    name: str, path: Path, task: str, fits: Callable[[DecisionSet], bool], collect: Callable[[], DecisionSet],
    what: str,
) -> DecisionSet:  # fmt: skip
    """The historical decisions stored at ``path`` if ``fits(them)`` (same count, samples and Diffuser), else
    ``collect()``-ed anew (``what`` names them in the log) and stored (by rank 0)."""
    if path.exists():
        decisions = DecisionSet.load(path, task=task)
        if fits(decisions):
            return decisions
        log(f"[{name}] {path} was collected with other settings or another Diffuser; collecting anew")
    log(f"[{name}] collecting {what}")
    decisions = collect()
    if is_writer():
        decisions.save(path)
    return decisions
