"""One locomotion decision step: the planning cost of every episode of a seed (lockstep) by guidance setting.

The locomotion evaluation replans at every environment step for all episodes of a seed at once (10 episodes x 64
candidates = 640 rows per model call), so this cost is the evaluation's. Measured in one process, round-robin, on
the shipped quick hopper-medium Diffuser and value (the weights do not change the cost), DPM-Solver++(2M) 5 steps:

* ``guided``: the published guide (scale 0.1, 2 gradient steps per solver step, t_stopgrad 2);
* ``scale0-with-gradients``: a guide step of 1e-30, i.e. what ``--guide-scale 0`` cost before a zero step skipped
  its gradients (the samples are the same as unguided to float32 precision);
* ``scale0``: ``--guide-scale 0`` now (no gradients; the candidates are still ranked by value);
* ``unguided``: no value model at all (the first candidate is executed);
* ``scale0-winograd``, ``scale0-compiled``, ``scale0-winograd-compiled``: ``scale0`` with ``--conv winograd``
  and / or ``--compile`` (its first call, which compiles, timed apart as ``compile_seconds``).

Each row also reports its speed-up over ``guided`` and over ``scale0``, and, for ``scale0``, that its plans equal
``unguided``'s (the Winograd rows: their largest difference from ``scale0``'s candidates).

``shrinking``: the batch an evaluation sees as episodes end (all episodes, one fewer, half), eager Winograd against
compiled Winograd: the first call at each size (the compiled planner compiles at the first size and once more, with
a dynamic batch, at the second; no later size compiles), then the best of ``--repeats`` calls, per episode.

    OMP_NUM_THREADS=1 taskset -c 0 python benchmarks/locomotion_step.py --threads 1 \
        --out benchmarks/results/locomotion_step.json
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from _common import write_result
from diffuser_speed import round_robin  # warm-up, then the best of rounds
from rediffuser.assets import shipped_checkpoint
from rediffuser.evaluation.loading import build_planner
from rediffuser.hardware import machine
from rediffuser.planning.options import GuideOptions, PlannerOptions

ENV = "hopper-medium-v2"


def observations(episodes: int, seed: int = 0) -> np.ndarray:
    """Reset states of the hopper (the first decision of each episode; later ones cost the same)."""
    import gymnasium as gym

    env = gym.make("Hopper-v4")
    states = [env.reset(seed=seed + i)[0] for i in range(episodes)]
    env.close()
    return np.stack(states).astype(np.float32)


def planners(sampler: str, steps: int, candidates: int) -> dict[str, object]:
    diffuser = shipped_checkpoint("hopper-medium-quick-diffuser")
    value = shipped_checkpoint("hopper-medium-quick-value")
    base = PlannerOptions(sampler=sampler, steps=steps, candidates=candidates)
    settings = {
        "guided": base.with_(value=value),
        "scale0-with-gradients": base.with_(value=value, guide=GuideOptions(scale=1e-30)),
        "scale0": base.with_(value=value, guide=GuideOptions(scale=0.0)),
        "unguided": base,
        "scale0-winograd": base.with_(value=value, guide=GuideOptions(scale=0.0), conv="winograd"),
        "scale0-compiled": base.with_(value=value, guide=GuideOptions(scale=0.0), compile=True),
        "scale0-winograd-compiled": base.with_(
            value=value, guide=GuideOptions(scale=0.0), conv="winograd", compile=True
        ),
    }
    shrinking_only = {  # its own compiled model, so that its first sizes compile inside ``shrinking``
        "scale0-winograd-compiled-shrinking": settings["scale0-winograd-compiled"]
    }
    return {
        name: build_planner("diffuser", diffuser, ENV, torch.device("cpu"), o)
        for name, o in {**settings, **shrinking_only}.items()
    }


def shrinking(built: dict[str, object], obs: np.ndarray, repeats: int) -> dict[str, dict[str, dict[str, float]]]:
    """Eager against compiled Winograd at the batch sizes of an evaluation whose episodes end (all, one fewer,
    half): each size's first call (compilations included) and then its best call, per episode. Dynamo's caches
    are reset first: compiled graphs are shared across instances of one module class, so the compiled planner timed
    before would otherwise hand this one its first graph (inductor's on-disk cache may still make a second run's
    compilations faster)."""
    torch._dynamo.reset()
    sizes = dict.fromkeys((len(obs), len(obs) - 1, max(1, len(obs) // 2)))
    measured: dict[str, dict[str, dict[str, float]]] = {}
    for name in ("scale0-winograd", "scale0-winograd-compiled-shrinking"):
        planner = built[name]
        measured[name] = {}
        for n in sizes:
            began = time.perf_counter()
            planner.plan(obs[:n], None, torch.Generator().manual_seed(0))
            first = time.perf_counter() - began
            best = float("inf")
            for _ in range(repeats):
                began = time.perf_counter()
                planner.plan(obs[:n], None, torch.Generator().manual_seed(0))
                best = min(best, time.perf_counter() - began)
            measured[name][str(n)] = {"first_call_seconds": first, "ms_per_episode": 1000 * best / n}
    return measured


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=10, help="episodes planned together (one lockstep call)")
    parser.add_argument("--candidates", type=int, default=64)
    parser.add_argument("--sampler", default="dpm++2m")
    parser.add_argument("--sampling-steps", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/locomotion_step.json"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    obs = observations(args.episodes)
    built = planners(args.sampler, args.sampling_steps, args.candidates)

    def call(name: str) -> Callable[[], object]:
        return lambda: built[name].plan(obs, None, torch.Generator().manual_seed(0))

    compile_seconds = {}
    timed = {name: planner for name, planner in built.items() if not name.endswith("-shrinking")}
    for name in timed:
        if name.endswith("-compiled"):  # the first call compiles
            began = time.perf_counter()
            call(name)()
            compile_seconds[name] = time.perf_counter() - began
    seconds = round_robin({name: call(name) for name in timed}, args.repeats)
    plans = {name: call(name)() for name in ("scale0", "unguided", "scale0-winograd", "scale0-winograd-compiled")}
    rows = {
        name: {
            "ms_per_step": 1000 * s,
            "speedup_over_guided": seconds["guided"] / s,
            "speedup_over_scale0": seconds["scale0"] / s,
        }
        for name, s in seconds.items()
    }
    for name, s in compile_seconds.items():
        rows[name]["compile_seconds"] = s
    pairs = zip(plans["scale0"], plans["unguided"], strict=True)
    rows["scale0"]["candidates_equal_unguided"] = all(np.array_equal(a.candidates, b.candidates) for a, b in pairs)
    for name in ("scale0-winograd", "scale0-winograd-compiled"):
        pairs = zip(plans["scale0"], plans[name], strict=True)
        rows[name]["max_candidate_difference"] = max(float(np.abs(a.candidates - b.candidates).max()) for a, b in pairs)
    rows["shrinking"] = shrinking(built, obs, args.repeats)
    for name, row in rows.items():
        if name == "shrinking":
            for label, sizes in row.items():
                print(f"shrinking {label:24s} " + "   ".join(f"{n} ep: {s['ms_per_episode']:6.1f} ms/ep "
                      f"(first call {s['first_call_seconds']:.1f} s)" for n, s in sizes.items()))  # fmt: skip
            continue
        print(
            f"{name:26s} {row['ms_per_step']:9.1f} ms   x{row['speedup_over_guided']:.2f} of guided   "
            f"x{row['speedup_over_scale0']:.2f} of scale0"
        )
    payload = {
        "setting": {
            "env": ENV,
            "episodes": args.episodes,
            "candidates": args.candidates,
            "sampler": args.sampler,
            "sampling_steps": args.sampling_steps,
            "rows_per_call": args.episodes * args.candidates,
            "repeats": args.repeats,
            "threads": args.threads,
        },
        "rows": rows,
        "machine": machine(),
        "command": "python benchmarks/locomotion_step.py "
        + f"--threads {args.threads} --episodes {args.episodes} --out {args.out}",
    }
    write_result(args.out, payload)


if __name__ == "__main__":
    main()
