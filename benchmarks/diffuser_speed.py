"""Diffuser speed: per-decision latency and training steps, every precision / compile / solver path against the
reference-numerics baseline (eager fp32 DDPM, the reference's settings) measured in the same run.

Settings (the published ones, 2-thread CPU): Maze2D umaze (H 128, T 64, (1, 4, 8), 16 candidates), Maze2D large (H
384, T 256, 16 candidates) and hopper (H 32, T 20, (1, 2, 4, 8), 64 candidates, value-guided with 2 guide steps).
Paths: ``ddpm`` (the baseline: the reference numerics, ``use_reference_kernels``), ``ddpm-fast`` (the same DDPM
with the fast kernels, the default), ``ddpm-bf16`` (autocast; measured only where the CPU computes bf16 natively,
or with ``--all-bf16``), ``ddpm-compiled`` (torch.compile, inductor; compile time reported apart;
``ddpm-winograd-compiled`` with Winograd convolutions, ``ddpm-bf16-compiled`` under autocast), ``ddim-k`` and
``dpm++2m-k`` (``-bf16`` as ``ddpm-bf16``) on the same
DDPM-trained weights; a ``-winograd`` suffix runs the same path with the denoiser's kernel-5 convolutions as
Winograd F(4, 5) (``--conv winograd``). Each path reports its latency, its speed-up over the baseline, its achieved
GFLOP/s (FLOPs counted by ``torch.utils.flop_counter``; Winograd paths are rated by the direct convolution's FLOPs,
their executed count kept apart) and the fraction of a 2048 x 2048 fp32 matrix product's GFLOP/s measured in the
same run (bf16 paths also of the bf16 product's). Paths are timed round-robin (every path once per round, the best
of ``--repeats`` rounds), so that a slow spell of a shared machine hits all of them alike.

    python benchmarks/diffuser_speed.py --out benchmarks/results/diffuser_speed.json
"""

from __future__ import annotations

import argparse
import cProfile
import io
import platform
import pstats
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

from _common import write_result
from rediffuser.config import DiffuserConfig, DiffusionConfig, ModelConfig, ValueConfig
from rediffuser.diffusion.factory import build_diffusion, build_value
from rediffuser.diffusion.gaussian import Guide
from rediffuser.diffusion.networks import parameter_count, set_conv_algorithm, use_reference_kernels
from rediffuser.hardware import compile_module, cpu_model, native_bf16
from rediffuser.training.trainer import make_adam

SETTINGS = {
    "maze2d-umaze": dict(obs=4, act=2, horizon=128, steps=64, mults=(1, 4, 8), candidates=16, fast=(16, 8, 4)),
    "maze2d-large": dict(obs=4, act=2, horizon=384, steps=256, mults=(1, 4, 8), candidates=16, fast=(16, 8)),
    "hopper": dict(obs=11, act=3, horizon=32, steps=20, mults=(1, 2, 4, 8), candidates=64, fast=(10, 5), guided=True),
}
# Reference Diffuser code on this machine kind (../shared/specs/performance.md): train step, one DDPM decision (ms).
REFERENCE_MS = {"hopper": (73.0, 585.0), "maze2d-umaze": (168.0, 2260.0), "maze2d-large": (453.0, 20900.0)}


DEVICE = torch.device("cpu")  # set by --device


def _sync() -> None:
    if DEVICE.type == "cuda":
        torch.cuda.synchronize()


