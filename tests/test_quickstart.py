"""The main job with the shipped checkpoint (a few episodes) and the shipped checkpoint itself."""

from __future__ import annotations

import json

import torch

import rediffuser.cli.quickstart as quickstart
from rediffuser.assets import shipped_checkpoint
from rediffuser.cli import main
from rediffuser.training.checkpoint import load_checkpoint
from rediffuser.training.runs import load_diffusion_model


def test_shipped_confidence_model_belongs_to_the_shipped_diffuser():
    from rediffuser.confidence import load_confidence_model
    from rediffuser.confidence.identity import diffuser_identity

    horizons = {"umaze": 128, "medium": 256, "large": 384}
    shipped = [maze for maze in quickstart.MAZES if quickstart.shipped_maze_models(maze) is not None]
    assert "umaze" in shipped
    for maze in shipped:
        diffuser, confidence_dir = quickstart.shipped_maze_models(maze)
        model, meta = load_diffusion_model(diffuser)
        assert meta["task"] == f"maze2d-{maze}" and model.horizon == horizons[maze]
        confidence = load_confidence_model(confidence_dir, task=f"maze2d-{maze}", source=diffuser_identity(model))
        assert confidence.length == horizons[maze]
        assert (diffuser / "README.md").exists() and (confidence_dir / "README.md").exists()


def test_shipped_checkpoint_describes_itself_and_loads():
    folder = shipped_checkpoint("maze2d-umaze-quick-diffuser")
    checkpoint = load_checkpoint(folder)
    assert checkpoint.kind == "diffuser" and checkpoint.meta["task"] == "maze2d-umaze"
    assert checkpoint.meta["dataset"]["name"] == "maze2d-umaze-v1" and checkpoint.meta["step"] == 25_000
    assert all(key.startswith("ema.") for key in checkpoint.weights)  # planning copy only
    model, _ = load_diffusion_model(folder)
    assert model.horizon == 128 and model.n_timesteps == 64
    assert (folder / "README.md").exists()
    plans = model.sample(
        {0: torch.zeros(2, 4), 127: torch.zeros(2, 4)}, torch.Generator().manual_seed(0), sampler="ddim", steps=2
    )
    assert plans.trajectories.shape == (2, 128, 6)


def test_quickstart_with_the_shipped_checkpoint_is_eval_on_the_same_episodes(tmp_path, monkeypatch, capsys):
    """The quickstart's two results are what ``rediffuser eval`` gives for the shipped models on the same seeds
    with the quickstart's defaults (DPM-Solver++(2M) 4, ``--conv auto``, ``--precision auto``)."""
    monkeypatch.setattr(quickstart, "resolve_dataset", lambda name, progress=True: "x.hdf5")  # planning needs no data
    out = tmp_path / "qs"
    main(["quickstart", "--episodes", "2", "--seeds", "0", "--out", str(out), "--no-progress"])
    printed = capsys.readouterr().out
    common = ["--env", "maze2d-umaze-v1", "--episodes", "2", "--seeds", "0", "--sampler", "dpm++2m"]
    common += ["--sampling-steps", "4", "--conv", "auto", "--precision", "auto", "--no-progress", "--no-plot"]
    diffuser = shipped_checkpoint("maze2d-umaze-quick-diffuser")
    confidence = shipped_checkpoint("maze2d-umaze-quick-confidence")
    main(["eval", "--checkpoint", str(diffuser), *common, "--out", str(tmp_path / "d.json")])
    rediffuser = ["eval", "--checkpoint", str(diffuser), "--planner", "rediffuser", "--confidence", str(confidence)]
    main([*rediffuser, *common, "--out", str(tmp_path / "r.json")])
    for name, direct in (("diffuser", "d.json"), ("rediffuser", "r.json")):
        mine = json.loads((out / f"{name}.json").read_text())["per_seed"][0]
        theirs = json.loads((tmp_path / direct).read_text())["per_seed"][0]
        assert mine["raw_returns"] == theirs["raw_returns"] and mine["targets"] == theirs["targets"]
        assert mine["confidences"] == theirs["confidences"]
    result = json.loads((out / "diffuser.json").read_text())
    assert result["checkpoint"].endswith("maze2d-umaze-quick-diffuser") and result["episodes"] == 2
    paired = json.loads((out / "rediffuser.json").read_text())
    assert all(c <= 0 for c in paired["per_seed"][0]["confidences"])
    assert (out / "diffuser.png").exists() and (out / "rediffuser.png").exists()
    gain = paired["overall"]["mean"] - result["overall"]["mean"]
    assert "quickstart" in printed and f"ReDiffuser - Diffuser: {gain:+.1f}" in printed


def test_every_maze_names_its_env_and_task_and_only_shipped_mazes_have_models():
    assert quickstart.maze_names("large") == ("maze2d-large-v1", "maze2d-large")
    diffuser, confidence = quickstart.shipped_maze_models("umaze")
    assert diffuser == shipped_checkpoint("maze2d-umaze-quick-diffuser")
    assert confidence == shipped_checkpoint("maze2d-umaze-quick-confidence")
    shipped = {maze for maze in quickstart.MAZES if quickstart.shipped_maze_models(maze) is not None}
    assert shipped == {maze for maze in quickstart.MAZES if f"maze2d-{maze}-quick-diffuser" in quickstart.SHIPPED}
