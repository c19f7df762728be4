"""HDF5 I/O, episode splitting, normalizers and window datasets."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from rediffuser.data.episodes import episode_bounds, leave_goal_timeouts
from rediffuser.data.hdf5 import OfflineDataset, load_d4rl, save_d4rl
from rediffuser.data.normalizers import GaussianNormalizer, LimitsNormalizer, normalizer_from_dict
from rediffuser.data.windows import WindowDataset, discounted_returns
from rediffuser.errors import ConfigError, DatasetError

from synthetic import locomotion_like, straight_paths


def _write_d4rl_like(path, n=50, rewards_shape=(50, 1), dtype=np.float64):
    """A file shaped like a real ~/.d4rl/datasets/hopper_medium-v2.hdf5 (extra groups, (N, 1) rewards, float64)."""
    rng = np.random.default_rng(0)
    with h5py.File(path, "w") as f:
        f.create_dataset("observations", data=rng.normal(size=(n, 11)).astype(dtype), compression="gzip")
        f.create_dataset("next_observations", data=rng.normal(size=(n, 11)).astype(dtype))
        f.create_dataset("actions", data=rng.uniform(-1, 1, size=(n, 3)).astype(dtype))
        f.create_dataset("rewards", data=rng.normal(size=rewards_shape).astype(dtype))
        terminals = np.zeros(n, bool)
        terminals[19] = True
        timeouts = np.zeros(n, bool)
        timeouts[39] = True
        f.create_dataset("terminals", data=terminals)
        f.create_dataset("timeouts", data=timeouts)
        f.create_dataset("infos/action_log_probs", data=rng.normal(size=n))
        f.create_dataset("infos/qpos", data=rng.normal(size=(n, 6)))
        f.create_dataset("metadata/algorithm", data=np.bytes_("SAC"))
        f.create_dataset("metadata/policy/fc0/weight", data=rng.normal(size=(4, 4)))


def test_real_d4rl_layout_loads_unchanged(tmp_path):
    path = tmp_path / "hopper_medium-v2.hdf5"
    _write_d4rl_like(path)
    data = load_d4rl(path)
    assert data.observations.dtype == np.float32 and data.observations.shape == (50, 11)
    assert data.rewards.shape == (50,)
    assert data.next_observations is not None and data.next_observations.shape == (50, 11)
    assert set(data.infos) == {"action_log_probs", "qpos"}
    bounds = episode_bounds(data.terminals, data.timeouts)
    np.testing.assert_array_equal(bounds, [[0, 20], [20, 40]])  # trailing 10 steps dropped


def test_round_trip(tmp_path):
    data = locomotion_like()
    data.attrs["seed"] = 3
    data.infos["goal"] = np.arange(len(data) * 2, dtype=np.float32).reshape(-1, 2)
    path = save_d4rl(tmp_path / "sub" / "x.hdf5", data)
    again = load_d4rl(path)
    for name in ("observations", "actions", "rewards", "terminals", "timeouts"):
        np.testing.assert_array_equal(getattr(again, name), getattr(data, name))
    np.testing.assert_array_equal(again.infos["goal"], data.infos["goal"])
    assert again.attrs["seed"] == 3
    assert again.fingerprint() == data.fingerprint()
    assert [p.name for p in path.parent.iterdir()] == ["x.hdf5"]  # no temporary file left


def test_fingerprint_changes_with_content():
    data = locomotion_like()
    other = locomotion_like(seed=1)
    assert data.fingerprint() != other.fingerprint()


@pytest.mark.parametrize(
    "corrupt",
    ["not_hdf5", "truncated", "missing_key", "nan", "wrong_rows", "missing_file"],
)
def test_bad_files_give_clear_errors(tmp_path, corrupt):
    path = tmp_path / "bad.hdf5"
    if corrupt == "not_hdf5":
        path.write_bytes(b"this is not an hdf5 file" * 10)
        expected = "not an HDF5 file"
    elif corrupt == "truncated":
        save_d4rl(path, locomotion_like(n_episodes=40))
        blob = path.read_bytes()
        path.write_bytes(blob[: len(blob) // 2])
        expected = "corrupt"
    elif corrupt == "missing_key":
        _write_d4rl_like(path)
        with h5py.File(path, "a") as f:
            del f["timeouts"]
        expected = r"lacks the required keys \[.timeouts.\]"
    elif corrupt == "nan":
        _write_d4rl_like(path)
        with h5py.File(path, "a") as f:
            obs = f["observations"][()]
            obs[3, 2] = np.nan
            f["observations"][...] = obs
        expected = "NaN"
    elif corrupt == "wrong_rows":
        _write_d4rl_like(path)
        with h5py.File(path, "a") as f:
            del f["actions"]
            f.create_dataset("actions", data=np.zeros((49, 3)))
        expected = "has 49 rows but observations have 50"
    else:
        expected = "not found"
    with pytest.raises(DatasetError, match=expected) as info:
        load_d4rl(path)
    assert "\n" not in str(info.value)


def test_unwritable_out_is_a_clear_error(tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    with pytest.raises(DatasetError, match="cannot write"):
        save_d4rl(blocker / "x.hdf5", locomotion_like())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_normalizers_fit_round_trip_and_serialise():
    rng = np.random.default_rng(0)
    x = rng.normal(3.0, 2.0, size=(1000, 3))
    for cls in (GaussianNormalizer, LimitsNormalizer):
        normalizer = cls.fit(x)
        y = normalizer.normalize(x)
        np.testing.assert_allclose(normalizer.unnormalize(y), x, atol=1e-5)
        assert normalizer_from_dict(normalizer.to_dict()) == normalizer
    limits = LimitsNormalizer.fit(x).normalize(x)
    np.testing.assert_allclose(limits.min(axis=0), -1.0, rtol=1e-6)
    np.testing.assert_allclose(limits.max(axis=0), 1.0, rtol=1e-6)
    gauss = GaussianNormalizer.fit(x).normalize(x)
    np.testing.assert_allclose(gauss.mean(axis=0), 0.0, atol=1e-6)
    with pytest.raises(ConfigError, match="NaN"):
        GaussianNormalizer.fit(np.array([[np.nan, 1.0]]))


def test_normalizer_ignores_padding_and_partial_episode():
    data = locomotion_like()
    windows = WindowDataset(data, horizon=8, kind="padded", normalizer="limits")
    real = np.concatenate([np.arange(s, e) for s, e in episode_bounds(data.terminals, data.timeouts)])
    rows = np.concatenate([data.actions, data.observations], axis=1)[real]
    np.testing.assert_allclose(windows.normalizer.shift, (rows.max(0) + rows.min(0)) / 2, rtol=1e-6)
    assert windows.rows[real].max() <= 1.0 + 1e-6


def test_padded_windows_run_past_the_episode_end_with_padding():
    data = locomotion_like(obs_dim=5, act_dim=2)
    windows = WindowDataset(data, horizon=8, kind="padded")
    bounds = episode_bounds(data.terminals, data.timeouts)
    lengths = bounds[:, 1] - bounds[:, 0]
    assert len(windows) == int((lengths - 1).sum())  # the reference: starts 0 .. min(L - 1, 1000 - H) - 1
    capped = WindowDataset(data, horizon=8, kind="padded", max_path_length=40)
    assert len(capped) == int(np.minimum(lengths - 1, 40 - 8).sum()) < len(windows)
    last = int(np.flatnonzero(windows.starts == bounds[0, 1] - 2)[0])  # two real steps, six padded
    batch = windows.windows(np.array([last]))
    assert batch.trajectories.shape == (1, 8, 7)
    np.testing.assert_allclose(batch.trajectories[0, 2:].numpy(), np.repeat(windows.pad_row[None], 6, 0))
    np.testing.assert_array_equal(batch.conditions[0][0].numpy(), batch.trajectories[0, 0, 2:].numpy())
    assert set(batch.conditions) == {0}


def test_goal_windows_stay_inside_paths_and_condition_on_both_ends():
    data = straight_paths(n_paths=5, length=20)
    windows = WindowDataset(data, horizon=16, kind="goal", normalizer="limits")
    assert len(windows) == 5 * (20 - 16 + 1)
    batch = windows.sample(32, np.random.default_rng(0))
    assert set(batch.conditions) == {0, 15}
    np.testing.assert_array_equal(batch.conditions[15].numpy(), batch.trajectories[:, 15, 2:].numpy())
    with pytest.raises(DatasetError, match="long enough"):
        WindowDataset(data, horizon=32, kind="goal")


def test_max_start_keeps_only_windows_that_start_near_a_demonstrations_start():
    data = straight_paths(n_paths=5, length=20)
    windows = WindowDataset(data, horizon=8, kind="ends", normalizer="limits", max_start=3)
    assert len(windows) == 5 * 4  # starts 0..3 of each path (every start: 13 per path)
    bounds = episode_bounds(data.terminals, data.timeouts)
    np.testing.assert_array_equal(windows.starts, (bounds[:, :1] + np.arange(4)).ravel())
    assert len(WindowDataset(data, horizon=8, kind="ends", max_start=100)) == 5 * 13  # capped by the path
    with pytest.raises(ConfigError, match="max_start"):
        WindowDataset(data, horizon=8, kind="ends", max_start=-1)


def test_min_episode_length_drops_the_windows_of_short_episodes_and_keeps_the_normalizer():
    data = locomotion_like()  # episodes of 20-40 steps
    every = WindowDataset(data, horizon=4, kind="padded", with_values=True)
    lengths = np.diff(every.bounds, axis=1)[:, 0]
    threshold = int(np.median(lengths))
    kept = WindowDataset(data, horizon=4, kind="padded", with_values=True, min_episode_length=threshold)
    long_starts = np.concatenate([np.arange(s, e - 1) for s, e in every.bounds if e - s >= threshold])
    np.testing.assert_array_equal(kept.starts, long_starts)  # every window of a long episode, none of a short one
    assert 0 < len(kept) < len(every)
    assert kept.normalizer.to_dict() == every.normalizer.to_dict()  # fitted on every step: one normalizer for both
    np.testing.assert_array_equal(kept.values, every.values[np.isin(every.starts, kept.starts)])
    with pytest.raises(DatasetError, match=r"lower data\.min_episode_length"):
        WindowDataset(data, horizon=4, kind="padded", min_episode_length=int(lengths.max()) + 1)
    with pytest.raises(ConfigError, match="min_episode_length must be at least 1"):
        WindowDataset(data, horizon=4, min_episode_length=0)


def test_first_windows_condition_on_the_first_state_only():
    data = straight_paths(n_paths=5, length=20)
    windows = WindowDataset(data, horizon=8, kind="first", normalizer="limits")
    assert len(windows) == 5 * 13  # every window inside a path, as "ends"
    batch = windows.sample(16, np.random.default_rng(0))
    assert set(batch.conditions) == {0}
    assert not batch.conditions[0].isnan().any()
    np.testing.assert_array_equal(batch.conditions[0].numpy(), batch.trajectories[:, 0, 2:].numpy())


def test_value_targets_are_discounted_returns_to_the_episode_end_with_termination_penalty():
    data = locomotion_like()
    gamma = 0.9
    windows = WindowDataset(data, horizon=4, kind="padded", with_values=True, discount=gamma)
    bounds = episode_bounds(data.terminals, data.timeouts)
    for episode, (start, end) in enumerate(bounds[:2]):
        rewards = data.rewards[start:end].astype(np.float64).copy()
        if data.terminals[end - 1]:
            rewards[-1] -= 100.0
        expected = sum(gamma**k * r for k, r in enumerate(rewards))
        index = int(np.flatnonzero(windows.starts == start)[0])
        assert windows.values[index] == pytest.approx(expected, rel=1e-5), episode
    np.testing.assert_allclose(discounted_returns(np.ones(3), np.array([[0, 3]]), 0.5), [1.75, 1.5, 1.0])


def test_leave_goal_resegmentation():
    obs = np.zeros((6, 4), np.float32)
    obs[:, 0] = [3.0, 1.2, 1.0, 2.0, 1.0, 3.0]
    timeouts = leave_goal_timeouts(obs, np.array([1.0, 0.0]))
    np.testing.assert_array_equal(timeouts, [False, False, True, False, True, False])


def test_dataset_validation_in_memory():
    data = locomotion_like()
    with pytest.raises(DatasetError, match="rows"):
        OfflineDataset(data.observations, data.actions[:-1], data.rewards, data.terminals, data.timeouts)
