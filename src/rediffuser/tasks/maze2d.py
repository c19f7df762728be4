"""The Maze2D tasks (umaze, medium, large): point-mass goal reaching, planned once and followed.

Facts from the Diffuser and ReDiffuser papers: horizon 128 / 256 / 384 with 64 / 256 / 256 diffusion steps,
limits normalizer, goal-conditioned windows (first and last state inpainted), the open-loop waypoint controller,
the RND boxes and decision counts of the reference, p = 0.2 / 0.4 / 0.6 and beta = 20 (Sec. 4.2, Table 5).
"""

from __future__ import annotations

from rediffuser.config import DataConfig, DiffuserConfig, DiffusionConfig, ModelConfig, TrainConfig
from rediffuser.tasks.base import ConfidenceSpec, ControlScheme, Task, register_task

MAZES = ("umaze", "medium", "large")
# Published settings per maze: (horizon, diffusion steps).
PAPER_SETTINGS = {"umaze": (128, 64), "medium": (256, 256), "large": (384, 256)}
# Quick-preset training steps per maze: a step costs about 2x (medium) and 3x (large) an umaze step. Medium from
# its curve (results/maze2d/curve/medium/curve.json, DDIM 16, 1 x 100): 34.4 at 20k, 101.4 at 30k, 108.1 at 40k.
QUICK_STEPS = {"umaze": 25_000, "medium": 40_000, "large": 15_000}
# Boxes (x range, y range) that random starts and targets of historical decisions are drawn from (reference).
BOXES = {"umaze": ((0.5, 3.5), (0.5, 3.5)), "medium": ((0.5, 6.5), (0.5, 6.5)), "large": ((0.5, 7.5), (0.5, 10.5))}
OUTPUT_DIMS = {"umaze": 240, "medium": 336, "large": 384}
PAPER_DECISIONS = {"umaze": 262_144, "medium": 524_288, "large": 1_048_576}
PAPER_P = {"umaze": 0.2, "medium": 0.4, "large": 0.6}
# bf16 checks that passed (Task.bf16_checks): the committed fp32 / bf16 comparison of each use. Planning on umaze:
# the shipped models, DDPM, DPM-Solver++(2M) 4 and ReDiffuser, 3 x 300 paired episodes, all within 0.2 points;
# training on umaze: the quick preset's first 2,000 steps, logged losses within 0.05% of fp32's.
BF16_CHECKS = {
    "umaze": {
        "planning": "benchmarks/results/bf16_quality_umaze.json",
        "training": "benchmarks/results/bf16_training.json",
    }
}
# (ref_min, ref_max) of D4RL's normalised score, raw return = sum of rewards over a full episode.
REF_SCORES: dict[str, tuple[float, float]] = {
    "maze2d-umaze-v1": (23.85, 161.86),
    "maze2d-medium-v1": (13.13, 277.39),
    "maze2d-large-v1": (6.7, 273.99),
    "maze2d-umaze-dense-v1": (68.537689, 193.66285642381482),
    "maze2d-medium-dense-v1": (44.264742, 297.4552547777125),
    "maze2d-large-dense-v1": (30.569041, 303.4857382709002),
}
# The paper's Table 1 (normalized x100): single-task and multi-task, Diffuser and ReDiffuser.
PUBLISHED = {
    "umaze": {"diffuser": 121.8, "rediffuser": 145.3, "diffuser_multi": 129.2, "rediffuser_multi": 154.8},
    "medium": {"diffuser": 130.7, "rediffuser": 140.3, "diffuser_multi": 128.7, "rediffuser_multi": 149.4},
    "large": {"diffuser": 130.0, "rediffuser": 159.6, "diffuser_multi": 142.3, "rediffuser_multi": 176.1},
}


def maze2d_preset(task: Task, preset: str) -> DiffuserConfig:
    """``paper``: width 32, 2M steps of batch 2 x 32. ``quick``: the paper's horizon, steps, windows and
    normalizer with a width-16 U-Net (0.92M instead of 3.68M parameters, about 2.5x faster per step), batch 32,
    no accumulation, 25k / 40k / 15k steps (umaze about 40 minutes on 2 CPU cores; medium about 2 hours, 1.5 on
    one core with AMX in bf16; large about 1.5 hours; medium's and large's step counts come from their curves,
    ``results/maze2d/curve/``). ``tiny``: tests."""
    maze = task.name.removeprefix("maze2d-")
    data = DataConfig(normalizer="limits", windows="goal", max_path_length=40_000, maze2d_resegment=True)
    horizon, steps = PAPER_SETTINGS[maze]
    if preset == "paper":
        return DiffuserConfig(
            model=ModelConfig(dim=32, dim_mults=(1, 4, 8)),
            diffusion=DiffusionConfig(horizon, steps, clip_denoised=True, action_weight=1.0),
            data=data,
            train=TrainConfig(steps=2_000_000),
        )
    if preset == "quick":
        return DiffuserConfig(
            model=ModelConfig(dim=16, dim_mults=(1, 4, 8)),
            diffusion=DiffusionConfig(horizon, steps, clip_denoised=True, action_weight=1.0),
            data=data,
            train=TrainConfig(steps=QUICK_STEPS[maze], gradient_accumulation=1, save_every=1_000, log_every=100),
        )
    return DiffuserConfig(
        model=ModelConfig(dim=16, dim_mults=(1, 2)),
        diffusion=DiffusionConfig(16, 8, clip_denoised=True, action_weight=1.0),
        data=data,
        train=tiny_train(),
    )


def tiny_train() -> TrainConfig:
    """Seconds-long training for tests (shared by every task's ``tiny`` preset)."""
    return TrainConfig(
        steps=200, batch_size=16, gradient_accumulation=1, ema_start=50, ema_every=5, save_every=100, log_every=20
    )


def _maze_task(maze: str) -> Task:
    return Task(
        name=f"maze2d-{maze}",
        family="maze2d",
        observation_dim=4,
        action_dim=2,
        env_ids=(f"maze2d-{maze}-v1", f"maze2d-{maze}-dense-v1"),
        env_pattern=rf"(rediffuser/)?maze2d-{maze}(-dense)?(-v1)?",
        datasets=(f"maze2d-{maze}-v1",),
        dataset_pattern=rf"maze2d-{maze}",
        conditioning="goal",
        control=ControlScheme("plan_once"),
        confidence=ConfidenceSpec(
            architecture="maze2d",
            output_dim=OUTPUT_DIMS[maze],
            layout="target_first",
            horizon_gap=32,
            collector="random_boxes",
            paper_decisions=PAPER_DECISIONS[maze],
            box=BOXES[maze],
            p=PAPER_P[maze],
            beta=20.0,
        ),
        episodes="rediffuser.envs.maze2d_control:Maze2DEpisodes",
        presets="rediffuser.tasks.maze2d:maze2d_preset",
        published=PUBLISHED[maze],
        fixed_goal="rediffuser.envs.maze2d:maze_goal",
        bf16_checks=BF16_CHECKS.get(maze, {}),
    )


UMAZE, MEDIUM, LARGE = (register_task(_maze_task(maze)) for maze in MAZES)
