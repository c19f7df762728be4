"""Build a planner from checkpoints for a given environment (with the checks that they belong together)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from rediffuser.data.normalizers import normalizer_from_dict
from rediffuser.diffusion.gaussian import Guide
from rediffuser.errors import ConfigError
from rediffuser.hardware import compile_module
from rediffuser.planning.base import Planner
from rediffuser.planning.diffuser import DiffuserPlanner
from rediffuser.planning.options import PlannerOptions
from rediffuser.planning.policy import PolicyPlanner
from rediffuser.planning.rediffuser import load_rediffuser_planner
from rediffuser.tasks import Task, get_task, task_of_env
from rediffuser.training.checkpoint import require_compatible
from rediffuser.training.runs import load_diffusion_model, load_value_model

PLANNERS = ("diffuser", "rediffuser", "bc")


def _require_task(meta: dict[str, Any], task: Task, env_name: str, checkpoint: str | Path) -> None:
    dataset = meta["dataset"]
    task.require_dims(dataset["observation_dim"], dataset["action_dim"], f"the checkpoint {checkpoint}")
    if meta.get("task") != task.name:
        raise ConfigError(
            f"the checkpoint {checkpoint} was trained for '{meta.get('task')}', not for {env_name} ({task.name}); "
            "pass a checkpoint trained on this task's dataset"
        )


def value_guide(
    value: str | Path, diffuser_meta: dict[str, Any], options: PlannerOptions, device: torch.device
) -> Guide:
    """The value guide of a value checkpoint, refused when it was trained on other data than the Diffuser; unset
    guidance settings take the Diffuser's dataset's published ones."""
    model, meta = load_value_model(value, device)
    require_compatible(diffuser_meta, meta)
    settings = options.resolved(get_task(diffuser_meta["task"]), diffuser_meta["dataset"]["name"]).guide
    return Guide(
        value=model,
        scale=settings.scale,
        n_guide_steps=settings.n_guide_steps,
        t_stopgrad=settings.t_stopgrad,
        scale_by_variance=not settings.scale_grad_by_std,
    )


def build_planner(
    planner: str,
    checkpoint: str | Path,
    env_name: str,
    device: torch.device,
    options: PlannerOptions | None = None,
) -> Planner:
    """The named planner over the checkpoint's model; refuses a checkpoint trained for another task.

    ``diffuser`` samples ``options.candidates`` plans per decision (value-guided and ranked by value with
    ``options.value``); ``rediffuser`` wraps it with the confidence model ``options.confidence``; ``bc`` is a
    behaviour-cloning checkpoint acting directly.
    """
    if planner not in PLANNERS:
        raise ConfigError(f"unknown planner '{planner}'; choose one of {', '.join(PLANNERS)}")
    options = options or PlannerOptions()
    if planner != "diffuser" and options.elite > 1:
        raise ConfigError(
            f"--elite applies to the diffuser planner: the {planner} planner executes one candidate's action; "
            "drop --elite or use --planner diffuser"
        )
    if planner != "rediffuser" and options.expected_action:
        raise ConfigError(
            f"--expected-action averages over the confidence's choice, which the {planner} planner does not make; "
            "use --planner rediffuser, or --elite K with --planner diffuser"
        )
    task = task_of_env(env_name)
    if planner == "bc":
        from rediffuser.baselines.bc import load_bc_policy

        policy, meta = load_bc_policy(checkpoint, device)
        _require_task(meta, task, env_name, checkpoint)
        return PolicyPlanner(policy.act, {"dataset": meta["dataset"]["name"], "step": meta.get("step")})
    diffusion, meta = load_diffusion_model(checkpoint, device)
    _require_task(meta, task, env_name, checkpoint)
    options = options.resolved(task, meta["dataset"]["name"], confidence_planner=planner == "rediffuser")
    guide = None if options.value is None else value_guide(options.value, meta, options, device)
    diffuser = DiffuserPlanner(
        diffusion,
        normalizer_from_dict(meta["normalizer"]),
        n_candidates=options.candidates,
        sampler=options.sampler,  # type: ignore[arg-type]
        steps=options.steps,
        guide=guide,
        precision=task.precision(options.precision, device, use="planning"),
        conv=options.conv,  # ``auto`` measured here, on the eager model
        elite=options.elite,
    )
    if options.compile:  # the batch shrinks as episodes end: static first, then one dynamic-batch graph
        compile_module(diffusion.model, dynamic=None)
        if guide is not None:
            compile_module(guide.value.model, dynamic=None)  # type: ignore[union-attr]
    if planner == "diffuser":
        return diffuser
    if options.confidence is None:
        raise ConfigError("the rediffuser planner needs a confidence model: pass --confidence DIR")
    return load_rediffuser_planner(diffuser, options.confidence, task.name, options)
