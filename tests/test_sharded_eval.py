"""Episodes with their own random streams: results that do not depend on the batch or on the number of ranks, and
``torchrun ... eval`` sharding a seed's episodes over 2 gloo processes into the single process's JSON."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from rediffuser.evaluation.harness import merge_shards, rollout_seed, shard
from rediffuser.evaluation.loading import build_planner
from rediffuser.planning.options import PlannerOptions
from rediffuser.randomness import EpisodeStreams, StreamView, normal, stream_seed
from rediffuser.tasks import get_task
from tiny_models import train_tiny_umaze

ENV = "maze2d-umaze-v1"


@pytest.fixture(scope="module")
def umaze_run(tmp_path_factory):
    return train_tiny_umaze(tmp_path_factory.mktemp("umaze"), steps=30)


def test_streams_draw_each_episodes_block_from_its_own_generator():
    streams = EpisodeStreams(seed=3, episodes=range(4))
    together = normal((8, 5), streams.view([0, 1, 2, 3]))  # two rows per episode
    alone = normal((2, 5), EpisodeStreams(seed=3, episodes=[2]).view([0]))
    assert torch.equal(together[4:6], alone)  # episode 2's rows do not depend on the others
    assert stream_seed(3, 2) != stream_seed(2, 3) and stream_seed(0, 0) != stream_seed(0, 1)
    with pytest.raises(Exception, match="cannot be split among 3 episodes"):
        normal((4, 5), streams.view([0, 1, 2]))
    assert isinstance(streams.view([1]).subset([0]), StreamView)


@pytest.mark.parametrize("planner_name", ["diffuser", "rediffuser"])
def test_an_episode_plans_the_same_in_any_batch(umaze_run, planner_name, tmp_path):
    options = PlannerOptions(sampler="ddim", steps=2, candidates=2, samples_per_horizon=2)
    if planner_name == "rediffuser":
        from rediffuser.confidence import confidence_preset, train_confidence
        from rediffuser.confidence.identity import diffuser_identity
        from rediffuser.training.runs import load_diffusion_model
        from tiny_models import straight_decisions

        decisions = straight_decisions()
        decisions.source = diffuser_identity(*load_diffusion_model(umaze_run))
        train_confidence(decisions, confidence_preset("tiny"), tmp_path / "conf", "cpu", progress=False)
        options = options.with_(confidence=tmp_path / "conf" / "checkpoint")
    planner = build_planner(planner_name, umaze_run, ENV, torch.device("cpu"), options)
    task = get_task("maze2d-umaze")
    whole, _, _ = rollout_seed(planner, task, ENV, 5, seed=1)
    shards = [shard(5, rank, 2) for rank in (0, 1)]
    parts = [rollout_seed(planner, task, ENV, n, seed=1, first=first)[0] for first, n in shards]
    merged = merge_shards([(parts[0], 3), (parts[1], 2)])
    for key in ("normalized_scores", "raw_returns", "success", "final_distance", "plan_horizons"):
        assert merged[key] == whole[key], key
    assert merged["success_rate"] == pytest.approx(whole["success_rate"])
    assert merged["timing"]["decisions"] == whole["timing"]["decisions"] == 5


def test_shards_cover_every_episode_once():
    for episodes in (1, 5, 10):
        for world in range(1, min(episodes, 4) + 1):
            ranges = [shard(episodes, rank, world) for rank in range(world)]
            covered = [k for first, n in ranges for k in range(first, first + n)]
            assert covered == list(range(episodes)) and max(n for _, n in ranges) - min(n for _, n in ranges) <= 1


def _eval(umaze_run, tmp_path, processes, out):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "REDIFFUSER_DIST_TIMEOUT": "60"}
    launcher = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", str(processes)]
    command = [*launcher, "-m", "rediffuser", "eval", "--checkpoint", str(umaze_run), "--env", ENV, "--episodes", "5",
               "--seeds", "0", "--seeds", "1", "--sampler", "ddim", "--sampling-steps", "2", "--out", str(out),
               "--no-plot", "--no-progress", "--device", "cpu"]  # fmt: skip
    return subprocess.run(command, capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path)


def _comparable(payload: dict) -> dict:
    payload = {k: v for k, v in payload.items() if k not in ("timing", "command", "machine", "ranks")}
    payload["per_seed"] = [{k: v for k, v in seed.items() if k != "timing"} for seed in payload["per_seed"]]
    return payload


def test_torchrun_eval_shards_episodes_into_the_single_process_json(umaze_run, tmp_path):
    one = _eval(umaze_run, tmp_path, 1, tmp_path / "one.json")
    two = _eval(umaze_run, tmp_path, 2, tmp_path / "two.json")
    assert one.returncode == 0 and two.returncode == 0, one.stderr[-2000:] + two.stderr[-2000:]
    assert two.stdout.count("wrote") == 1  # rank 0 alone writes and reports
    single, sharded = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("one", "two"))
    assert sharded["ranks"] == 2 and sharded["per_seed"][0]["timing"]["ranks"] == 2
    for shard_seed, single_seed in zip(_comparable(sharded)["per_seed"], _comparable(single)["per_seed"], strict=True):
        assert shard_seed.keys() == single_seed.keys()
        for key, value in single_seed.items():  # per-episode lists exactly; means over episodes up to rounding
            assert shard_seed[key] == (pytest.approx(value) if isinstance(value, float) else value), key
    assert sharded["overall"] == pytest.approx(single["overall"])
    assert np.isclose(sharded["overall"]["mean"], single["overall"]["mean"])


def test_a_missing_rank_ends_with_a_clear_error_not_a_hang(umaze_run, tmp_path):
    import socket

    with socket.socket() as probe:  # a free port for the rendezvous
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = {**os.environ, "WORLD_SIZE": "2", "RANK": "0", "LOCAL_RANK": "0", "MASTER_ADDR": "127.0.0.1",
           "MASTER_PORT": str(port), "REDIFFUSER_DIST_TIMEOUT": "3", "OMP_NUM_THREADS": "1"}  # fmt: skip
    command = [sys.executable, "-m", "rediffuser", "eval", "--checkpoint", str(umaze_run), "--env", ENV,
               "--episodes", "2", "--out", str(tmp_path / "r.json"), "--no-progress", "--device", "cpu"]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, env=env, timeout=120, cwd=tmp_path)
    assert done.returncode == 2, done.stderr[-1500:]
    assert "rank 0: the process group did not form within 3 s" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "r.json").exists()


def test_a_rank_that_dies_after_the_group_formed_ends_the_others_with_one_line(umaze_run, tmp_path):
    import socket

    with socket.socket() as probe:  # a free port for the rendezvous
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    base = {**os.environ, "WORLD_SIZE": "2", "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": str(port),
            "REDIFFUSER_DIST_TIMEOUT": "60", "OMP_NUM_THREADS": "1"}  # fmt: skip
    command = [sys.executable, "-m", "rediffuser", "eval", "--env", ENV, "--episodes", "2", "--sampler", "ddim",
               "--sampling-steps", "2", "--out", str(tmp_path / "r.json"), "--no-progress",
               "--device", "cpu"]  # fmt: skip
    ranks = [  # rank 1 joins the group, then fails on its checkpoint: rank 0 is left waiting for its episodes
        subprocess.Popen([*command, "--checkpoint", str(checkpoint)],
                         env={**base, "RANK": str(r), "LOCAL_RANK": str(r)},
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
        for r, checkpoint in enumerate([umaze_run, tmp_path / "no-such-run"])
    ]  # fmt: skip
    (_, zero_err), (_, one_err) = (rank.communicate(timeout=180) for rank in ranks)
    assert ranks[1].returncode == 2 and "no-such-run" in one_err
    assert ranks[0].returncode == 2, zero_err[-1500:]
    assert "rank 0: the episode results were not gathered" in zero_err and "Traceback" not in zero_err
    assert not (tmp_path / "r.json").exists()


def test_a_command_destroys_its_process_group_before_the_interpreter_exits(tmp_path, capsys):
    """Left to interpreter teardown, gloo's worker threads can abort a rank with SIGABRT after a successful run."""
    from rediffuser.cli import main

    store = torch.distributed.FileStore(str(tmp_path / "store"), 1)
    torch.distributed.init_process_group("gloo", store=store, rank=0, world_size=1)
    try:
        main(["data", "--help"])
        assert not torch.distributed.is_initialized()
    finally:
        if torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()
    assert "Usage" in capsys.readouterr().out
