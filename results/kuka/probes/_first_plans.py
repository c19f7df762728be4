"""Shared by the first-plan probes: read ``CHECKPOINT [--episodes N] [--sampler S] [--steps K]`` and plan once from
the reset states of evaluation seed 0's first episodes (generator seed 0)."""

from __future__ import annotations

import argparse

import torch

from rediffuser.envs.kuka import KukaEpisodes
from rediffuser.evaluation.loading import build_planner
from rediffuser.planning.options import PlannerOptions


def first_plans(description: str, episodes: int) -> tuple[argparse.Namespace, KukaEpisodes, list]:
    """The parsed options, the episode batch (its scenes at their reset states) and each episode's first plan."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("checkpoint")
    parser.add_argument("--episodes", type=int, default=episodes)
    parser.add_argument("--sampler", default="ddim")
    parser.add_argument("--steps", type=int, default=10)
    args = parser.parse_args()
    options = PlannerOptions(sampler=args.sampler, steps=None if args.sampler == "ddpm" else args.steps)
    planner = build_planner("diffuser", args.checkpoint, "kuka-stacking-v0", torch.device("cpu"), options)
    batch = KukaEpisodes("kuka", args.episodes, seed=0)
    return args, batch, planner.plan(batch.observations, None, torch.Generator().manual_seed(0))
