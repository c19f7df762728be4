"""How precisely 3 seeds x 10 episodes measure issue 14's reliability claim (a smaller spread across seeds).

The claim compares the standard deviation of the per-seed means (``std_across_seeds``, ddof 1) of ReDiffuser and
the Diffuser, averaged over the nine datasets. With three seeds that standard deviation rests on two degrees of
freedom per dataset, so the question comes first: how large would a real difference have to be for this protocol
to see it? Three measurements, all from the committed paired episodes (seed ``s``, episode ``i`` of the two planners
start from the same reset state):

* ``observed``: the nine-dataset mean spread of each planner and their difference (ReDiffuser - Diffuser; < 0 is
  the claim).
* ``bootstrap``: resample the episodes of every seed with replacement (the same indices for both planners, which
  keeps the pairing), recompute the seed means, spreads and the nine-dataset difference; its 2.5-97.5 percentiles.
* ``sign_flip``: under "the planners are equally reliable" swapping the two planners' scores within a pair changes
  nothing; flip each pair at random and recompute the difference: the share of flips with a difference at least as
  negative as the observed one (one-sided p for the claim) and at least as large in size (two-sided). This is
  ``rediffuser.evaluation.results.spread_difference_test``, which every locomotion experiment's ``totals`` now
  carries (``spread_test``).
* ``seeds_needed``: the standard deviation of the difference when ``n`` seeds of 10 episodes are drawn from each
  dataset's 30 pairs (pseudo-seeds, pairs drawn with replacement), for n = 3, 5, 10, 20, beside the paper's
  Table 3 difference (its ± columns, ReDiffuser - Diffuser, averaged over the nine).

    python results/locomotion/spread_test.py                     # experiment-quick: the table, spread-test.json / .png
    python results/locomotion/spread_test.py --experiment results/locomotion/experiment-quick-elite-8
    python results/locomotion/spread_test.py --seeds 0 1 2 3 4       # the datasets with five seeds: its own file
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from rediffuser._io import write_json_atomic
from rediffuser.evaluation.plots import pyplot, save_figure
from rediffuser.evaluation.results import spread_difference_test

HERE = Path(__file__).parent
# Table 3's ± after Diffuser and ReDiffuser (the paper), per dataset
PUBLISHED_SPREAD = {
    "halfcheetah-medium-expert-v2": (5.2, 3.1),
    "hopper-medium-expert-v2": (12.0, 9.4),
    "walker2d-medium-expert-v2": (4.8, 1.4),
    "halfcheetah-medium-v2": (0.5, 0.7),
    "hopper-medium-v2": (12.9, 6.0),
    "walker2d-medium-v2": (1.7, 2.3),
    "halfcheetah-medium-replay-v2": (2.8, 1.7),
    "hopper-medium-replay-v2": (1.4, 1.7),
    "walker2d-medium-replay-v2": (13.2, 10.7),
}
PLANNERS = ("diffuser", "rediffuser")


def paired_scores(folder: Path, seeds: list[int]) -> dict[str, np.ndarray]:
    """``{dataset: [planner, seed, episode]}`` normalized scores of every dataset of ``folder`` that has ``seeds``."""
    out = {}
    for dataset_folder in sorted(p for p in folder.iterdir() if p.is_dir()):
        seed_files = [dataset_folder / f"seed{s}.json" for s in seeds]
        if not all(f.exists() for f in seed_files):
            continue
        files = [json.loads(f.read_text()) for f in seed_files]
        out[dataset_folder.name] = np.array(
            [[f["variants"][p]["normalized_scores"] for f in files] for p in PLANNERS], dtype=np.float64
        )
    if not out:
        raise SystemExit(f"{folder}: no dataset folder with the seed files of seeds {seeds}")
    return out


def spread(scores: np.ndarray) -> np.ndarray:
    """Standard deviation (ddof 1) of the seed means, per planner, for ``[..., planner, seed, episode]``."""
    return scores.mean(axis=-1).std(axis=-1, ddof=1)


def mean_difference(per_dataset: list[np.ndarray]) -> float:
    """The nine-dataset mean of spread(ReDiffuser) - spread(Diffuser)."""
    return float(np.mean([spread(s)[1] - spread(s)[0] for s in per_dataset]))


def bootstrap(data: dict[str, np.ndarray], rng: np.random.Generator, rounds: int) -> np.ndarray:
    """Differences with every seed's episodes resampled (same indices for both planners)."""
    draws = np.empty(rounds)
    for r in range(rounds):
        resampled = []
        for s in data.values():
            idx = rng.integers(0, s.shape[2], size=s.shape[1:])  # [seed, episode]
            resampled.append(np.take_along_axis(s, idx[None], axis=2))
        draws[r] = mean_difference(resampled)
    return draws


