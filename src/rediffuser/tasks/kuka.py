"""KUKA block stacking: the task's facts (sizes, horizons, confidence layout, published scores).

A 39-number state (7 joint angles; per block position, quaternion and attached flag), plans of 128 states
conditioned only on the current state, three plan-and-execute stages per episode; the confidence reads plans in
plan order padded with their last state, over horizons 96, 104, ..., 128 (Sec. 4.4). The scene is
:mod:`rediffuser.envs.kuka` (pybullet), the demonstrations :mod:`rediffuser.data.kuka_generator`.
"""

from __future__ import annotations

from dataclasses import replace

from rediffuser.config import DataConfig, DiffuserConfig, DiffusionConfig, ModelConfig, TrainConfig
from rediffuser.tasks.base import ConfidenceSpec, ControlScheme, Task, register_task
from rediffuser.tasks.maze2d import tiny_train


def kuka_preset(task: Task, preset: str) -> DiffuserConfig:
    """``paper``: width 128 (1, 2, 4, 8), horizon 128, 1000 diffusion steps, L1 loss on the noise, batch 32, lr
    2e-5, 700k steps, every window of a demonstration (the reference's); ``quick``: width 64 with three levels
    (1, 2, 4), about 4M parameters (a step of batch 32 about 0.2 s on one AMD EPYC core), 100 diffusion steps,
    lr 2e-4, ``x_0`` prediction under an **L2** loss, windows that start within the first 8 rows of a
    demonstration (``max_start``), the conditioned states embedded beside the step (``condition_embedding``), 24k
    steps. Why each choice (score against steps in ``results/kuka/README.md``):

    * L2, not L1: the samplers need the posterior mean ``E[x_0 | x_t]``, which an L2 loss on ``x_0`` learns; an L1
      loss learns the median instead, and at a reset state each block's median is "it does not move": on generator
      version 3 the L1 model scored 0.0 at 6k, 12k and 18k steps with every planned attach flag below 0.02, the L2
      model 6.1 / 5.6 / 8.3 with a flag on in most plans.
    * windows from home (``max_start=8``): every plan at test time starts at home, as a demonstration does, but only
      2 of a demonstration's 73 windows do; with every start the L2 model's plans jump at row 1 from home to a
      carrying pose and attach a block 1.2-1.5 m away (``results/kuka/probes/*-first-rows.txt``); with the first 9
      starts the plans move continuously, attach at rows 18-42 as the demonstrations do, and score 12.8 at 6k.
    * the conditions embedded (``condition_embedding``, not in Diffuser): with row 0 only inpainted, the model
      ignored it (its x_0 estimate of the blocks at the top step as far from the truth with another window's row 0
      as with its own: 0.517 / 0.518 after 18k steps), so the arm went to places unrelated to the blocks; embedded,
      0.062 / 0.375 at 18k, the arm ends 0.26 m from the block at the attach (median; 0.76 m without), and the
      score rises with training (10.6 / 14.4 / 15.6 / 18.9 at 3k / 6k / 12k / 18k, against 11.7 at 18k without).
    * ``x_0`` rather than noise: the U-Net's last layer maps ``width`` features to the 39 state numbers at each
      step, so a network narrower than 39 cannot predict 39 independent noise values (width 16: the L1 loss on the
      noise fell only from 0.82 to 0.75 in 1,800 steps), and width 16 also stalls on ``x_0`` (16 directions hold
      81% of the normalized states' variance, 24: 97%; ``results/kuka/probes/width16-x0-metrics.jsonl``); the
      fourth level is dropped to pay for the width.
    * width 64, not 32: with the embedding, width 64 scores 33.9 at 12k and 39.4 at 18k, above width 32's best
      (31.7 at 36k; 25.6 at 24k), at 2.5x its time per step (0.2 s against 0.08 s on one AMD EPYC core).

    ``tiny``: tests (with the quick preset's condition embedding). States only (no actions), per-dimension min-max
    normalisation, windows inside a demonstration (of at most 300 steps), conditioned on their first, last or both
    states in training."""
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
            ModelConfig(dim=64, dim_mults=(1, 2, 4), condition_embedding=True),
            DiffusionConfig(128, 100, predict_epsilon=False, clip_denoised=True, action_weight=1.0, loss="l2"),
            replace(data, max_start=8),
            TrainConfig(steps=24_000, gradient_accumulation=1, save_every=2_000),
        )
    return DiffuserConfig(
        ModelConfig(dim=16, dim_mults=(1, 2), condition_embedding=True),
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