def best_of(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        _sync()
        start = time.perf_counter()
        fn()
        _sync()
        times.append(time.perf_counter() - start)
    return min(times)


def round_robin(paths: dict[str, Callable[[], object]], repeats: int) -> dict[str, float]:
    """Best seconds of each path over ``repeats`` rounds that run every path once (after one warm-up each)."""
    for fn in paths.values():
        fn()
    best = dict.fromkeys(paths, float("inf"))
    for _ in range(repeats):
        for path, fn in paths.items():
            _sync()
            start = time.perf_counter()
            fn()
            _sync()
            best[path] = min(best[path], time.perf_counter() - start)
    return best


def generator(seed: int = 0) -> torch.Generator:
    """A generator on the device under test (noise is drawn where the model runs)."""
    return torch.Generator(DEVICE).manual_seed(seed)


def gemm_gflops(dtype: torch.dtype, repeats: int = 5) -> float:
    a = torch.randn(2048, 2048, dtype=dtype, device=DEVICE)
    b = torch.randn(2048, 2048, dtype=dtype, device=DEVICE)
    seconds = best_of(lambda: a @ b, repeats)
    return 2 * 2048**3 / seconds / 1e9


def conv_gflops(dtype: torch.dtype, repeats: int = 3) -> float:
    """GFLOP/s of one large kernel-5 ``conv1d`` (batch 8, 1024 -> 1024 channels, 512 steps): the rate of the
    convolution library the U-Nets run on (oneDNN on CPUs), a second roofline beside the matrix product's. On some
    CPUs the two differ by 2x (an AMD EPYC of 2026-12-24: MKL's sgemm 86 GFLOP/s on one core, oneDNN's convolution
    170), so a path's fraction of the GEMM peak can exceed 1 without any FLOP-saving trick."""
    x = torch.randn(8, 1024, 512, dtype=dtype, device=DEVICE)
    w = torch.randn(1024, 1024, 5, dtype=dtype, device=DEVICE)
    seconds = best_of(lambda: torch.nn.functional.conv1d(x, w, padding=2), repeats)
    return 2 * 8 * 1024 * 1024 * 5 * 512 / seconds / 1e9


def count_flops(fn: Callable[[], object]) -> float:
    with FlopCounterMode(display=False) as counter:
        fn()
    return float(counter.get_total_flops())


def _kind_steps(path: str) -> tuple[str, int | None]:
    """``"dpm++2m-4"`` / ``"dpm++2m-4-winograd"`` -> ``("dpm++2m", 4)``; ``"ddpm"`` / ``"ddpm-bf16"`` ->
    ``("ddpm", None)``."""
    kind, _, rest = path.partition("-")
    steps = rest.partition("-")[0]
    return kind, int(steps) if steps.isdigit() else None


def _conv(path: str) -> str:
    return "winograd" if path.endswith("-winograd") else "direct"


def build(name: str):
    s = SETTINGS[name]
    model = ModelConfig(dim=32, dim_mults=s["mults"])
    diffusion_config = DiffusionConfig(horizon=s["horizon"], n_diffusion_steps=s["steps"])
    torch.manual_seed(0)
    diffusion = build_diffusion(DiffuserConfig(model=model, diffusion=diffusion_config), s["obs"], s["act"])
    diffusion = diffusion.to(DEVICE).eval()
    guide = None
    if s.get("guided"):
        value = build_value(ValueConfig(model=model, diffusion=diffusion_config), s["obs"], s["act"])
        value = value.to(DEVICE).eval()
        guide = Guide(value=value, scale=0.1, n_guide_steps=2, t_stopgrad=2)
    conditions = {0: torch.randn(s["candidates"], s["obs"], device=DEVICE)}
    if not s.get("guided"):
        conditions[s["horizon"] - 1] = torch.randn(s["candidates"], s["obs"], device=DEVICE)
    return diffusion, guide, conditions


def measure(name: str, repeats: int, gemm: dict[str, float], all_bf16: bool, compile_paths: bool) -> dict:
    s = SETTINGS[name]
    diffusion, guide, conditions = build(name)
    repeats = 1 if s["steps"] >= 256 else repeats

    def set_reference(enabled: bool) -> None:
        use_reference_kernels(diffusion.model, enabled)
        if guide is not None:
            use_reference_kernels(guide.value.model, enabled)

    def decision(
        kind: str,
        steps: int | None,
        bf16: bool = False,
        _no_guide: bool = False,
        reference: bool = False,
        conv: str = "direct",
    ) -> Callable[[], object]:
        def run() -> object:
            set_reference(reference)
            set_conv_algorithm(diffusion.model, conv)
            with torch.autocast(DEVICE.type, dtype=torch.bfloat16, enabled=bf16):
                return diffusion.sample(
                    conditions,
                    generator(0),
                    sampler=kind,
                    steps=steps,
                    guide=None if _no_guide else guide,
                )

        return run

    paths: dict[str, Callable[[], object]] = {
        "ddpm": decision("ddpm", None, reference=True),
        "ddpm-fast": decision("ddpm", None),
        "ddpm-winograd": decision("ddpm", None, conv="winograd"),
    }
    time_bf16 = all_bf16 or native_bf16(DEVICE)
    if time_bf16:
        paths["ddpm-bf16"] = decision("ddpm", None, bf16=True)
    for steps in s["fast"]:
        paths[f"ddim-{steps}"] = decision("ddim", steps)
        paths[f"dpm++2m-{steps}"] = decision("dpm++2m", steps)
        paths[f"dpm++2m-{steps}-winograd"] = decision("dpm++2m", steps, conv="winograd")
        if time_bf16:
            paths[f"dpm++2m-{steps}-bf16"] = decision("dpm++2m", steps, bf16=True)

    def guide_flops(path: str) -> float:
        """FLOPs of the value gradients of a guided call (counted apart: the counter cannot see autograd.grad)."""
        if guide is None:
            return 0.0
        schedule = diffusion.timesteps(*_kind_steps(path))
        x = torch.randn(s["candidates"], s["horizon"], s["obs"] + s["act"], device=DEVICE, requires_grad=True)
        t = torch.full((s["candidates"],), s["steps"] - 1, dtype=torch.long, device=DEVICE)
        gradient = count_flops(lambda: guide.value(x, t).sum().backward())
        return sum(step >= guide.t_stopgrad for step in schedule) * guide.n_guide_steps * gradient

    rows: dict[str, dict] = {}
    timings = round_robin(paths, repeats)
    for path, fn in paths.items():
        if guide is not None:
            flops = count_flops(decision(*_kind_steps(path), _no_guide=True, conv=_conv(path))) + guide_flops(path)
        else:
            flops = count_flops(fn)
        seconds = timings[path]
        rows[path] = {"ms": 1000 * seconds, "gflop": flops / 1e9, "gflops_per_s": flops / seconds / 1e9}
    count_winograd_as_direct(rows)

    def compiled_row(call: Callable[[], object], began: float) -> dict:
        """Time ``call`` through the compiled forward; its first call, timed from ``began``, compiles."""
        call()
        compile_seconds = time.perf_counter() - began
        seconds = best_of(call, repeats)
        flops = rows["ddpm"]["gflop"] * 1e9
        return {
            "ms": 1000 * seconds,
            "gflop": flops / 1e9,
            "gflops_per_s": flops / seconds / 1e9,
            "compile_seconds": compile_seconds,
        }

    compile_seconds = None
    if compile_paths:
        began = time.perf_counter()
        compile_module(diffusion.model)
        if guide is not None:
            compile_module(guide.value.model)
        rows["ddpm-compiled"] = compiled_row(decision("ddpm", None), began)  # the same call, compiled
        compile_seconds = rows["ddpm-compiled"]["compile_seconds"]
        # the compiled forward again with Winograd convolutions (kernels transformed inside the graph)
        rows["ddpm-winograd-compiled"] = compiled_row(decision("ddpm", None, conv="winograd"), time.perf_counter())
        if time_bf16:  # the compiled forward again under autocast (inductor compiles a bf16 graph)
            rows["ddpm-bf16-compiled"] = compiled_row(decision("ddpm", None, bf16=True), time.perf_counter())
        diffusion, guide, conditions = build(name)  # eager again for the training step
    baseline = rows["ddpm"]["ms"]
    for path, row in rows.items():
        row["speedup_vs_baseline"] = baseline / row["ms"]
        row["fraction_of_gemm_peak"] = row["gflops_per_s"] / gemm["fp32"]
        row["fraction_of_conv_peak"] = row["gflops_per_s"] / gemm["conv_fp32"]
        if "bf16" in gemm and "-bf16" in path:
            row["fraction_of_bf16_gemm_peak"] = row["gflops_per_s"] / gemm["bf16"]

    reference_optimizer = torch.optim.Adam(diffusion.parameters(), lr=2e-4, foreach=False)  # the per-tensor loop
    trainer_optimizer = make_adam(diffusion.parameters(), 2e-4, DEVICE)  # the Trainer's (fused)
    x0 = torch.randn(32, s["horizon"], s["obs"] + s["act"], device=DEVICE)
    train_conditions = {0: x0[:, 0, s["act"] :]}
    noise = generator(0)

    def train_step(bf16: bool = False, reference: bool = False) -> Callable[[], None]:
        def run() -> None:
            set_reference(reference)
            optimizer = reference_optimizer if reference else trainer_optimizer
            with torch.autocast(DEVICE.type, dtype=torch.bfloat16, enabled=bf16):
                loss = diffusion.loss(x0, train_conditions, noise)
            optimizer.zero_grad()
            loss.float().backward()
            optimizer.step()

        return run

    diffusion.train()
    train_paths = {"fp32-reference": train_step(reference=True), "fp32": train_step()}
    if all_bf16 or native_bf16(DEVICE):
        train_paths["bf16"] = train_step(bf16=True)
    train = {path: 1000 * seconds for path, seconds in round_robin(train_paths, max(repeats, 5)).items()}
    train_compile_seconds = None
    if compile_paths:  # the Trainer's step with its forward compiled (``train --compile``); backward by AOTAutograd
        began = time.perf_counter()
        compile_module(diffusion.model)
        compiled_step = train_step()
        compiled_step()
        train_compile_seconds = time.perf_counter() - began
        train["fp32-compiled"] = 1000 * best_of(compiled_step, max(repeats, 5))
        if all_bf16 or native_bf16(DEVICE):  # compiled under autocast: ``train --compile --precision bf16``
            compiled_bf16_step = train_step(bf16=True)
            compiled_bf16_step()
            train["bf16-compiled"] = 1000 * best_of(compiled_bf16_step, max(repeats, 5))
    reference_train, reference_decision = REFERENCE_MS[name]
    return {
        "setting": name,
        "horizon": s["horizon"],
        "diffusion_steps": s["steps"],
        "dim_mults": list(s["mults"]),
        "candidates": s["candidates"],
        "guided": bool(s.get("guided")),
        "parameters": parameter_count(diffusion.model),
        "decision": rows,
        "compile_seconds": compile_seconds,
        "train_step_ms": train,
        "train_speedup_vs_reference": {k: train["fp32-reference"] / v for k, v in train.items()},
        "train_compile_seconds": train_compile_seconds,
        "reference_ms_on_an_intel_amx_day": {"train_step": reference_train, "ddpm_decision": reference_decision},
    }


def count_winograd_as_direct(rows: dict[str, dict]) -> None:
    """Winograd paths execute fewer FLOPs for the same function: keep the counted ones as ``executed_gflop`` and
    rate every path by the direct convolution's FLOPs (effective GFLOP/s), so that rows compare."""
    for path, row in rows.items():
        direct = path.removesuffix("-winograd")
        if direct != path:
            direct = "ddpm-fast" if direct == "ddpm" else direct
            row["executed_gflop"] = row["gflop"]
            row["gflop"] = rows[direct]["gflop"]
            row["gflops_per_s"] = row["gflop"] / row["ms"] * 1000


def profile_fastest(name: str, path: str) -> str:
    diffusion, guide, conditions = build(name)
    kind, steps = _kind_steps(path)
    set_conv_algorithm(diffusion.model, _conv(path))
    profiler = cProfile.Profile()
    profiler.enable()
    with torch.autocast(DEVICE.type, dtype=torch.bfloat16, enabled="-bf16" in path):
        diffusion.sample(conditions, generator(0), sampler=kind, steps=steps, guide=guide)
    profiler.disable()
    stream = io.StringIO()
    pstats.Stats(profiler, stream=stream).sort_stats("tottime").print_stats(8)
    return stream.getvalue()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/diffuser_speed.json"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=list(SETTINGS))
    parser.add_argument("--all-bf16", action="store_true", help="time bf16 even where the CPU emulates it")
    parser.add_argument("--no-compile", action="store_true", help="skip the torch.compile paths (minutes each)")
    parser.add_argument("--device", default="cpu", help="cpu or cuda[:N]")
    args = parser.parse_args()
    global DEVICE
    DEVICE = torch.device(args.device)
    torch.set_num_threads(args.threads)
    gemm = {"fp32": gemm_gflops(torch.float32), "conv_fp32": conv_gflops(torch.float32)}
    if args.all_bf16 or native_bf16(DEVICE):
        gemm["bf16"] = gemm_gflops(torch.bfloat16, repeats=1)
        gemm["conv_bf16"] = conv_gflops(torch.bfloat16, repeats=1)
    where = torch.cuda.get_device_name(DEVICE) if DEVICE.type == "cuda" else cpu_model()
    print(f"{where}, {args.threads} threads, {torch.backends.cpu.get_cpu_capability()}; GEMM 2048^2: "
          + ", ".join(f"{k} {v:.0f} GFLOP/s" for k, v in gemm.items()))  # fmt: skip
    results = []
    for name in args.settings:
        result = measure(name, args.repeats, gemm, args.all_bf16, not args.no_compile)
        results.append(result)
        print(f"\n{name} ({result['parameters']:,} parameters, {result['candidates']} candidates)")
        print(f"  {'path':20s} {'ms':>9s} {'speed-up':>9s} {'GFLOP/s':>8s} {'of GEMM':>8s} {'of conv':>8s}")
        for path, row in result["decision"].items():
            print(
                f"  {path:20s} {row['ms']:9.1f} {row['speedup_vs_baseline']:8.2f}x {row['gflops_per_s']:8.1f} "
                f"{row['fraction_of_gemm_peak']:7.0%} {row['fraction_of_conv_peak']:7.0%}"
            )
        train = ", ".join(f"{k} {v:.1f} ms" for k, v in result["train_step_ms"].items())
        print(f"  train step (batch 32): {train}; compile {result['compile_seconds']}")
    fastest = min(results[0]["decision"], key=lambda path: results[0]["decision"][path]["ms"])
    profile = profile_fastest(results[0]["setting"], fastest) if "compiled" not in fastest else ""
    payload = {
        "command": "python benchmarks/diffuser_speed.py "
        + f"--repeats {args.repeats} --threads {args.threads} --settings {' '.join(args.settings)}"
        + (" --all-bf16" if args.all_bf16 else "")
        + (" --no-compile" if args.no_compile else "")
        + (f" --device {args.device}" if args.device != "cpu" else ""),
        "machine": {
            "cpu": cpu_model(),
            "device": str(DEVICE),
            "gpu": torch.cuda.get_device_name(DEVICE) if DEVICE.type == "cuda" else None,
            "capability": torch.backends.cpu.get_cpu_capability(),
            "native_bf16": native_bf16(DEVICE),
            "platform": platform.platform(),
            "threads": args.threads,
            "torch": torch.__version__,
        },
        "gemm_gflops_per_s": gemm,
        "results": results,
        f"profile_{results[0]['setting']}_{fastest}": profile.splitlines()[:30],
    }
    write_result(args.out, payload)


if __name__ == "__main__":
    main()
