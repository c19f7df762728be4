"""Validation of the locomotion datasets made here, beside the figures we rely on for D4RL's own files.

    REDIFFUSER_DATA=... python benchmarks/locomotion_validation.py [--datasets hopper-medium-v2 ...]

For every named dataset whose behaviour actors ship (others are listed as not available), the dataset is
generated once into the cache (or reused) and summarised: transitions, complete episodes, falls, mean and spread
of the raw and normalized episode return, the behaviour snapshot(s) it came from. The D4RL figures are those of
``shared/specs/locomotion.md`` (the medium band, the reported medium-replay sizes, not confirmed from a primary
source) and are printed beside ours.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, pin_to_one_core, provenance
from rediffuser._io import write_json_atomic

D4RL_REFERENCE = {
    "source": "shared/specs/locomotion.md (D4RL's recipe; medium-replay sizes reported, not confirmed)",
    "medium_band_normalized": [35, 50],
    "medium_replay_sizes": {"hopper": 402_000, "walker2d": 302_000, "halfcheetah": 202_000},
    "medium_and_expert_size": 1_000_000,
    "medium_expert_cap": 2_000_000,
}


def summarise(name: str) -> dict:
    from rediffuser.data.episodes import episode_bounds
    from rediffuser.data.hdf5 import load_d4rl
    from rediffuser.data.registry import recipe, resolve_dataset
    from rediffuser.envs.locomotion import normalized_score

    known = recipe(name)
    began = time.perf_counter()
    path = resolve_dataset(name, progress=False)
    seconds = time.perf_counter() - began
    data = load_d4rl(path)
    bounds = episode_bounds(data.terminals, data.timeouts)
    returns = np.array([data.rewards[a:b].sum(dtype=np.float64) for a, b in bounds])
    normalized = np.asarray(normalized_score(known.env, returns))
    return {
        "dataset": name,
        "size": len(data),
        "episodes": len(bounds),
        "falls": int(data.terminals.sum()),
        "timeouts": int(data.timeouts.sum()),
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
        "normalized_mean": float(normalized.mean()),
        "normalized_std": float(normalized.std()),
        "episode_length_mean": float((bounds[:, 1] - bounds[:, 0]).mean()),
        "policy": json.loads(data.attrs.get("policy", "{}")) if "policy" in data.attrs else None,
        "snapshot_steps": json.loads(data.attrs["snapshot_steps"]) if "snapshot_steps" in data.attrs else None,
        "seconds_to_resolve": round(seconds, 1),
    }


def main() -> None:
    from rediffuser.data.registry import KNOWN_DATASETS
    from rediffuser.errors import DatasetError

    names = [name for name, r in KNOWN_DATASETS.items() if r.family == "locomotion"]
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--datasets", nargs="*", default=names)
    parser.add_argument(
        "--core",
        type=int,
        default=None,
        help="pin to one core (datasets roll out with one BLAS thread either way, as the shipped ones did)",
    )
    parser.add_argument("--out", type=Path, default=RESULTS / "locomotion_validation.json")
    args = parser.parse_args()
    cores = pin_to_one_core(args.core)
    rows, unavailable = [], {}
    for name in args.datasets:
        try:
            rows.append(summarise(name))
        except DatasetError as error:
            unavailable[name] = str(error)
            continue
        row = rows[-1]
        print(f"{name}: {row['size']:,} transitions, {row['episodes']} episodes, normalized "
              f"{row['normalized_mean']:.1f} +- {row['normalized_std']:.1f}")  # fmt: skip
    payload = {
        "command": "python benchmarks/locomotion_validation.py " + " ".join(sys.argv[1:]),
        "provenance": provenance(cores),
        "d4rl_reference": D4RL_REFERENCE,
        "datasets": rows,
        "not_available": unavailable,
    }
    write_json_atomic(args.out, payload)


if __name__ == "__main__":
    main()
