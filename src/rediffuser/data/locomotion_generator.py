"""D4RL-style locomotion datasets rolled out from a behaviour actor (how D4RL made its ``*-v2`` files).

A policy's dataset: episodes of at most 1000 steps with SAMPLED (not mean) actions from the tanh-Gaussian actor,
``terminals`` true on a fall, ``timeouts`` true at the 1000-step cap, a trailing partial episode with neither
flag (loaders drop it), and D4RL's keys: ``observations``, ``actions``, ``next_observations``, ``rewards``,
``terminals``, ``timeouts``, ``infos/qpos``, ``infos/qvel``, ``infos/action_log_probs``; the attributes record the
environment, the actor's metadata, the seed and the generator version.

Episodes run in lockstep over ``n_envs`` environments (one batched actor call per step) and are written in the
order they finish; everything is seeded from one ``SeedSequence``, so a seed gives the same file on every x86 CPU
when the rollout runs under :func:`with_rollout_numerics` (the actor's float32 products on one fixed set of
OpenBLAS kernels, with one thread).
"""

from __future__ import annotations

import itertools
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from tqdm.auto import tqdm

import rediffuser
from rediffuser._fresh_interpreter import call_in_fresh_interpreter
from rediffuser.behaviour.actor import TanhGaussianActor
from rediffuser.data.hdf5 import OfflineDataset
from rediffuser.envs.locomotion import MAX_EPISODE_STEPS, locomotion_spec, make_locomotion_env, normalized_score
from rediffuser.errors import ConfigError
from rediffuser.hardware import cpu_flags, numpy_blas_core, numpy_blas_threads_set

GENERATOR_NAME = "rediffuser.locomotion_rollout"
GENERATOR_VERSION = "1"
ROLLOUT_BLAS_CORE = "Haswell"
"""The OpenBLAS kernels every shipped locomotion dataset was rolled out with (AVX2 + FMA). Under other kernels
(AVX-512's ``SkylakeX``, say) the actor's float32 matrix products round differently in the last bit, the chaotic
dynamics turn that into other episodes, and the file gets another fingerprint, which the shipped models refuse."""
ROLLOUT_BLAS_THREADS = 1
"""The OpenBLAS threads every shipped locomotion dataset was rolled out with: OpenBLAS's one-thread path rounds
the actor's products differently from its threaded one (2, 3, 4 and 8 threads agree with each other, not with 1),
and the shipped models' hopper-medium-v2 (fingerprint ad45cc06f3951130) is the one-thread file (measured)."""

Result = TypeVar("Result")
COMPLETE_ATTR = "complete"


@dataclass
class Episode:
    """One finished (or, for the last, cut) episode's arrays."""

    observations: list[np.ndarray]
    actions: list[np.ndarray]
    log_probs: list[float]
    rewards: list[float]
    next_observations: list[np.ndarray]
    qpos: list[np.ndarray]
    qvel: list[np.ndarray]
    terminal: bool = False
    timeout: bool = False

    def __len__(self) -> int:
        return len(self.rewards)


def with_rollout_numerics(function: Callable[..., Result], *args: Any, **kwargs: Any) -> Result:
    """``function(*args, **kwargs)`` with NumPy's OpenBLAS on :data:`ROLLOUT_BLAS_CORE`'s kernels and
    :data:`ROLLOUT_BLAS_THREADS` thread, so that a rollout gives the same file on every x86 CPU, pinned or not: in
    this process when those kernels are already in use (the thread count is set for the call and restored),
    otherwise in a fresh interpreter started with ``OPENBLAS_CORETYPE`` set (OpenBLAS picks its kernels once, at
    load time); ``function`` must then be a module-level function.
    Where they cannot run (no AVX2 / FMA, or NumPy on another BLAS) it runs here and says that the file will
    differ from the shipped models' data."""
    core = numpy_blas_core()
    if core != ROLLOUT_BLAS_CORE and core is not None and {"avx2", "fma"} <= cpu_flags():
        env = {"OPENBLAS_CORETYPE": ROLLOUT_BLAS_CORE, "OPENBLAS_NUM_THREADS": str(ROLLOUT_BLAS_THREADS)}
        return call_in_fresh_interpreter(function, args, kwargs, env=env)
    if core != ROLLOUT_BLAS_CORE:  # the kernels cannot be had here
        print(
            f"note: NumPy's BLAS here ({core or 'not OpenBLAS'}) cannot use the {ROLLOUT_BLAS_CORE} kernels the "
            "shipped locomotion datasets were rolled out with; this file will differ from theirs (another "
            "fingerprint), so the shipped locomotion models will not pair with it",
            file=sys.stderr,
        )
    with numpy_blas_threads_set(ROLLOUT_BLAS_THREADS):
        return function(*args, **kwargs)


