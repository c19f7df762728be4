"""Soft Actor-Critic behaviour policies, trained with sbx-rl (the JAX sibling of stable-baselines3).

D4RL collected its locomotion datasets with SAC (2 x 256 ReLU actor and critics, tanh-Gaussian actions). This
module wraps sbx's SAC in a run folder that survives interruptions:

    DIR/config.json            the run's settings (a resumed run must match them)
    DIR/state/                 the learner at the last snapshot: networks, optimizer moments, entropy
                               coefficient, every random generator, the environment's exact physics state
    DIR/replay/chunk-*.npz     the replay buffer, one file per snapshot interval (append-only)
    DIR/snapshots/actor-step*.safetensors   the actor at every snapshot, with its metadata
    DIR/curve.jsonl            the learning curve: evaluation return (sampled actions), normalized score, speed

Training runs in chunks of ``snapshot_every`` environment steps; after each chunk the state is written (to a
temporary folder, then renamed) and the actor is evaluated. Restarting the same command resumes from the last
complete snapshot and reproduces the uninterrupted run bit for bit (same machine and library versions).

A run that must outlive its machine is packed (:func:`pack_run`: config, curve, state and a sparse set of
snapshots, a few MB, small enough to commit); resuming a pack rebuilds the replay buffer by rolling out those
snapshots in order (:func:`rebuild_replay_buffer`, the medium-replay recipe), so the learner continues exactly
but on an approximate buffer; ``replay_rebuilds.json`` records each such resume.

One gradient update per environment step, as D4RL's SAC; ``updates_every`` collects that many steps and then
runs that many updates in one compiled call (same update-to-data ratio, less Python overhead).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import shutil
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from safetensors.numpy import load_file, save_file

from rediffuser._io import atomic_path, write_json_atomic
from rediffuser.behaviour.actor import TanhGaussianActor, save_actor
from rediffuser.config import doc
from rediffuser.envs.locomotion import locomotion_spec, make_locomotion_env, normalized_score, rollout_policy
from rediffuser.errors import CheckpointError, ConfigError

INSTALL_HINT = 'pip install -e ".[behaviour]"'


@dataclass
class BehaviourConfig:
    """A SAC behaviour-policy run (defaults: D4RL's SAC settings with sbx's optimiser defaults)."""

    env: str = doc("hopper", "locomotion environment: hopper, walker2d or halfcheetah (Gymnasium *-v4)")
    steps: int = doc(1_000_000, "environment steps in total")
    seed: int = doc(0, "seed of the networks, the exploration noise and the environment")
    snapshot_every: int = doc(10_000, "save the state, export the actor and evaluate every this many steps")
    eval_episodes: int = doc(10, "evaluation episodes per snapshot, with sampled actions")
    learning_starts: int = doc(10_000, "random-action steps before the first update")
    batch_size: int = doc(256, "transitions per gradient update")
    learning_rate: float = doc(3e-4, "Adam learning rate of actor, critics and entropy coefficient")
    gamma: float = doc(0.99, "discount")
    tau: float = doc(0.005, "target-network averaging rate")
    hidden: int = doc(256, "width of the two hidden layers of actor and critics")
    updates_every: int = doc(8, "collect this many steps, then run this many updates in one compiled call")

    def validate(self) -> None:
        locomotion_spec(self.env)
        for name in ("steps", "snapshot_every", "eval_episodes", "batch_size", "hidden", "updates_every"):
            if getattr(self, name) <= 0:
                raise ConfigError(f"behaviour setting {name} must be positive, got {getattr(self, name)}")
        if self.snapshot_every % self.updates_every:
            raise ConfigError(
                f"snapshot_every ({self.snapshot_every}) must be a multiple of updates_every ({self.updates_every})"
            )
        if not (np.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ConfigError(f"learning_rate must be a positive number, got {self.learning_rate}")
        if self.learning_starts < 0:
            raise ConfigError(f"learning_starts must be >= 0, got {self.learning_starts}")


def _import_sbx() -> Any:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import sbx
    except ImportError:
        raise ConfigError(f"behaviour training needs sbx-rl and JAX; install them with: {INSTALL_HINT}") from None
    return sbx


def library_versions() -> dict[str, str]:
    """Versions of everything that shapes a behaviour run's numbers."""
    from importlib.metadata import PackageNotFoundError, version

    versions = {}
    for package in ("sbx-rl", "stable_baselines3", "jax", "flax", "gymnasium", "mujoco", "numpy"):
        try:
            versions[package] = version(package)
        except PackageNotFoundError:
            versions[package] = "missing"
    return versions


