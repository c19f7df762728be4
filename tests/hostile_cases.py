"""A table of hostile inputs for every command, and the check each must pass.

Every case builds its inputs in a fresh folder and returns the command line. The command must end with exit
status 2, exactly one error line on stderr (besides "note:" lines naming an earlier output it reuses), no
traceback, and every file that existed before byte-for-byte unchanged
(nothing created either). Used by ``tests/test_cli_hostile.py`` and by ``benchmarks/robustness.py``.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import pickle
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from rediffuser.cli import main

Builder = Callable[[Path, "Fixtures"], list[str]]


@dataclass
class Fixtures:
    """What the cases copy from: a tiny umaze Diffuser run, its dataset file, and a decisions file."""

    run: Path
    dataset: Path
    decisions: Path


@dataclass
class Outcome:
    code: int
    stderr: str
    changed: list[str]

    def problems(self) -> list[str]:
        found = []
        if self.code != 2:
            found.append(f"exit {self.code}, expected 2")
        lines = [line for line in self.stderr.splitlines() if line.strip() and not line.startswith("note: ")]
        if len(lines) != 1:
            found.append(f"{len(lines)} lines on stderr: {self.stderr[-400:]!r}")
        if "Traceback" in self.stderr:
            found.append("a traceback")
        if self.changed:
            found.append(f"files changed: {self.changed[:4]}")
        return found


def tree_digest(folder: Path) -> dict[str, str]:
    """Path -> SHA-256 of every file under ``folder`` (folders as 'dir')."""
    digest = {}
    for path in sorted(folder.rglob("*")):
        key = str(path.relative_to(folder))
        digest[key] = hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "dir"
    return digest


def run_case(builder: Builder, folder: Path, fixtures: Fixtures) -> Outcome:
    """Build the case in ``folder``, run the command in-process, and report what happened."""
    argv = builder(folder, fixtures)
    before = tree_digest(folder)
    stderr, stdout = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(stdout):
        try:
            main(argv)
        except SystemExit as done:
            code = int(done.code or 0) if not isinstance(done.code, str) else 1
        except BaseException as error:  # an escaped exception is a failure of the case, reported as such
            code = -1
            stderr.write(f"Traceback (escaped): {type(error).__name__}: {error}\n")
    after = tree_digest(folder)
    changed = sorted(k for k in set(before) | set(after) if before.get(k) != after.get(k))
    return Outcome(code, stderr.getvalue(), changed)


# ------------------------------------------------------------------------------------------ helpers
def copy_run(ws: Path, fx: Fixtures, name: str = "run") -> Path:
    shutil.copytree(fx.run, ws / name)
    return ws / name


def edit_meta(ws: Path, fx: Fixtures, change: Callable[[dict], None]) -> Path:
    run = copy_run(ws, fx)
    path = run / "checkpoint" / "meta.json"
    meta = json.loads(path.read_text())
    change(meta)
    path.write_text(json.dumps(meta))
    return run


def victim(ws: Path) -> Path:
    folder = ws / "victim"
    (folder / "sub").mkdir(parents=True)
    (folder / "notes.txt").write_text("my notes\n")
    (folder / "sub" / "data.csv").write_text("1,2,3\n")
    return folder


def write_h5(path: Path, **arrays: np.ndarray) -> Path:
    n = 500
    rng = np.random.default_rng(0)
    base = {
        "observations": rng.uniform(0.5, 2.5, (n, 4)).astype(np.float32),
        "actions": rng.uniform(-1, 1, (n, 2)).astype(np.float32),
        "rewards": np.zeros(n, np.float32),
        "terminals": np.zeros(n, bool),
        "timeouts": (np.arange(n) % 100 == 99),
    }
    base.update(arrays)
    with h5py.File(path, "w") as handle:
        for key, value in base.items():
            handle.create_dataset(key, data=value)
    return path


def eval_args(run: Path | str, ws: Path, *extra: str) -> list[str]:
    return ["eval", "--checkpoint", str(run), "--env", "maze2d-umaze-v1", "--episodes", "1", "--seeds", "0",
            "--out", str(ws / "result.json"), "--no-progress", "--no-plot", *extra]  # fmt: skip


def train_args(dataset: Path | str, ws: Path, *extra: str) -> list[str]:
    return ["train", "diffuser", "--dataset", str(dataset), "--task", "maze2d-umaze", "--preset", "tiny",
            "--steps", "2", "--out", str(ws / "train-run"), "--no-progress", *extra]  # fmt: skip


def export_args(ws: Path, fx: Fixtures, out: Path) -> list[str]:
    return ["export", "--checkpoint", str(copy_run(ws, fx, "source")), "--out", str(out)]


# ------------------------------------------------------------------------------------------ the cases
def _export_onto_user_folder(ws, fx):
    return export_args(ws, fx, victim(ws))


def _export_onto_training_run(ws, fx):
    return export_args(ws, fx, copy_run(ws, fx, "other-run"))


def _export_onto_regular_file(ws, fx):
    (ws / "file.txt").write_text("keep")
    return export_args(ws, fx, ws / "file.txt")


def _export_onto_itself(ws, fx):
    run = copy_run(ws, fx, "source")
    return ["export", "--checkpoint", str(run / "checkpoint"), "--out", str(run / "checkpoint")]


def _export_below_a_file(ws, fx):
    (ws / "file.txt").write_text("keep")
    return export_args(ws, fx, ws / "file.txt" / "out")


def _meta_without_kind(ws, fx):
    return ["export", "--checkpoint", str(edit_meta(ws, fx, lambda m: m.pop("kind"))), "--out", str(ws / "e")]


def _meta_fractional_version(ws, fx):
    return eval_args(edit_meta(ws, fx, lambda m: m.update(format_version="1.5")), ws)


def _meta_normalizer_too_short(ws, fx):
    def change(meta):
        meta["normalizer"]["shift"] = meta["normalizer"]["shift"][:3]

    return ["export", "--checkpoint", str(edit_meta(ws, fx, change)), "--out", str(ws / "e")]


def _meta_normalizer_nan(ws, fx):
    def change(meta):
        meta["normalizer"]["scale"][0] = float("nan")

    return eval_args(edit_meta(ws, fx, change), ws)


def _meta_not_json(ws, fx):
    run = copy_run(ws, fx)
    (run / "checkpoint" / "meta.json").write_text("{not json")
    return eval_args(run, ws)


def _meta_wrong_observation_dim(ws, fx):
    def change(meta):
        meta["dataset"]["observation_dim"] = 5
        meta["normalizer"]["shift"].append(0.0)
        meta["normalizer"]["scale"].append(1.0)

    return eval_args(edit_meta(ws, fx, change), ws)


def _meta_step_is_text(ws, fx):
    return eval_args(edit_meta(ws, fx, lambda m: m.update(step="ten")), ws)


def _weights_truncated(ws, fx):
    run = copy_run(ws, fx)
    weights = run / "checkpoint" / "weights.safetensors"
    weights.write_bytes(weights.read_bytes()[:1000])
    return eval_args(run, ws)


def _weights_are_a_pickle(ws, fx):
    run = copy_run(ws, fx)
    marker = ws / "pwned"
    payload = pickle.dumps(type("Evil", (), {"__reduce__": lambda self: (Path.touch, (marker,))})())
    (run / "checkpoint" / "weights.safetensors").write_bytes(payload)
    return eval_args(run, ws)


def _value_checkpoint_as_diffuser(ws, fx):
    return eval_args(edit_meta(ws, fx, lambda m: m.update(kind="value")), ws)


def _checkpoint_missing(ws, fx):
    return eval_args(ws / "nothing-here", ws)


def _checkpoint_of_another_maze(ws, fx):
    args = eval_args(copy_run(ws, fx), ws)
    args[args.index("maze2d-umaze-v1")] = "maze2d-medium-v1"
    return args


def _unknown_environment(ws, fx):
    args = eval_args(copy_run(ws, fx), ws)
    args[args.index("maze2d-umaze-v1")] = "maze2d-huge-v1"
    return args


def _three_wide_actions(ws, fx):
    return train_args(write_h5(ws / "d.hdf5", actions=np.zeros((500, 3), np.float32)), ws)


def _five_wide_observations(ws, fx):
    return train_args(write_h5(ws / "d.hdf5", observations=np.ones((500, 5), np.float32)), ws)


def _string_observations(ws, fx):
    return train_args(write_h5(ws / "d.hdf5", observations=np.array([[b"a"] * 4] * 500)), ws)


def _nan_observations(ws, fx):
    observations = np.ones((500, 4), np.float32)
    observations[7, 2] = np.nan
    return train_args(write_h5(ws / "d.hdf5", observations=observations), ws)


def _truncated_hdf5(ws, fx):
    data = fx.dataset.read_bytes()
    (ws / "d.hdf5").write_bytes(data[: len(data) // 2])
    return train_args(ws / "d.hdf5", ws)


def _not_hdf5(ws, fx):
    (ws / "d.hdf5").write_text("observations,actions\n1,2\n")
    return train_args(ws / "d.hdf5", ws)


def _hdf5_missing_key(ws, fx):
    path = write_h5(ws / "d.hdf5")
    with h5py.File(path, "a") as handle:
        del handle["timeouts"]
    return train_args(path, ws)


def _hdf5_row_mismatch(ws, fx):
    return train_args(write_h5(ws / "d.hdf5", rewards=np.zeros(499, np.float32)), ws)


def _learning_rate_nan(ws, fx):
    return train_args(fx.dataset, ws, "--set", "train.learning_rate=nan")


def _learning_rate_inf(ws, fx):
    return train_args(fx.dataset, ws, "--set", "train.learning_rate=inf")


def _batch_size_zero(ws, fx):
    return train_args(fx.dataset, ws, "--set", "train.batch_size=0")


def _unknown_field(ws, fx):
    return train_args(fx.dataset, ws, "--set", "train.speed=3")


def _negative_steps(ws, fx):
    args = train_args(fx.dataset, ws)
    args[args.index("--steps") + 1] = "-5"
    return args


def _train_out_is_a_file(ws, fx):
    (ws / "train-run").write_text("keep")
    return train_args(fx.dataset, ws)


def _train_out_is_a_user_folder(ws, fx):
    args = train_args(fx.dataset, ws)
    args[args.index("--out") + 1] = str(victim(ws))
    return args


def _resume_with_corrupt_trainer_state(ws, fx):
    run = copy_run(ws, fx)
    (run / "checkpoint" / "trainer.json").write_text("{")
    args = ["train", "diffuser", "--dataset", str(fx.dataset), "--task", "maze2d-umaze", "--preset", "tiny",
            "--steps", "60", "--out", str(run), "--no-progress", "--set", "train.save_every=40"]  # fmt: skip
    return args


def _duplicate_seeds(ws, fx):
    args = eval_args(copy_run(ws, fx), ws)
    return [*args, "--seeds", "0"]


def _zero_episodes(ws, fx):
    args = eval_args(copy_run(ws, fx), ws)
    args[args.index("--episodes") + 1] = "0"
    return args


def _unknown_sampler(ws, fx):
    return eval_args(copy_run(ws, fx), ws, "--sampler", "euler")


def _unknown_conv_algorithm(ws, fx):
    return eval_args(copy_run(ws, fx), ws, "--conv", "fft")


def _no_actions_per_plan(ws, fx):
    return eval_args(copy_run(ws, fx), ws, "--execute-actions", "0")


def _gated_execution_on_a_maze(ws, fx):
    return eval_args(copy_run(ws, fx), ws, "--execute-actions", "4", "--gate-confidence", "-0.5")


def _ddpm_with_sampling_steps(ws, fx):
    return eval_args(copy_run(ws, fx), ws, "--sampler", "ddpm", "--sampling-steps", "4")


def _negative_beta(ws, fx):
    return eval_args(copy_run(ws, fx), ws, "--planner", "rediffuser", "--confidence", str(ws), "--beta", "-1")


def _beta_that_the_argmin_rule_ignores(ws, fx):
    return eval_args(copy_run(ws, fx), ws, "--planner", "rediffuser", "--confidence", str(ws), "--beta", "5")


def _rediffuser_without_confidence(ws, fx):
    return eval_args(copy_run(ws, fx), ws, "--planner", "rediffuser")


def _eval_out_is_a_folder(ws, fx):
    args = eval_args(copy_run(ws, fx), ws)
    (ws / "folder").mkdir()
    args[args.index("--out") + 1] = str(ws / "folder")
    return args


def _eval_out_below_a_file(ws, fx):
    args = eval_args(copy_run(ws, fx), ws)
    (ws / "file.txt").write_text("keep")
    args[args.index("--out") + 1] = str(ws / "file.txt" / "r.json")
    return args


def _eval_out_is_a_user_file(ws, fx):
    args = eval_args(copy_run(ws, fx), ws)
    (ws / "result.json").write_text('{"mine": true}')
    return args


def _generate_over_a_user_file(ws, fx):
    (ws / "mine.hdf5").write_text("my own file")
    return ["data", "generate", "maze2d-umaze", "--size", "1000", "--out", str(ws / "mine.hdf5"), "--no-progress"]


def _generate_unknown_dataset(ws, fx):
    return ["data", "generate", "maze2d-gigantic", "--out", str(ws / "x.hdf5"), "--no-progress"]


def _collect_over_a_user_file(ws, fx):
    (ws / "decisions.safetensors").write_text("mine")
    run = copy_run(ws, fx)
    return ["decisions", "collect", "--checkpoint", str(run), "--n", "8", "--out", str(ws / "decisions.safetensors")]


def _confidence_from_corrupt_decisions(ws, fx):
    (ws / "decisions.safetensors").write_bytes(b"\x08\x00\x00\x00\x00\x00\x00\x00{}garbage")
    return ["train", "confidence", "--decisions", str(ws / "decisions.safetensors"), "--out", str(ws / "c")]


def _confidence_in_an_unknown_precision(ws, fx):
    shutil.copy(fx.decisions, ws / "decisions.safetensors")
    decisions = str(ws / "decisions.safetensors")
    return ["train", "confidence", "--decisions", decisions, "--precision", "fp8", "--out", str(ws / "c")]


def _confidence_for_another_task(ws, fx):
    shutil.copy(fx.decisions, ws / "decisions.safetensors")
    args = ["train", "confidence", "--decisions", str(ws / "decisions.safetensors"), "--out", str(ws / "c")]
    return [*args, "--task", "maze2d-large"]


def _quickstart_duplicate_seeds(ws, fx):
    return ["quickstart", "--out", str(ws / "q"), "--seeds", "1", "1"]


def _warm_start_from_nothing(ws, fx):
    return train_args(fx.dataset, ws, "--init-from", str(ws / "no-such-run"))


def _quickstart_unknown_maze(ws, fx):
    return ["quickstart", "--out", str(ws / "q"), "--maze", "huge"]


def _quickstart_maze_without_shipped_models(ws, fx):
    return ["quickstart", "--out", str(ws / "q"), "--maze", "large"]


def _quickstart_ddpm_with_steps(ws, fx):
    return ["quickstart", "--out", str(ws / "q"), "--sampler", "ddpm", "--sampling-steps", "8"]


def _quickstart_unknown_precision(ws, fx):
    return ["quickstart", "--out", str(ws / "q"), "--precision", "fp16"]


def _experiment_unknown_precision(ws, fx):
    return ["experiment", "maze2d", "--preset", "tiny", "--precision", "fp16", "--out", str(ws / "x")]


def _collect_unknown_precision(ws, fx):
    run = copy_run(ws, fx)
    return ["decisions", "collect", "--checkpoint", str(run), "--n", "8", "--out", str(ws / "d.safetensors"),
            "--precision", "half"]  # fmt: skip


def _collect_unknown_states(ws, fx):
    run = copy_run(ws, fx)
    return ["decisions", "collect", "--checkpoint", str(run), "--n", "8", "--out", str(ws / "d.safetensors"),
            "--states", "goals"]  # fmt: skip


def _collect_dataset_states_on_a_maze(ws, fx):
    run = copy_run(ws, fx)
    return ["decisions", "collect", "--checkpoint", str(run), "--n", "16", "--out", str(ws / "d.safetensors"),
            "--states", "dataset"]  # fmt: skip


def _decisions_dataset_without_dataset_states(ws, fx):
    run = copy_run(ws, fx)
    return ["decisions", "collect", "--checkpoint", str(run), "--n", "16", "--out", str(ws / "d.safetensors"),
            "--dataset", str(fx.dataset)]  # fmt: skip


def _locomotion_experiment_unknown_decision_states(ws, fx):
    return ["experiment", "locomotion", "--preset", "tiny", "--decision-states", "goals", "--out", str(ws / "x"),
            "--runs", str(ws / "runs")]  # fmt: skip


def _locomotion_experiment_into_another_confidence_presets_folder(ws, fx):
    folder = ws / "x"  # a tiny experiment's folder, of the tiny confidence preset: reference seeds would replace its
    folder.mkdir()
    (folder / "experiment.json").write_text(json.dumps({"preset": "tiny", "config": {"confidence_preset": "tiny"}}))
    return ["experiment", "locomotion", "--preset", "tiny", "--confidence-preset", "reference", "--out", str(folder),
            "--runs", str(ws / "runs")]  # fmt: skip


def _eval_seed_files_in_a_user_folder(ws, fx):
    user = ws / ".result.json.parts"  # where eval keeps finished seeds: someone else's folder is not deleted
    user.mkdir()
    (user / "notes.txt").write_text("mine\n")
    return eval_args(copy_run(ws, fx), ws)


def _locomotion_experiment_zero_jobs(ws, fx):
    return ["experiment", "locomotion", "--preset", "tiny", "--jobs", "0", "--out", str(ws / "x"),
            "--runs", str(ws / "runs")]  # fmt: skip


def _locomotion_experiment_expected_action_at_scaling_zero(ws, fx):
    return ["experiment", "locomotion", "--preset", "tiny", "--expected-action", "--scaling", "0", "--out",
            str(ws / "x"), "--runs", str(ws / "runs")]  # fmt: skip


def _locomotion_experiment_more_jobs_than_cores(ws, fx):
    return ["experiment", "locomotion", "--preset", "tiny", "--jobs", "4096", "--out", str(ws / "x"),
            "--runs", str(ws / "runs")]  # fmt: skip


def _experiment_into_a_user_folder(ws, fx):
    return ["experiment", "maze2d", "--preset", "tiny", "--out", str(victim(ws)), "--runs", str(ws / "runs")]


def _locomotion_experiment_on_a_maze(ws, fx):
    return ["experiment", "locomotion", "--preset", "tiny", "--datasets", "maze2d-umaze-v1", "--out", str(ws / "x")]


def _kuka_demonstrations_zero(ws, fx):
    return ["data", "generate", "kuka-stacking", "--size", "0", "--out", str(ws / "k.hdf5"), "--no-progress"]


def _kuka_generation_without_workers(ws, fx):
    args = ["data", "generate", "kuka-stacking", "--size", "1", "--workers", "0", "--out", str(ws / "k.hdf5")]
    return [*args, "--no-progress"]


def _kuka_experiment_without_the_diffuser_baseline(ws, fx):
    return ["experiment", "kuka", "--preset", "tiny", "--betas", "4", "20", "--out", str(ws / "x")]


def _behaviour_into_a_user_folder(ws, fx):
    return ["behaviour", "train", "--env", "hopper", "--out", str(victim(ws)), "--steps", "64"]


def _behaviour_below_a_file(ws, fx):
    (ws / "file.txt").write_text("keep")
    return ["behaviour", "train", "--env", "hopper", "--out", str(ws / "file.txt" / "run"), "--steps", "64"]


def _behaviour_unknown_env(ws, fx):
    return ["behaviour", "train", "--env", "ant", "--out", str(ws / "b"), "--steps", "64"]


def _behaviour_garbage_actor(ws, fx):
    (ws / "actor.safetensors").write_bytes(b"\x00" * 40)
    return ["behaviour", "evaluate", "--actor", str(ws / "actor.safetensors")]


def _pack_a_folder_that_is_no_run(ws, fx):
    (ws / "notarun").mkdir()
    return ["behaviour", "pack", "--run", str(ws / "notarun"), "--out", str(ws / "pack")]


def _pack_over_a_user_folder(ws, fx):
    (ws / "run").mkdir()
    (ws / "run" / "config.json").write_text('{"env": "hopper", "updates_every": 8}')
    return ["behaviour", "pack", "--run", str(ws / "run"), "--out", str(victim(ws))]


def _scaling_and_beta_together(ws, fx):
    return eval_args(copy_run(ws, fx), ws, "--scaling", "0.4", "--beta", "1")


def _bc_on_a_maze(ws, fx):
    return eval_args(copy_run(ws, fx), ws, "--planner", "bc")


def _diffuser_on_hopper(ws, fx):
    args = eval_args(copy_run(ws, fx), ws)
    args[args.index("maze2d-umaze-v1")] = "hopper"
    return args


def _bc_on_data_of_another_task(ws, fx):
    return ["train", "bc", "--dataset", str(fx.dataset), "--task", "hopper", "--preset", "tiny", "--out",
            str(ws / "bc"), "--no-progress"]  # fmt: skip


def _top_k_without_a_value_model(ws, fx):
    return eval_args(copy_run(ws, fx), ws, "--planner", "rediffuser", "--confidence", str(ws), "--top-k", "2")


def _diffuser_as_value_model(ws, fx):
    run = copy_run(ws, fx)
    return eval_args(run, ws, "--value", str(run), "--candidates", "2")


def _multi_task_on_locomotion(ws, fx):
    return ["eval", "--checkpoint", str(copy_run(ws, fx)), "--env", "hopper", "--multi-task", "--out",
            str(ws / "r.json"), "--no-progress"]  # fmt: skip


def _export_to_an_unknown_format(ws, fx):
    return ["data", "export", "--dataset", str(fx.dataset), "--out", "x/y/z-v0", "--format", "parquet"]


def _minari_dataset_that_is_not_there(ws, fx):
    dataset = "minari:rediffuser-absent/hopper/medium-v0"
    return ["train", "bc", "--dataset", dataset, "--preset", "tiny", "--out", str(ws / "bc")]


def _info_on_a_text_file(ws, fx):
    (ws / "d.hdf5").write_text("hello")
    return ["data", "info", str(ws / "d.hdf5")]


CASES: dict[str, Builder] = {
    builder.__name__.lstrip("_"): builder
    for builder in (
        _export_onto_user_folder,
        _export_onto_training_run,
        _export_onto_regular_file,
        _export_onto_itself,
        _export_below_a_file,
        _meta_without_kind,
        _meta_fractional_version,
        _meta_normalizer_too_short,
        _meta_normalizer_nan,
        _meta_not_json,
        _meta_wrong_observation_dim,
        _meta_step_is_text,
        _weights_truncated,
        _weights_are_a_pickle,
        _value_checkpoint_as_diffuser,
        _checkpoint_missing,
        _checkpoint_of_another_maze,
        _unknown_environment,
        _three_wide_actions,
        _five_wide_observations,
        _string_observations,
        _nan_observations,
        _truncated_hdf5,
        _not_hdf5,
        _hdf5_missing_key,
        _hdf5_row_mismatch,
        _learning_rate_nan,
        _learning_rate_inf,
        _batch_size_zero,
        _unknown_field,
        _negative_steps,
        _train_out_is_a_file,
        _train_out_is_a_user_folder,
        _resume_with_corrupt_trainer_state,
        _duplicate_seeds,
        _zero_episodes,
        _unknown_sampler,
        _unknown_conv_algorithm,
        _no_actions_per_plan,
        _gated_execution_on_a_maze,
        _ddpm_with_sampling_steps,
        _negative_beta,
        _beta_that_the_argmin_rule_ignores,
        _rediffuser_without_confidence,
        _eval_out_is_a_folder,
        _eval_out_below_a_file,
        _eval_out_is_a_user_file,
        _generate_over_a_user_file,
        _generate_unknown_dataset,
        _collect_over_a_user_file,
        _confidence_from_corrupt_decisions,
        _confidence_for_another_task,
        _confidence_in_an_unknown_precision,
        _quickstart_duplicate_seeds,
        _quickstart_ddpm_with_steps,
        _quickstart_unknown_maze,
        _quickstart_unknown_precision,
        _experiment_unknown_precision,
        _collect_unknown_precision,
        _collect_unknown_states,
        _collect_dataset_states_on_a_maze,
        _decisions_dataset_without_dataset_states,
        _locomotion_experiment_unknown_decision_states,
        _locomotion_experiment_into_another_confidence_presets_folder,
        _eval_seed_files_in_a_user_folder,
        _locomotion_experiment_zero_jobs,
        _locomotion_experiment_expected_action_at_scaling_zero,
        _locomotion_experiment_more_jobs_than_cores,
        _warm_start_from_nothing,
        _quickstart_maze_without_shipped_models,
        _experiment_into_a_user_folder,
        _locomotion_experiment_on_a_maze,
        _kuka_demonstrations_zero,
        _kuka_generation_without_workers,
        _kuka_experiment_without_the_diffuser_baseline,
        _behaviour_into_a_user_folder,
        _behaviour_below_a_file,
        _behaviour_unknown_env,
        _behaviour_garbage_actor,
        _pack_a_folder_that_is_no_run,
        _pack_over_a_user_folder,
        _bc_on_a_maze,
        _scaling_and_beta_together,
        _diffuser_on_hopper,
        _bc_on_data_of_another_task,
        _info_on_a_text_file,
        _top_k_without_a_value_model,
        _diffuser_as_value_model,
        _multi_task_on_locomotion,
        _export_to_an_unknown_format,
        _minari_dataset_that_is_not_there,
    )
}
