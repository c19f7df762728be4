"""Maze2D dataset generation, the dataset cache and the ``rediffuser data`` commands (spec: The dataset recipe)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from rediffuser.cli import main
from rediffuser.data import registry
from rediffuser.data.hdf5 import load_d4rl
from rediffuser.data.maze2d_generator import GENERATOR_VERSION, generate_maze2d, write_maze2d
from rediffuser.data.registry import DatasetRecipe, dataset_info, known_datasets, resolve_dataset
from rediffuser.envs.maze2d import Maze2DEnv, free_cells
from rediffuser.errors import ConfigError, DatasetError

SMALL = 6_000


@pytest.fixture(scope="module")
def umaze_small():
    return generate_maze2d("maze2d-umaze-v1", size=SMALL, seed=0, progress=False)[0]


def test_layout_dtypes_and_flags(umaze_small) -> None:
    data = umaze_small
    assert len(data) == SMALL
    assert data.observations.shape == (SMALL, 4) and data.observations.dtype == np.float32
    assert data.actions.shape == (SMALL, 2) and data.actions.dtype == np.float32
    assert np.abs(data.actions).max() <= 1.0
    assert not data.terminals.any()
    assert data.infos["goal"].shape == (SMALL, 2)
    np.testing.assert_array_equal(data.infos["qpos"], data.observations[:, :2])
    np.testing.assert_array_equal(data.infos["qvel"], data.observations[:, 2:])
    assert data.attrs["seed"] == 0 and data.attrs["generator_version"] == GENERATOR_VERSION
    assert data.attrs["env_name"] == "maze2d-umaze-v1" and data.attrs["complete"]


def test_goal_switches_are_the_timeouts(umaze_small) -> None:
    data = umaze_small
    goals = data.infos["goal"]
    changed = np.any(goals[1:] != goals[:-1], axis=1)
    np.testing.assert_array_equal(changed, data.timeouts[:-1])  # a new goal right after every timeout
    switches = np.flatnonzero(data.timeouts)
    assert len(switches) > 20
    assert np.diff(switches).max() <= 301  # forced after 300 steps since the last switch
    cells = free_cells("umaze")
    offsets = np.abs(goals[:, None, :] - cells[None, :, :]).max(axis=2).min(axis=1)
    assert offsets.max() <= 0.1 + 1e-6  # random targets: a free cell + U(-0.1, 0.1)


def test_rewards_relabelled_against_the_fixed_goal(umaze_small) -> None:
    data = umaze_small
    distance = np.hypot(data.observations[:, 0] - 1.0, data.observations[:, 1] - 1.0)
    np.testing.assert_array_equal(data.rewards, (distance <= 0.5).astype(np.float32))
    assert 0 < data.rewards.sum() < SMALL


def test_observations_are_physics_successors_no_duplicates(umaze_small) -> None:
    """Every observation is the state its action was taken in (D4RL duplicated one after each goal switch)."""
    data = umaze_small
    env = Maze2DEnv("umaze")
    switches = np.flatnonzero(data.timeouts[:-1])
    indices = np.unique(np.concatenate([switches, switches + 1, np.arange(0, SMALL - 1, 97)]))
    indices = indices[indices < SMALL - 1]
    for t in indices:
        env.set_state(data.observations[t, :2], data.observations[t, 2:])
        stepped = env.step(data.actions[t])[0]
        np.testing.assert_allclose(stepped, data.observations[t + 1], atol=2e-5)
    assert not np.any(np.all(data.observations[1:] == data.observations[:-1], axis=1))


def test_generation_is_deterministic_under_a_seed(umaze_small) -> None:
    again = generate_maze2d("maze2d-umaze", size=SMALL, seed=0, progress=False)[0]
    assert again.fingerprint() == umaze_small.fingerprint()
    np.testing.assert_array_equal(again.infos["goal"], umaze_small.infos["goal"])
    other = generate_maze2d("maze2d-umaze", size=SMALL, seed=1, progress=False)[0]
    assert other.fingerprint() != umaze_small.fingerprint()


def test_generator_rejects_bad_requests() -> None:
    for size in (0, -3):
        with pytest.raises(ConfigError, match="positive"):
            generate_maze2d("maze2d-umaze-v1", size=size, progress=False)
    with pytest.raises(ConfigError, match="sparse"):
        generate_maze2d("maze2d-umaze-dense-v1", size=10, progress=False)
    with pytest.raises(ConfigError, match="known"):
        generate_maze2d("maze2d-tiny-v1", size=10, progress=False)


def test_hdf5_round_trip(tmp_path: Path, umaze_small) -> None:
    path, _ = write_maze2d(tmp_path / "small.hdf5", "maze2d-umaze-v1", size=SMALL, seed=0, progress=False)
    loaded = load_d4rl(path)
    assert loaded.fingerprint() == umaze_small.fingerprint()
    for key in ("goal", "qpos", "qvel"):
        np.testing.assert_array_equal(loaded.infos[key], umaze_small.infos[key])
    assert loaded.attrs["complete"] is True or loaded.attrs["complete"] == 1
    with h5py.File(path) as handle:
        assert handle["observations"].compression == "gzip"
        assert handle["timeouts"].dtype == bool
    assert [p.name for p in tmp_path.iterdir()] == ["small.hdf5"]  # no temporary file left behind


@pytest.mark.parametrize("maze", ["medium", "large"])
def test_bigger_mazes_generate(maze: str) -> None:
    data = generate_maze2d(f"maze2d-{maze}-v1", size=3_000, seed=2, progress=False)[0]
    assert len(data) == 3_000 and np.isfinite(data.observations).all()
    assert np.abs(data.observations[:, 2:]).max() <= 5.0 + 0.24  # clipped to 5, then at most one step's push


# -- the dataset cache -----------------------------------------------------------------------------------------


@pytest.fixture
def tiny_registry(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A cache in a temporary folder whose umaze recipe is 2,000 transitions (the real one is 1M)."""
    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path / "cache"))
    monkeypatch.setitem(registry.KNOWN_DATASETS, "maze2d-umaze-v1", DatasetRecipe("maze2d-umaze-v1", 2_000))
    return tmp_path / "cache" / "maze2d-umaze-v1.hdf5"