# ------------------------------------------------------------------------------------------ the learner
def build_learner(config: BehaviourConfig) -> Any:
    """A fresh sbx SAC learner on its own training environment, seeded by ``config.seed``."""
    sbx = _import_sbx()
    env = make_locomotion_env(config.env, disable_env_checker=True)  # its checks keep state a resume cannot set
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return sbx.SAC(
            "MlpPolicy",
            env,
            learning_rate=config.learning_rate,
            buffer_size=max(config.steps, 1),
            learning_starts=config.learning_starts,
            batch_size=config.batch_size,
            tau=config.tau,
            gamma=config.gamma,
            train_freq=config.updates_every,
            gradient_steps=config.updates_every,
            policy_kwargs={"net_arch": [config.hidden, config.hidden]},
            seed=config.seed,
            verbose=0,
        )


def export_actor(learner: Any, metadata: dict[str, Any]) -> TanhGaussianActor:
    """The learner's actor as a :class:`TanhGaussianActor` (flax Dense kernels are already (in, out))."""
    params = learner.policy.actor_state.params["params"]
    dense = [params[f"Dense_{i}"] for i in range(len(params))]
    layer = [(np.asarray(p["kernel"], np.float32), np.asarray(p["bias"], np.float32)) for p in dense]
    return TanhGaussianActor(layer[:-2], layer[-2], layer[-1], metadata)


def _learner_trees(learner: Any) -> dict[str, Any]:
    policy = learner.policy
    return {
        "actor": policy.actor_state,
        "critic": policy.qf_state,
        "entropy": learner.ent_coef_state,
        "keys": {"learner": learner.key, "policy": policy.key, "noise": policy.noise_key},
    }


def _env_chain(learner: Any) -> list[Any]:
    """The wrappers of the training environment, outermost (sb3's Monitor) first."""
    chain = [learner.env.envs[0]]
    while hasattr(chain[-1], "env"):
        chain.append(chain[-1].env)
    return chain


def _save_learner(learner: Any, folder: Path) -> None:
    import jax
    import mujoco

    arrays: dict[str, np.ndarray] = {}
    for group, tree in _learner_trees(learner).items():
        for index, leaf in enumerate(jax.tree_util.tree_leaves(tree)):
            arrays[f"{group}.{index:04d}"] = np.asarray(leaf)
    chain = _env_chain(learner)
    monitor, base = chain[0], chain[-1]
    time_limit = next(wrapper for wrapper in chain if hasattr(wrapper, "_elapsed_steps"))
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    physics = np.empty(mujoco.mj_stateSize(base.model, spec), dtype=np.float64)
    mujoco.mj_getState(base.model, base.data, physics, spec)
    arrays["env.physics"] = physics
    arrays["env.last_obs"] = np.asarray(learner._last_obs)
    arrays["env.episode_starts"] = np.asarray(learner._last_episode_starts)
    arrays["env.monitor_rewards"] = np.asarray(monitor.rewards, dtype=np.float64)
    save_file(arrays, str(folder / "learner.safetensors"))
    numpy_state = np.random.get_state()
    counters = {
        "num_timesteps": int(learner.num_timesteps),
        "n_updates": int(learner._n_updates),
        "episode_num": int(learner._episode_num),
        "elapsed_steps": int(time_limit._elapsed_steps),
        "monitor_needs_reset": bool(monitor.needs_reset),
        "numpy_global": [numpy_state[0], numpy_state[1].tolist(), *map(_plain, numpy_state[2:])],
        "action_space": learner.action_space.np_random.bit_generator.state,
        "env_random": base.np_random.bit_generator.state,
    }
    (folder / "learner.json").write_text(json.dumps(counters, default=_plain))


