"""The locomotion tasks (hopper, walker2d, halfcheetah): reward maximisation, replanned at every step.

Facts from Diffuser and ReDiffuser: horizon 32 (HalfCheetah 4), 20 diffusion steps, Gaussian normalizer, padded
windows conditioned on the first state, value-guided sampling of 64 candidates, the first action executed; the RND
reads observations in plan order (M = 150 / 250 / 30) and its 4,096 historical decisions are the value-best
samples at environment reset states. Published scores: the ReDiffuser paper's Table 3 (normalized x100).
"""

from __future__ import annotations

from rediffuser.config import DataConfig, DiffuserConfig, DiffusionConfig, ModelConfig, TrainConfig
from rediffuser.tasks.base import ConfidenceSpec, ControlScheme, PlanningDefaults, Task, register_task
from rediffuser.tasks.maze2d import tiny_train

# name: (Gymnasium id, observation size, action size, D4RL random return, D4RL expert return, RND output size)
ENVIRONMENTS = {
    "hopper": ("Hopper-v4", 11, 3, -20.272305, 3234.3, 150),
    "walker2d": ("Walker2d-v4", 17, 6, 1.629008, 4592.3, 250),
    "halfcheetah": ("HalfCheetah-v4", 17, 6, -280.178953, 12135.0, 30),
}
LEVELS = ("medium", "medium-replay", "medium-expert")
# Table 3 of the ReDiffuser paper: (BC, Diffuser, ReDiffuser) per dataset level.
PUBLISHED = {
    "hopper": {
        "medium-expert": (52.5, 102.1, 104.8),
        "medium": (52.9, 92.9, 100.2),
        "medium-replay": (18.1, 93.2, 94.0),
    },
    "walker2d": {
        "medium-expert": (107.5, 104.9, 107.4),
        "medium": (75.3, 80.0, 82.5),
        "medium-replay": (26.0, 80.6, 82.2),
    },
    "halfcheetah": {
        "medium-expert": (55.2, 86.9, 88.3),
        "medium": (42.6, 45.2, 45.2),
        "medium-replay": (36.6, 36.6, 38.6),
    },
}


# Planning settings per dataset: value guidance as the reference's locomotion configs (scale 0.1, t_stopgrad 2;
# halfcheetah 0.001 / 4; hopper-medium-expert 0.0001 / 4; hopper-medium-replay scale 1.0, the ReDiffuser paper's
# note) and value-embedded planning's (top k, scaling) of the ReDiffuser reference.
_GUIDE = {"halfcheetah": {"*": (0.001, 4)}, "hopper": {"medium-expert": (0.0001, 4), "medium-replay": (1.0, 2)}}
_TOP_K_SCALING = {
    "halfcheetah": {"medium-expert": (4, 0.2), "medium": (2, 0.2), "medium-replay": (8, 0.2)},
    "hopper": {"medium-expert": (4, 0.2), "medium": (2, 0.4), "medium-replay": (2, 0.8)},
    "walker2d": {"medium-expert": (8, 0.2), "medium": (4, 0.2), "medium-replay": (4, 0.4)},
}


def planning_defaults(name: str) -> dict[str, PlanningDefaults]:
    """The published planning settings of each dataset level of ``name`` (``"*"``: the expert level and others)."""
    guide = _GUIDE.get(name, {})
    default_guide = guide.get("*", (0.1, 2))
    table = {"*": PlanningDefaults(*default_guide)}
    for level, (top_k, scaling) in _TOP_K_SCALING[name].items():
        table[level] = PlanningDefaults(*guide.get(level, default_guide), top_k=top_k, scaling=scaling)
    return table


QUICK_STEPS, QUICK_BATCH = 40_000, 128  # the quick Diffuser (see locomotion_preset)


def locomotion_preset(task: Task, preset: str) -> DiffuserConfig:
    """``paper``: width 32, 1M steps of batch 2 x 32; ``quick``: width 16, 40k steps of batch 128; ``tiny``: tests.
    HalfCheetah plans 4 steps with a (1, 4, 8) U-Net and linear attention; the others 32 steps with (1, 2, 4, 8).

    The quick size comes from hopper-medium's curve (``results/locomotion/curve/``, from scratch, batch 128, 1 seed x
    10 unguided): 63.7 / 76.1 / 91.1 at 20k / 30k / 40k steps (BC 93.6), about 77 minutes of one Xeon core; the
    earlier 20k steps of batch 32 scored 21.4."""
    data = DataConfig(normalizer="gaussian", windows="padded", max_path_length=1000)
    cheetah = task.name == "halfcheetah"
    mults = (1, 4, 8) if cheetah else (1, 2, 4, 8)
    diffusion = DiffusionConfig(4 if cheetah else 32, 20, action_weight=10.0)
    if preset == "paper":
        return DiffuserConfig(
            ModelConfig(dim=32, dim_mults=mults, attention=cheetah), diffusion, data, TrainConfig(steps=1_000_000)
        )
    if preset == "quick":
        return DiffuserConfig(
            ModelConfig(dim=16, dim_mults=mults, attention=cheetah),
            diffusion,
            data,
            TrainConfig(steps=QUICK_STEPS, batch_size=QUICK_BATCH, gradient_accumulation=1, save_every=2_000),
        )
    return DiffuserConfig(
        ModelConfig(dim=16, dim_mults=(1, 2)), DiffusionConfig(8, 8, action_weight=10.0), data, tiny_train()
    )


def _locomotion_task(name: str) -> Task:
    env_id, observation_dim, action_dim, _, _, output_dim = ENVIRONMENTS[name]
    published = {
        level: dict(zip(("bc", "diffuser", "rediffuser"), scores, strict=True))
        for level, scores in PUBLISHED[name].items()
    }
    return Task(
        name=name,
        family="locomotion",
        observation_dim=observation_dim,
        action_dim=action_dim,
        env_ids=(env_id,),
        env_pattern=rf"{name}([-_].*)?",
        datasets=tuple(f"{name}-{level}-v2" for level in LEVELS),
        dataset_pattern=name,
        conditioning="first_state",
        control=ControlScheme("replan"),
        confidence=ConfidenceSpec(
            architecture=name,
            output_dim=output_dim,
            layout="last_state",
            collector="value_top_k",
            paper_decisions=4096,
            beta=1.0,
            selection="guidance",
            samples_per_horizon=64,
        ),
        planning=planning_defaults(name),
        episodes="rediffuser.envs.locomotion:LocomotionEpisodes",
        presets="rediffuser.tasks.locomotion:locomotion_preset",
        published=published,
    )


HOPPER, WALKER2D, HALFCHEETAH = (register_task(_locomotion_task(name)) for name in ENVIRONMENTS)