def _new_episode() -> Episode:
    return Episode([], [], [], [], [], [], [])


def tanh_gaussian_log_prob(actor: TanhGaussianActor, observations: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """log pi(a | s) of the sampled actions a = tanh(mu + std * noise), with the tanh change of variables."""
    mean, std = actor.distribution(observations)
    pre = mean + std * noise
    gaussian = -0.5 * noise**2 - np.log(std) - 0.5 * np.log(2 * np.pi)
    squash = 2.0 * (np.log(2.0) - pre - np.logaddexp(0.0, -2.0 * pre))  # log(1 - tanh(pre)^2), stable
    return (gaussian - squash).sum(axis=-1)


def rollout_episodes(
    actor: TanhGaussianActor, env_name: str, size: int, seed: int, n_envs: int = 16, progress: bool = True
) -> list[Episode]:
    """Roll out episodes until ``size`` transitions are collected; the last returned episode is cut to fit."""
    spec = locomotion_spec(env_name)
    if actor.observation_dim != spec.observation_dim or actor.action_dim != spec.action_dim:
        raise ConfigError(
            f"the actor maps {actor.observation_dim} observations to {actor.action_dim} actions, but {spec.env_id} "
            f"has {spec.observation_dim} and {spec.action_dim}; use an actor trained on {spec.name}"
        )
    if size < 1 or n_envs < 1:
        raise ConfigError(f"size and n_envs must be positive, got {size} and {n_envs}")
    sequence = np.random.SeedSequence(seed)
    action_rng = np.random.default_rng(sequence.spawn(1)[0])
    env_seeds = sequence.generate_state(n_envs).tolist()
    envs = [make_locomotion_env(spec.name, disable_env_checker=True) for _ in range(n_envs)]
    observations = np.stack([env.reset(seed=int(s))[0] for env, s in zip(envs, env_seeds, strict=True)])
    running = [_new_episode() for _ in envs]
    finished: list[Episode] = []
    collected = 0
    bar = tqdm(total=size, unit="step", unit_scale=True, disable=not progress, desc=spec.name, leave=False)
    while collected < size:
        noise = action_rng.standard_normal((n_envs, spec.action_dim), dtype=np.float32)
        mean, std = actor.distribution(observations)
        actions = np.tanh(mean + std * noise)
        log_probs = tanh_gaussian_log_prob(actor, observations, noise)
        for k, env in enumerate(envs):
            data = env.unwrapped.data
            episode = running[k]
            episode.qpos.append(data.qpos.copy())
            episode.qvel.append(data.qvel.copy())
            next_observation, reward, terminated, truncated, _ = env.step(actions[k])
            episode.observations.append(observations[k].copy())
            episode.actions.append(actions[k])
            episode.log_probs.append(float(log_probs[k]))
            episode.rewards.append(float(reward))
            episode.next_observations.append(next_observation)
            observations[k] = next_observation
            if terminated or truncated:
                episode.terminal, episode.timeout = bool(terminated), bool(truncated and not terminated)
                finished.append(episode)
                collected += len(episode)
                bar.update(len(episode))
                running[k] = _new_episode()
                observations[k] = env.reset()[0]
                if collected >= size:
                    break
    bar.close()
    excess = collected - size
    if excess:  # cut the last episode: it becomes D4RL's trailing partial episode, with neither flag
        last = finished[-1]
        keep = len(last) - excess
        finished[-1] = Episode(*(values[:keep] for values in (
            last.observations, last.actions, last.log_probs, last.rewards, last.next_observations, last.qpos,
            last.qvel)))  # fmt: skip
    return finished


def episodes_to_dataset(episodes: list[Episode], attrs: dict) -> OfflineDataset:
    """Concatenate episodes into D4RL's layout (float32 arrays, bool flags, float64 qpos / qvel)."""

    def stack(name: str, dtype: type) -> np.ndarray:
        return np.concatenate([np.asarray(getattr(e, name), dtype=dtype) for e in episodes if len(e)])

    lengths = [len(e) for e in episodes if len(e)]
    terminals = np.zeros(sum(lengths), dtype=bool)
    timeouts = np.zeros(sum(lengths), dtype=bool)
    ends = np.cumsum(lengths) - 1
    for end, episode in zip(ends, [e for e in episodes if len(e)], strict=True):
        terminals[end], timeouts[end] = episode.terminal, episode.timeout
    return OfflineDataset(
        observations=stack("observations", np.float32),
        actions=stack("actions", np.float32),
        rewards=stack("rewards", np.float32),
        terminals=terminals,
        timeouts=timeouts,
        next_observations=stack("next_observations", np.float32),
        infos={
            "qpos": stack("qpos", np.float64),
            "qvel": stack("qvel", np.float64),
            "action_log_probs": stack("log_probs", np.float32),
        },
        attrs=attrs,
    )


def generate_policy_dataset(
    actor: TanhGaussianActor, env_name: str, dataset_name: str, size: int, seed: int = 0, progress: bool = True
) -> tuple[OfflineDataset, dict]:
    """The dataset of one behaviour level (medium or expert) and its statistics (returns, normalized, time)."""
    began = time.perf_counter()
    episodes = rollout_episodes(actor, env_name, size, seed, progress=progress)
    spec = locomotion_spec(env_name)
    complete = [e for e in episodes if e.terminal or e.timeout]
    returns = np.array([sum(e.rewards) for e in complete])
    stats = {
        "episodes": len(complete),
        "return_mean": float(returns.mean()) if len(returns) else float("nan"),
        "return_std": float(returns.std()) if len(returns) else float("nan"),
        "normalized_mean": float(normalized_score(spec.name, returns.mean())) if len(returns) else float("nan"),
        "seconds": round(time.perf_counter() - began, 1),
    }
    attrs = {
        "env_name": dataset_name,
        "env_id": spec.env_id,
        "size": size,
        "seed": int(seed),
        "generator": GENERATOR_NAME,
        "generator_version": GENERATOR_VERSION,
        "rediffuser_version": rediffuser.__version__,
        "policy": json.dumps(actor.metadata, sort_keys=True),
        "max_episode_steps": MAX_EPISODE_STEPS,
        "rollout_blas_core": numpy_blas_core() or "unknown",
        COMPLETE_ATTR: True,
    }
    return episodes_to_dataset(episodes, attrs), stats


def concatenate_medium_expert(medium: OfflineDataset, expert: OfflineDataset, name: str, cap: int) -> OfflineDataset:
    """D4RL's medium-expert: medium cut at its last episode end, then expert, capped at ``cap`` transitions."""
    ends = np.flatnonzero(medium.terminals | medium.timeouts)
    if not len(ends):
        raise ConfigError("the medium dataset has no complete episode to keep")
    cut = int(ends[-1]) + 1

    def join(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return np.concatenate([a[:cut], b])[:cap]

    attrs = {**expert.attrs, "env_name": name, "size": min(cut + len(expert), cap), "medium_rows": cut}
    return OfflineDataset(
        observations=join(medium.observations, expert.observations),
        actions=join(medium.actions, expert.actions),
        rewards=join(medium.rewards, expert.rewards),
        terminals=join(medium.terminals, expert.terminals),
        timeouts=join(medium.timeouts, expert.timeouts),
        next_observations=join(medium.next_observations, expert.next_observations),  # type: ignore[arg-type]
        infos={key: join(medium.infos[key], expert.infos[key]) for key in medium.infos},
        attrs=attrs,
    )


def generate_replay_dataset(
    snapshots: list[TanhGaussianActor], env_name: str, dataset_name: str, random_steps: int, until_step: int,
    seed: int = 0, progress: bool = True,
) -> tuple[OfflineDataset, dict]:  # fmt: skip
    """An approximation of the behaviour run's replay buffer up to the medium snapshot (D4RL's medium-replay).

    One environment stream, as the learner saw it: ``random_steps`` uniformly random actions (SAC's warm-up),
    then each snapshot (sorted by its ``step`` metadata) acts, with sampled actions, for the steps from its own
    step to the next snapshot's (the last one up to ``until_step``, the medium snapshot's step); episodes run on
    across the switches. The learner's buffer itself is hundreds of
    MB; its actors every 10k steps are a few hundred KB each, and rolling them out takes minutes.
    """
    spec = locomotion_spec(env_name)
    ordered = sorted(snapshots, key=lambda actor: int(actor.metadata.get("step", 0)))
    steps = [int(actor.metadata.get("step", 0)) for actor in ordered]
    bounds = [*steps, until_step]
    if not ordered or steps[0] != random_steps or any(b <= a for a, b in itertools.pairwise(bounds)):
        raise ConfigError(
            f"replay snapshots must start at the warm-up's end (step {random_steps}) and increase to {until_step}; "
            f"got {steps[:6]}"
        )
    schedule = [(None, random_steps)] + [
        (actor, b - a) for actor, (a, b) in zip(ordered, itertools.pairwise(bounds), strict=True)
    ]
    sequence = np.random.SeedSequence(seed)
    action_rng = np.random.default_rng(sequence.spawn(1)[0])
    env = make_locomotion_env(spec.name, disable_env_checker=True)
    observation = env.reset(seed=int(sequence.generate_state(1)[0]))[0]
    episodes, episode = [], _new_episode()
    total = sum(length for _, length in schedule)
    bar = tqdm(total=total, unit="step", unit_scale=True, disable=not progress, desc=dataset_name, leave=False)
    began = time.perf_counter()
    for actor, length in schedule:
        for _ in range(length):
            if actor is None:
                action = action_rng.uniform(-1.0, 1.0, spec.action_dim).astype(np.float32)
                log_prob = float(-spec.action_dim * np.log(2.0))
            else:
                noise = action_rng.standard_normal((1, spec.action_dim), dtype=np.float32)
                mean, std = actor.distribution(observation[None])
                action = np.tanh(mean + std * noise)[0]
                log_prob = float(tanh_gaussian_log_prob(actor, observation[None], noise)[0])
            data = env.unwrapped.data
            episode.qpos.append(data.qpos.copy())
            episode.qvel.append(data.qvel.copy())
            next_observation, reward, terminated, truncated, _ = env.step(action)
            episode.observations.append(observation.copy())
            episode.actions.append(action)
            episode.log_probs.append(log_prob)
            episode.rewards.append(float(reward))
            episode.next_observations.append(next_observation)
            observation = next_observation
            if terminated or truncated:
                episode.terminal, episode.timeout = bool(terminated), bool(truncated and not terminated)
                episodes.append(episode)
                episode = _new_episode()
                observation = env.reset()[0]
        bar.update(length)
    bar.close()
    episodes.append(episode)  # the trailing partial episode, with neither flag
    returns = np.array([sum(e.rewards) for e in episodes[:-1]])
    stats = {
        "episodes": len(episodes) - 1,
        "return_mean": float(returns.mean()) if len(returns) else float("nan"),
        "normalized_mean": float(normalized_score(spec.name, returns.mean())) if len(returns) else float("nan"),
        "seconds": round(time.perf_counter() - began, 1),
    }
    attrs = {
        "env_name": dataset_name, "env_id": spec.env_id, "size": total, "seed": int(seed),
        "generator": GENERATOR_NAME + ".replay", "generator_version": GENERATOR_VERSION,
        "rediffuser_version": rediffuser.__version__, "snapshot_steps": json.dumps(steps),
        "random_steps": random_steps, "max_episode_steps": MAX_EPISODE_STEPS,
        "rollout_blas_core": numpy_blas_core() or "unknown", COMPLETE_ATTR: True,
    }  # fmt: skip
    return episodes_to_dataset(episodes, attrs), stats
