"""Diffuser speed: training steps per second and per-decision sampling latency, with parameter counts.

Settings: locomotion (hopper: H 32, T 20, dim_mults (1, 2, 4, 8), 64 candidates) and Maze2D umaze (H 128, T 64,
(1, 4, 8), 16 candidates). Samplers: DDPM over every step (the baseline, measured in the same run), DDIM with
fewer steps on the same DDPM-trained weights, and DDPM under bf16 autocast. Ratios are against the same-run DDPM
fp32 figure; the spec's reference-code timings on this machine kind are printed beside ours.

    python benchmarks/diffuser_speed.py --out benchmarks/results/diffuser_speed.json
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import platform
import pstats
import time
from pathlib import Path

import torch

from rediffuser.config import DiffuserConfig, DiffusionConfig, ModelConfig
from rediffuser.diffusion.factory import build_diffusion
from rediffuser.diffusion.networks import parameter_count

SETTINGS = {
    "hopper": dict(obs=11, act=3, horizon=32, steps=20, mults=(1, 2, 4, 8), candidates=64, ddim=(10, 5)),
    "maze2d-umaze": dict(obs=4, act=2, horizon=128, steps=64, mults=(1, 4, 8), candidates=16, ddim=(16, 8)),
}
# Reference Diffuser code on this machine kind (../shared/specs/performance.md): train step, one DDPM decision.
REFERENCE_MS = {"hopper": (73.0, 585.0), "maze2d-umaze": (168.0, 2260.0)}


def _best_of(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def measure(name: str, repeats: int) -> dict:
    s = SETTINGS[name]
    config = DiffuserConfig(
        model=ModelConfig(dim=32, dim_mults=s["mults"]),
        diffusion=DiffusionConfig(horizon=s["horizon"], n_diffusion_steps=s["steps"]),
    )
    torch.manual_seed(0)
    diffusion = build_diffusion(config, s["obs"], s["act"])
    optimizer = torch.optim.Adam(diffusion.parameters(), lr=2e-4)
    x0 = torch.randn(32, s["horizon"], s["obs"] + s["act"])
    conditions = {0: x0[:, 0, s["act"] :]}
    generator = torch.Generator().manual_seed(0)

    def train_step() -> None:
        loss = diffusion.loss(x0, conditions, generator)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()

    diffusion.train()
    train_s = _best_of(train_step, repeats)
    diffusion.eval()
    plan_conditions = {
        0: torch.randn(s["candidates"], s["obs"]),
        s["horizon"] - 1: torch.randn(s["candidates"], s["obs"]),
    }

    def sampler(kind: str, steps: int | None, bf16: bool = False):
        def run() -> None:
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                diffusion.sample(plan_conditions, torch.Generator().manual_seed(0), sampler=kind, steps=steps)

        return run

    rows = {"ddpm": _best_of(sampler("ddpm", None), repeats)}
    for steps in s["ddim"]:
        rows[f"ddim-{steps}"] = _best_of(sampler("ddim", steps), repeats)
    rows["ddpm-bf16"] = _best_of(sampler("ddpm", None, bf16=True), repeats)
    reference_train, reference_decision = REFERENCE_MS[name]
    return {
        "setting": name,
        "horizon": s["horizon"],
        "diffusion_steps": s["steps"],
        "dim_mults": list(s["mults"]),
        "candidates": s["candidates"],
        "parameters": parameter_count(diffusion.model),
        "train_step_ms": 1000 * train_s,
        "train_steps_per_s": 1.0 / train_s,
        "reference_train_step_ms": reference_train,
        "decision_ms": {k: 1000 * v for k, v in rows.items()},
        "speedup_vs_ddpm": {k: rows["ddpm"] / v for k, v in rows.items()},
        "reference_ddpm_decision_ms": reference_decision,
    }


def profile_once(name: str) -> str:
    s = SETTINGS[name]
    config = DiffuserConfig(
        model=ModelConfig(dim=32, dim_mults=s["mults"]),
        diffusion=DiffusionConfig(horizon=s["horizon"], n_diffusion_steps=s["steps"]),
    )
    diffusion = build_diffusion(config, s["obs"], s["act"]).eval()
    conditions = {0: torch.randn(s["candidates"], s["obs"])}
    profiler = cProfile.Profile()
    profiler.enable()
    diffusion.sample(conditions, torch.Generator().manual_seed(0))
    profiler.disable()
    stream = io.StringIO()
    pstats.Stats(profiler, stream=stream).sort_stats("tottime").print_stats(6)
    return stream.getvalue()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/diffuser_speed.json"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    results = [measure(name, args.repeats) for name in SETTINGS]
    print(
        f"{'setting':14s} {'params':>9s} {'train ms':>9s} (ref) "
        + " ".join(f"{k:>10s}" for k in results[0]["decision_ms"])
    )
    for r in results:
        cells = " ".join(f"{v:8.0f}ms" for v in r["decision_ms"].values())
        print(
            f"{r['setting']:14s} {r['parameters']:9d} {r['train_step_ms']:9.1f} "
            f"({r['reference_train_step_ms']:.0f}) {cells}"
        )
        ratios = " ".join(f"{k}={v:.2f}x" for k, v in r["speedup_vs_ddpm"].items())
        print(
            f"{'':14s} speed-up vs same-run DDPM: {ratios}; "
            f"reference DDPM decision {r['reference_ddpm_decision_ms']:.0f} ms"
        )
    profile = profile_once("maze2d-umaze")
    print(profile)
    payload = {
        "command": f"python benchmarks/diffuser_speed.py --repeats {args.repeats} --threads {args.threads}",
        "machine": {
            "platform": platform.platform(),
            "processor": platform.processor(),
            "threads": args.threads,
            "torch": torch.__version__,
        },
        "results": results,
        "profile_top_functions_umaze_ddpm": profile.splitlines()[:30],
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(payload, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