def test_resolve_generates_once_then_reuses(tiny_registry: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = resolve_dataset("maze2d-umaze", progress=False)
    assert path == tiny_registry and path.is_file()
    assert "generating maze2d-umaze-v1" in capsys.readouterr().err
    stamp = path.stat().st_mtime_ns
    assert resolve_dataset("maze2d-umaze-v1", progress=False) == path
    assert path.stat().st_mtime_ns == stamp
    assert capsys.readouterr().err == ""
    assert len(load_d4rl(path)) == 2_000


def _truncate_key(path: Path) -> None:
    with h5py.File(path, "a") as handle:
        del handle["infos/qvel"]


def _wrong_size(path: Path) -> None:
    data = load_d4rl(path)
    with h5py.File(path, "w") as handle:
        for key in ("observations", "actions", "rewards", "terminals", "timeouts"):
            handle[key] = getattr(data, key)[:100]
        for key, value in data.infos.items():
            handle[f"infos/{key}"] = value[:100]
        handle.attrs.update(data.attrs)


def _drop_complete(path: Path) -> None:
    with h5py.File(path, "a") as handle:
        del handle.attrs["complete"]


def _overwrite_inside(path: Path) -> None:
    """Same size, same HDF5 structure: 64 bytes in the middle of the compressed arrays flipped."""
    data = bytearray(path.read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(255 - b for b in data[middle : middle + 64])
    path.write_bytes(bytes(data))


def _drop_checksum(path: Path) -> None:
    path.with_name(path.name + ".sha256").unlink()


@pytest.mark.parametrize(
    "damage",
    [
        lambda p: p.write_bytes(b"not an hdf5 file"),
        lambda p: p.write_bytes(p.read_bytes()[:4096]),
        _truncate_key,
        _wrong_size,
        _drop_complete,
        _overwrite_inside,
        _drop_checksum,
    ],
    ids=["garbage", "half-written", "missing-key", "wrong-size", "no-complete-attr", "bytes-flipped", "no-checksum"],
)
def test_damaged_cache_is_regenerated(tiny_registry: Path, damage, capsys: pytest.CaptureFixture[str]) -> None:
    path = resolve_dataset("maze2d-umaze", progress=False)
    reference = load_d4rl(path).fingerprint()
    damage(path)
    capsys.readouterr()
    assert resolve_dataset("maze2d-umaze", progress=False) == path
    err = capsys.readouterr().err
    assert "unusable" in err and "regenerating" in err
    assert load_d4rl(path).fingerprint() == reference


def test_orphaned_temporary_files_are_removed_on_the_next_call(tiny_registry: Path, capsys) -> None:
    path = resolve_dataset("maze2d-umaze", progress=False)
    orphan = path.parent / f".{path.name}.abc123.hdf5.tmp"
    orphan.write_bytes(b"left by a killed writer")
    capsys.readouterr()
    assert resolve_dataset("maze2d-umaze", progress=False) == path
    assert not orphan.exists() and "interrupted generation" in capsys.readouterr().err


def test_resolve_paths_and_unknown_names(tiny_registry: Path, tmp_path: Path) -> None:
    own = tmp_path / "mine.hdf5"
    own.write_bytes(b"x")
    assert resolve_dataset(own) == own  # a path is returned as it is
    with pytest.raises(DatasetError, match="maze2d-umaze-v1, maze2d-medium-v1, maze2d-large-v1"):
        resolve_dataset("ant-medium-v2")
    with pytest.raises(DatasetError, match="not found"):
        resolve_dataset(tmp_path / "absent.hdf5")
    assert known_datasets()[:3] == ("maze2d-umaze-v1", "maze2d-medium-v1", "maze2d-large-v1")
    assert "hopper-medium-expert-v2" in known_datasets()
    assert registry.data_dir() == tmp_path / "cache"


def test_dataset_info(tmp_path: Path, umaze_small) -> None:
    path, _ = write_maze2d(tmp_path / "d.hdf5", "maze2d-umaze-v1", size=SMALL, seed=0, progress=False)
    info = dataset_info(path)
    assert info["size"] == SMALL and info["observation_dim"] == 4 and info["action_dim"] == 2
    assert info["goal_switches"] == int(umaze_small.timeouts.sum())
    assert info["reward_sum"] == pytest.approx(float(umaze_small.rewards.sum()))
    np.testing.assert_allclose(info["observation_min"], umaze_small.observations.min(axis=0))
    assert 5.0 <= info["velocity_abs_max"] <= 5.24
    assert info["attrs"]["seed"] == 0 and info["goal"] == [1.0, 1.0]


# -- the command line ------------------------------------------------------------------------------------------


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    try:
        main(argv)
        code = 0
    except SystemExit as done:
        code = int(done.code or 0)
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_generate_and_info(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "nested" / "u.hdf5"
    code, stdout, _ = _run(
        ["data", "generate", "maze2d-umaze", "--size", "3000", "--seed", "4", "--out", str(out), "--no-progress"],
        capsys,
    )
    assert code == 0 and out.is_file() and "3,000 transitions" in stdout
    assert load_d4rl(out).attrs["seed"] == 4
    code, stdout, _ = _run(["data", "info", str(out)], capsys)
    assert code == 0
    for text in ("transitions", "3,000", "timeouts", "|v| max", "vx", "seed = 4"):
        assert text in stdout
    code, stdout, _ = _run(["data", "info", str(out), "--json"], capsys)
    assert code == 0 and '"size": 3000' in stdout


def test_cli_default_out_is_the_cache(tmp_path: Path, monkeypatch, capsys: pytest.CaptureFixture[str]) -> None:
    monkeypatch.setenv("REDIFFUSER_DATA", str(tmp_path))
    code, _, _ = _run(["data", "generate", "maze2d-umaze-v1", "--size", "500", "--no-progress"], capsys)
    assert code == 0 and (tmp_path / "maze2d-umaze-v1-n500-s0.hdf5").is_file()
    code, _, err = _run(["data", "info", "maze2d-medium"], capsys)
    assert code == 2 and "rediffuser data generate maze2d-medium" in err


def _one_line_error(code: int, err: str) -> str:
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ")
    return lines[0]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["data", "generate", "maze2d-tiny", "--size", "10"], "maze2d-umaze-v1, maze2d-medium-v1, maze2d-large-v1"),
        (["data", "generate", "maze2d-umaze", "--size", "0"], "positive"),
        (["data", "generate", "maze2d-umaze", "--size", "-5"], "positive"),
    ],
)
def test_cli_bad_generate_requests(
    tmp_path: Path, args: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "never.hdf5"
    line = _one_line_error(*_run([*args, "--out", str(out)], capsys)[::2])
    assert message in line
    assert list(tmp_path.iterdir()) == []  # no partial file


def test_cli_unwritable_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    line = _one_line_error(
        *_run(["data", "generate", "maze2d-umaze", "--size", "10", "--out", str(blocker / "d.hdf5")], capsys)[::2]
    )
    assert "is a file, not a folder" in line
    line = _one_line_error(
        *_run(["data", "generate", "maze2d-umaze", "--size", "10", "--out", str(tmp_path)], capsys)[::2]
    )
    assert "is a folder" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a-file"]


def test_cli_info_on_bad_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = tmp_path / "notes.hdf5"
    text.write_text("hello")
    assert "not an HDF5 file" in _one_line_error(*_run(["data", "info", str(text)], capsys)[::2])
    keyless = tmp_path / "keyless.hdf5"
    with h5py.File(keyless, "w") as handle:
        handle["observations"] = np.zeros((3, 4), dtype=np.float32)
    assert "lacks the required keys" in _one_line_error(*_run(["data", "info", str(keyless)], capsys)[::2])
    assert "not found" in _one_line_error(*_run(["data", "info", str(tmp_path / "nope.hdf5")], capsys)[::2])


def test_interrupted_generation_leaves_no_file(tmp_path: Path, monkeypatch, capsys) -> None:
    from rediffuser.data import maze2d_generator

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(maze2d_generator, "_rollout", interrupted)
    out = tmp_path / "d.hdf5"
    _run(["data", "generate", "maze2d-umaze", "--size", "10", "--out", str(out), "--no-progress"], capsys)
    assert list(tmp_path.iterdir()) == []