def pseudo_seed_spread(data: dict[str, np.ndarray], rng: np.random.Generator, seeds: int, rounds: int) -> float:
    """Standard deviation of the difference when ``seeds`` seeds of as many episodes are drawn from all pairs."""
    draws = np.empty(rounds)
    for r in range(rounds):
        drawn = []
        for s in data.values():
            pairs = s.reshape(2, -1)
            idx = rng.integers(0, pairs.shape[1], size=(seeds, s.shape[2]))
            drawn.append(pairs[:, idx])
        draws[r] = mean_difference(drawn)
    return float(draws.std(ddof=1))


def plot(out: Path, boot: np.ndarray, observed: float, published: float | None, needed: dict[int, float]) -> None:
    """Left: the bootstrap distribution of the difference, the observed one and the paper's. Right: the difference's
    standard deviation against seeds per dataset, beside the size of the paper's difference."""
    plt = pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 3.6))
    left.hist(boot, bins=60, color="0.7")
    left.axvline(observed, color="C3", label=f"observed {observed:+.2f}")
    left.axvline(0.0, color="k", lw=0.8)
    if published is not None:
        left.axvline(published, color="C0", ls="--", label=f"paper {published:+.2f}")
    left.set_xlabel("mean spread, ReDiffuser - Diffuser (resampled episodes)")
    left.legend(fontsize=8)
    seeds = sorted(needed)
    right.plot(seeds, [needed[n] for n in seeds], "o-", color="C3", label="sd of the difference")
    if published is not None:
        right.axhline(abs(published) / 2, color="C0", ls="--", label="half the paper's difference (2 sd)")
    right.set_xlabel("seeds x 10 episodes per dataset")
    right.set_xscale("log")
    right.minorticks_off()
    right.set_xticks(seeds, [str(n) for n in seeds])
    right.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--experiment", type=Path, default=HERE / "experiment-quick")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2], help="evaluation seeds (at least two)")
    parser.add_argument("--rounds", type=int, default=4000)
    parser.add_argument("--seed", type=int, default=0, help="the resampling's random seed")
    args = parser.parse_args()
    if len(args.seeds) < 2:
        raise SystemExit("a spread across seeds needs at least two seeds")
    data = paired_scores(args.experiment, args.seeds)
    rng = np.random.default_rng(args.seed)
    observed = mean_difference(list(data.values()))
    boot = bootstrap(data, rng, args.rounds)
    flips = spread_difference_test(list(data.values()), rounds=args.rounds, seed=args.seed)
    needed = {n: pseudo_seed_spread(data, rng, n, args.rounds // 4) for n in (3, 5, 10, 20)}
    published = [PUBLISHED_SPREAD[d] for d in data if d in PUBLISHED_SPREAD]
    published_difference = float(np.mean([r - d for d, r in published])) if published else None
    rows = {d: dict(zip(PLANNERS, map(float, spread(s)), strict=True)) for d, s in data.items()}
    result = {
        "experiment": str(args.experiment),
        "datasets": len(data),
        "seeds": args.seeds,
        "seeds_x_episodes": [int(s.shape[1]) for s in data.values()],
        "per_dataset_spread": rows,
        "observed": {
            "diffuser_mean_spread": float(np.mean([r["diffuser"] for r in rows.values()])),
            "rediffuser_mean_spread": float(np.mean([r["rediffuser"] for r in rows.values()])),
            "difference": observed,
        },
        "bootstrap": {"rounds": args.rounds, "interval_95": [float(np.percentile(boot, q)) for q in (2.5, 97.5)]},
        "sign_flip": {
            "rounds": args.rounds,
            "p_one_sided_claim": flips["p_smaller"],
            "p_two_sided": flips["p_two_sided"],
            "null_sd": flips["null_sd"],
        },
        "seeds_needed": {"sd_of_difference_by_seeds": needed, "published_difference": published_difference},
        "resampling_seed": args.seed,
    }
    suffix = "" if args.seeds == [0, 1, 2] else "-seeds-" + "-".join(map(str, args.seeds))
    out = args.experiment / f"spread-test{suffix}.json"
    write_json_atomic(out, result)
    plot(out.with_suffix(".png"), boot, observed, published_difference, needed)
    obs = result["observed"]
    print(
        f"mean spread: Diffuser {obs['diffuser_mean_spread']:.2f}, ReDiffuser {obs['rediffuser_mean_spread']:.2f}, "
        f"difference {observed:+.2f} (bootstrap 95% {boot.mean():+.2f} "
        f"[{result['bootstrap']['interval_95'][0]:+.2f}, {result['bootstrap']['interval_95'][1]:+.2f}])"
    )
    flip = result["sign_flip"]
    print(
        f"sign flips: null sd {flip['null_sd']:.2f}, one-sided p (ReDiffuser smaller) {flip['p_one_sided_claim']:.2f}, "
        f"two-sided p {flip['p_two_sided']:.2f}"
    )
    print("sd of the difference with n seeds x 10 episodes: " + ", ".join(f"{n}: {v:.2f}" for n, v in needed.items()))
    if published_difference is not None:
        print(f"the paper's Table 3 difference (its ± columns): {published_difference:+.2f}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