def _plain(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


def _restore_learner(learner: Any, folder: Path) -> None:
    import jax
    import mujoco

    try:
        arrays = load_file(str(folder / "learner.safetensors"))
        counters = json.loads((folder / "learner.json").read_text())
    except (OSError, ValueError) as error:
        raise CheckpointError(f"behaviour state in {folder} is unreadable ({error}); delete it to start over") from None
    policy = learner.policy
    restored = {}
    for group, tree in _learner_trees(learner).items():
        leaves, treedef = jax.tree_util.tree_flatten(tree)
        loaded = [arrays.get(f"{group}.{index:04d}") for index in range(len(leaves))]
        if any(new is None or new.shape != np.shape(old) for new, old in zip(loaded, leaves, strict=True)):
            raise CheckpointError(f"behaviour state in {folder} does not fit this configuration; use a new --out")
        restored[group] = jax.tree_util.tree_unflatten(treedef, [jax.numpy.asarray(new) for new in loaded])
    policy.actor_state, policy.qf_state, learner.ent_coef_state = (
        restored["actor"],
        restored["critic"],
        restored["entropy"],
    )
    learner.key, policy.key, policy.noise_key = (restored["keys"][k] for k in ("learner", "policy", "noise"))
    chain = _env_chain(learner)
    monitor, base = chain[0], chain[-1]
    mujoco.mj_setState(base.model, base.data, arrays["env.physics"], mujoco.mjtState.mjSTATE_INTEGRATION)
    mujoco.mj_forward(base.model, base.data)
    next(wrapper for wrapper in chain if hasattr(wrapper, "_elapsed_steps"))._elapsed_steps = counters["elapsed_steps"]
    for wrapper in chain:  # the order-enforcing wrapper must know the environment was reset before the save
        if hasattr(wrapper, "_has_reset"):
            wrapper._has_reset = True
    monitor.rewards = arrays["env.monitor_rewards"].tolist()
    monitor.needs_reset = counters["monitor_needs_reset"]
    learner._last_obs = arrays["env.last_obs"]
    learner._last_episode_starts = arrays["env.episode_starts"]
    learner.num_timesteps = counters["num_timesteps"]
    learner._n_updates = counters["n_updates"]
    learner._episode_num = counters["episode_num"]
    kind, keys, *rest = counters["numpy_global"]
    np.random.set_state((kind, np.asarray(keys, dtype=np.uint32), *rest))
    learner.action_space.np_random.bit_generator.state = counters["action_space"]
    base.np_random.bit_generator.state = counters["env_random"]


_BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def _save_replay_chunk(learner: Any, folder: Path, start: int, stop: int) -> None:
    buffer = learner.replay_buffer
    path = folder / f"chunk-{stop:08d}.npz"
    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as handle:
        np.savez(handle, **{name: getattr(buffer, name)[start:stop, 0] for name in _BUFFER_FIELDS})


def _restore_replay(learner: Any, folder: Path, stop: int) -> None:
    buffer = learner.replay_buffer
    position = 0
    for path in sorted(folder.glob("chunk-*.npz")):
        end = int(path.stem.split("-")[1])
        if end > stop:
            break
        try:
            with np.load(path) as chunk:
                for name in _BUFFER_FIELDS:
                    getattr(buffer, name)[position:end, 0] = chunk[name]
        except (OSError, ValueError, KeyError) as error:
            raise CheckpointError(f"replay chunk {path} is unreadable ({error}); delete the run folder") from None
        position = end
    if position != stop:
        raise CheckpointError(
            f"replay chunks in {folder} end at step {position}, the state at {stop}; pass --rebuild-replay to refill "
            "the buffer from the run's snapshots (approximate), or use a new --out"
        )
    buffer.pos = stop % buffer.buffer_size
    buffer.full = stop >= buffer.buffer_size


def _first_snapshot_step(config: BehaviourConfig) -> int:
    """The first snapshot at or after the warm-up's end (the warm-up's end itself when it lies on the grid)."""
    return max(config.snapshot_every, -(-config.learning_starts // config.snapshot_every) * config.snapshot_every)


def _replay_snapshots(run: BehaviourRun, stop: int) -> list[TanhGaussianActor]:
    """The run's kept snapshots from the first one after the warm-up up to ``stop``, in step order."""
    from rediffuser.behaviour.actor import load_actor

    first = _first_snapshot_step(run.config)
    paths = sorted((run.out / "snapshots").glob("actor-step*.safetensors"))
    actors = [load_actor(path) for path in paths]
    actors = [a for a in actors if first <= int(a.metadata.get("step", -1)) < stop]
    if not actors or int(actors[0].metadata["step"]) != first:
        raise CheckpointError(
            f"rebuilding the replay buffer needs the snapshot at step {first} (the warm-up's end) in "
            f"{run.out / 'snapshots'}; pack runs with 'rediffuser behaviour pack', which keeps it"
        )
    return actors


ReplayRollout = Callable[..., tuple[Any, dict[str, Any]]]
"""``(snapshots, env, name, random_steps, until_step, seed, progress) -> (dataset, stats)``: rolls snapshots out as
one stream (:func:`rediffuser.data.locomotion_generator.generate_replay_dataset`; passed in, since the data layer
builds on this one)."""


def rebuild_replay_buffer(
    learner: Any, run: BehaviourRun, stop: int, rollout: ReplayRollout, progress: bool = True
) -> dict[str, Any]:
    """Refill the learner's buffer with an approximation of what it held at ``stop``.

    Uniform actions up to the first kept snapshot (the warm-up's end), then each kept snapshot (sampled actions)
    until the next, episodes running across the switches (``rollout``: the medium-replay recipe).
    Writes the replay chunks (later resumes are exact again) and appends the record to ``replay_rebuilds.json``.
    """
    config, buffer = run.config, learner.replay_buffer
    actors = _replay_snapshots(run, stop)
    dataset, stats = rollout(
        actors, config.env, f"{config.env} replay", _first_snapshot_step(config), stop, seed=config.seed + 7919,
        progress=progress,
    )  # fmt: skip
    fields = {
        "observations": dataset.observations,
        "next_observations": dataset.next_observations,
        "actions": dataset.actions,
        "rewards": dataset.rewards,
        "dones": dataset.terminals | dataset.timeouts,
        "timeouts": dataset.timeouts,
    }
    if stop > buffer.buffer_size:
        raise ConfigError(f"the buffer holds {buffer.buffer_size} transitions, fewer than step {stop}; raise --steps")
    for name, values in fields.items():
        target = getattr(buffer, name)
        target[:stop, 0] = values.astype(target.dtype)
    buffer.pos, buffer.full = stop, stop >= buffer.buffer_size
    replay = run.out / "replay"
    for old in replay.glob("chunk-*.npz"):
        old.unlink()
    bounds = [*range(0, stop, config.snapshot_every), stop]
    for start, end in itertools.pairwise(bounds):
        _save_replay_chunk(learner, replay, start, end)
    record = {
        "step": stop,
        "snapshots": [int(a.metadata["step"]) for a in actors],
        "transitions": stop,
        "normalized_mean_of_rebuilt_episodes": round(stats["normalized_mean"], 2),
        "seconds": stats["seconds"],
    }
    path = run.out / "replay_rebuilds.json"
    history = json.loads(path.read_text()) if path.is_file() else []
    write_json_atomic(path, [*history, record])
    return record


def pack_run(run_dir: Path, out: Path, every: int = 50_000) -> dict[str, Any]:
    """Copy what a run needs to resume elsewhere into ``out`` (config, curve, state, the snapshots at the warm-up's
    end, every ``every`` steps and the last one): a few MB that can be committed. Returns a summary."""
    run_dir, out = Path(run_dir), Path(out)
    try:
        config = BehaviourConfig(**json.loads((run_dir / "config.json").read_text()))
    except (OSError, ValueError, TypeError) as error:
        raise CheckpointError(f"{run_dir / 'config.json'} is not a behaviour run's config ({error})") from None
    run = BehaviourRun(config, run_dir)
    step = run.completed_step()
    if not step:
        raise CheckpointError(f"{run_dir} holds no completed snapshot to pack; train it first")
    if every <= 0 or every % run.config.snapshot_every:
        raise ConfigError(f"--every must be a positive multiple of snapshot_every ({run.config.snapshot_every})")
    kept = sorted({_first_snapshot_step(run.config), step, *range(every, step + 1, every)})
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "snapshots").mkdir(parents=True)
    shutil.copytree(run.state_dir, tmp / "state")
    for name in ("config.json", "curve.jsonl", "replay_rebuilds.json"):
        if (run_dir / name).is_file():
            shutil.copy2(run_dir / name, tmp / name)
    for kept_step in kept:
        if run.snapshot_path(kept_step).is_file():
            shutil.copy2(run.snapshot_path(kept_step), tmp / "snapshots" / run.snapshot_path(kept_step).name)
    if out.exists():
        shutil.rmtree(out)
    tmp.rename(out)
    return {"step": step, "snapshots": kept, "bytes": sum(f.stat().st_size for f in out.rglob("*") if f.is_file())}


# ------------------------------------------------------------------------------------------ evaluation
def evaluate_actor(
    actor: TanhGaussianActor, env_name: str, episodes: int, seed: int, deterministic: bool = False
) -> dict[str, Any]:
    """Roll ``episodes`` episodes in lockstep (batched actor calls); returns, lengths, falls and forward speed."""
    rng = np.random.default_rng(seed)
    policy = actor.mode if deterministic else lambda observations: actor.sample(observations, rng)
    result = rollout_policy(policy, env_name, episodes, seed)
    return {
        "return_mean": float(result.returns.mean()),
        "return_std": float(result.returns.std()),
        "normalized_mean": float(normalized_score(env_name, result.returns.mean())),
        "length_mean": float(result.lengths.mean()),
        "falls": int(result.fell.sum()),
        "forward_speed": float(result.forward_speed.mean()),
        "returns": result.returns.round(3).tolist(),
    }


# ------------------------------------------------------------------------------------------ the run
@dataclass
class BehaviourRun:
    """A resumable SAC run in a folder; :meth:`train` runs it to ``config.steps``."""

    config: BehaviourConfig
    out: Path

    def __post_init__(self) -> None:
        self.config.validate()
        self.out = Path(self.out)

    @property
    def state_dir(self) -> Path:
        return self.out / "state"

    def snapshot_path(self, step: int) -> Path:
        return self.out / "snapshots" / f"actor-step{step:07d}.safetensors"

    def completed_step(self) -> int:
        """The step of the last complete snapshot (0 for a new run)."""
        self._recover_swap()
        marker = self.state_dir / "step.json"
        if not marker.is_file():
            return 0
        try:
            return int(json.loads(marker.read_text())["step"])
        except (ValueError, KeyError, TypeError) as error:
            raise CheckpointError(f"{marker} is corrupt ({error}); delete {self.state_dir} to start over") from None

    def _recover_swap(self) -> None:
        """Finish a state swap that an interruption cut short (``state.old`` kept, ``state`` missing)."""
        old = self.out / "state.old"
        if old.is_dir() and not self.state_dir.exists():
            old.rename(self.state_dir)
        elif old.is_dir():
            shutil.rmtree(old)
        shutil.rmtree(self.out / "state.tmp", ignore_errors=True)

    def check_config(self) -> None:
        """Refuse a folder that holds a run with other settings (or something else entirely)."""
        path = self.out / "config.json"
        if self.out.exists() and not self.out.is_dir():
            raise ConfigError(f"--out {self.out} is a file; choose a folder for the behaviour run")
        if not path.is_file():
            if self.out.is_dir() and any(self.out.iterdir()):
                raise ConfigError(f"--out {self.out} holds files that are not a behaviour run; choose a new folder")
            return
        try:
            saved = json.loads(path.read_text())
        except ValueError:
            raise CheckpointError(f"{path} is corrupt; delete the folder or choose another --out") from None
        mine = dataclasses.asdict(self.config)
        differing = sorted(k for k in mine if k != "steps" and saved.get(k) != mine[k])
        if differing:
            raise ConfigError(
                f"--out {self.out} holds a behaviour run with other settings ({', '.join(differing)}); "
                "use the same settings to resume it or a new --out"
            )

    def train(
        self, progress: Callable[[dict[str, Any]], None] | None = None, rebuild_replay: ReplayRollout | None = None
    ) -> list[dict[str, Any]]:
        """Train (or resume) to ``config.steps``; returns the learning-curve rows written by this call.

        ``rebuild_replay``: when the replay chunks are missing (a packed run), refill the buffer by rolling the
        snapshots out with this function (:func:`rebuild_replay_buffer`) instead of refusing.
        """
        self.check_config()
        config = self.config
        self.out.mkdir(parents=True, exist_ok=True)
        write_json_atomic(self.out / "config.json", dataclasses.asdict(config))
        start = self.completed_step()
        if start % config.snapshot_every:
            raise CheckpointError(f"state at step {start} is off the snapshot grid; use a new --out")
        if start >= config.steps:
            return []
        learner = build_learner(config)
        (self.out / "replay").mkdir(exist_ok=True)
        if start:
            _restore_learner(learner, self.state_dir)
            try:
                _restore_replay(learner, self.out / "replay", start)
            except CheckpointError:
                if rebuild_replay is None:
                    raise
                rebuild_replay_buffer(learner, self, start, rebuild_replay, progress=progress is not None)
        versions = library_versions()
        rows = []
        spec = locomotion_spec(config.env)
        while learner.num_timesteps < config.steps:
            began, chunk_start = time.perf_counter(), int(learner.num_timesteps)
            chunk = min(config.snapshot_every, config.steps - chunk_start)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                learner.learn(total_timesteps=chunk, reset_num_timesteps=False, progress_bar=False)
            step = int(learner.num_timesteps)
            train_seconds = time.perf_counter() - began
            _save_replay_chunk(learner, self.out / "replay", chunk_start, step)
            self._save_state(learner, step)
            metadata = {
                "algorithm": "SAC",
                "library": "sbx-rl",
                "versions": versions,
                "env_id": spec.env_id,
                "env": spec.name,
                "seed": config.seed,
                "step": step,
            }
            actor = export_actor(learner, metadata)
            evaluation = evaluate_actor(actor, config.env, config.eval_episodes, seed=1_000_000 + config.seed)
            actor.metadata["evaluation"] = {k: v for k, v in evaluation.items() if k != "returns"}
            self.snapshot_path(step).parent.mkdir(exist_ok=True)
            save_actor(actor, self.snapshot_path(step))
            row = {
                "step": step,
                **evaluation,
                "train_seconds": round(train_seconds, 2),
                "steps_per_second": round(chunk / train_seconds, 1),
            }
            _append_jsonl(self.out / "curve.jsonl", row, keep_below=step)
            rows.append(row)
            if progress is not None:
                progress(row)
        return rows

    def _save_state(self, learner: Any, step: int) -> None:
        tmp, old = self.out / "state.tmp", self.out / "state.old"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        _save_learner(learner, tmp)
        (tmp / "step.json").write_text(json.dumps({"step": step}))
        if self.state_dir.exists():
            self.state_dir.rename(old)
        tmp.rename(self.state_dir)
        shutil.rmtree(old, ignore_errors=True)


def read_curve(path: Path) -> list[dict[str, Any]]:
    """The learning-curve rows of ``curve.jsonl`` (a partial last line, from a kill, is ignored)."""
    rows = []
    if path.is_file():
        for line in path.read_text().splitlines():
            try:
                rows.append(json.loads(line))
            except ValueError:
                break
    return rows


def _append_jsonl(path: Path, row: dict[str, Any], keep_below: int) -> None:
    """Rewrite the curve with the rows before ``keep_below`` plus ``row`` (rows of an interrupted chunk go)."""
    rows = [r for r in read_curve(path) if r["step"] < keep_below] + [row]
    with atomic_path(path) as tmp:
        tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))
