"""KUKA block stacking: the task's facts (sizes, horizons, confidence layout, published scores).

A 39-number state (7 joint angles; per block position, quaternion and attached flag), plans of 128 states
conditioned only on the current state, three plan-and-execute stages per episode; the confidence reads plans in
plan order padded with their last state, over horizons 96, 104, ..., 128 (Sec. 4.4). The scene is
:mod:`rediffuser.envs.kuka` (pybullet), the demonstrations :mod:`rediffuser.data.kuka_generator`.
"""

from __future__ import annotations

from rediffuser.config import DataConfig, DiffuserConfig, DiffusionConfig, ModelConfig, TrainConfig
from rediffuser.tasks.base import ConfidenceSpec, ControlScheme, Task, register_task
from rediffuser.tasks.maze2d import tiny_train


def kuka_preset(task: Task, preset: str) -> DiffuserConfig:
    """``paper``: width 128 (1, 2, 4, 8), horizon 128, 1000 diffusion steps, L1 loss on the noise, batch 32, lr
    2e-5, 700k steps; ``quick``: width 32 with three levels (1, 2, 4), about 1M parameters (a step of batch 32
    about 0.2 s on one AMD EPYC core), 100 diffusion steps, 24k steps at lr 2e-4 (the score against steps on the
    demonstrations of generator version 1, whose operations mostly did not fit a plan,
    ``results/kuka/curve/curve.json``: 1.1 at 12k, 9.4 / 12.2 / 7.2 / 10.0 at 18k / 24k / 30k / 36k, a plateau
    from 18k on within its standard errors of 2-2.5, 24k the best measured; ``results/kuka/README.md`` has the
    later versions), predicting ``x_0`` instead of
    the noise. Why: the U-Net's last layer maps ``width`` features to the 39 state numbers at each step, so a
    network narrower than 39 cannot predict 39 independent noise values (width 16: the L1 loss on the noise fell
    only from 0.82 to 0.75 in 1,800 steps), and 16 directions hold only 81% of the normalized states' variance
    (24: 97%), so width 16 also stalls on ``x_0`` (L1 0.264 from step 1,000 to 7,400,
    ``results/kuka/probes/width16-x0-metrics.jsonl``); the fourth level is dropped to pay for the width;
    ``tiny``: tests. States
    only (no actions), per-dimension min-max normalisation, every window inside a demonstration (of at most 300
    steps), conditioned on its first, last or both states in training."""
    data = DataConfig(normalizer="limits", windows="ends", max_path_length=300)
    if preset == "paper":
        return DiffuserConfig(
            ModelConfig(dim=128, dim_mults=(1, 2, 4, 8)),
            DiffusionConfig(128, 1000, predict_epsilon=True, clip_denoised=True, action_weight=1.0, loss="l1"),
            data,
            TrainConfig(steps=700_000, learning_rate=2e-5, gradient_accumulation=1),
        )
    if preset == "quick":
        return DiffuserConfig(
            ModelConfig(dim=32, dim_mults=(1, 2, 4)),
            DiffusionConfig(128, 100, predict_epsilon=False, clip_denoised=True, action_weight=1.0, loss="l1"),
            data,
            TrainConfig(steps=24_000, gradient_accumulation=1, save_every=2_000),
        )
    return DiffuserConfig(
        ModelConfig(dim=16, dim_mults=(1, 2)),
        DiffusionConfig(16, 8, predict_epsilon=True, clip_denoised=True, action_weight=1.0, loss="l1"),
        data,
        tiny_train(),
    )


KUKA = register_task(
    Task(
        name="kuka",
        family="kuka",
        observation_dim=39,
        action_dim=0,
        env_ids=("kuka-stacking-v0",),
        env_pattern=r"(rediffuser/)?kuka(-stacking)?(-v0)?",
        datasets=("kuka-stacking",),
        dataset_pattern=r"kuka",
        conditioning="first_state",
        control=ControlScheme("stages", stages=3),
        confidence=ConfidenceSpec(
            architecture="kuka",
            output_dim=510,
            layout="last_state",
            horizon_gap=8,
            min_horizon=96,
            collector="chained",
            paper_decisions=49_152,
            p=0.8,
            beta=20.0,
            selection="reference-softmax",
            samples_per_horizon=8,
            samples_per_condition=1,
            chain_zero=(14, 22, 30, 38),  # the attached flags read 0 in the state handed to the next plan
        ),
        episodes="rediffuser.envs.kuka:kuka_episodes",
        presets="rediffuser.tasks.kuka:kuka_preset",
        published={"stacking": {"diffuser": 60.5, "rediffuser": 67.0}},
    )
)
