"""ReDiffuser executing its expected first action instead of a drawn candidate's (a probe of issue 14).

The elite-mean probe (``../elite-mean/``) found that the Diffuser's first action is noisy and that averaging the
first actions of its best candidates by value helps where two policies made the data. ReDiffuser's value-embedded
planner (Sec. 3.3.2) keeps the top k candidates by value and draws one with probability proportional to
``exp(-scaling d)`` (Eq. 11); ``rediffuser eval --planner rediffuser --expected-action`` executes instead the first
action averaged under those probabilities: the confident candidates count more, the unfamiliar ones less, and the
draw's noise is gone. The setting was fixed before any run: every one of the nine datasets, the dataset's own
published (k, scaling), nothing tuned.

Everything else is the nine-dataset experiment's ReDiffuser (``../../experiment-quick/``: its quick Diffuser,
value and reference-preset confidence model, 64 unguided candidates, DPM-Solver++(2M) 5, Winograd convolutions, the
experiment's reset states, 10 episodes of one seed):

    OMP_NUM_THREADS=1 taskset -c 0 python results/locomotion/probes/expected-action/expected_action.py \
        hopper-medium-expert-v2 0

writes ``DATASET-expected-seedSEED.json`` here; ``compare.py`` pairs the points with the experiment's ReDiffuser
and Diffuser episodes by reset state.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from rediffuser._io import write_json_atomic
from rediffuser.assets import shipped_checkpoint
from rediffuser.evaluation.harness import evaluate
from rediffuser.evaluation.loading import build_planner
from rediffuser.hardware import machine
from rediffuser.planning.options import GuideOptions, PlannerOptions

HERE = Path(__file__).parent
SHIPPED = {"hopper-medium-v2": "hopper-medium-quick"}  # the experiment used the shipped models there


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("dataset")
    parser.add_argument("seed", type=int)
    parser.add_argument("--drawn", action="store_true", help="the control: the drawn candidate's action (the paper's)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.dataset in SHIPPED:
        diffuser = shipped_checkpoint(f"{SHIPPED[args.dataset]}-diffuser")
        value = shipped_checkpoint(f"{SHIPPED[args.dataset]}-value")
    else:
        diffuser, value = f"runs/{args.dataset}-quick-diffuser", f"runs/{args.dataset}-quick-value"
    confidence = f"runs/{args.dataset}-quick-confidence-reference-preset"
    options = PlannerOptions(
        sampler="dpm++2m",
        steps=5,
        candidates=64,
        value=value,
        guide=GuideOptions(scale=0.0),
        confidence=confidence,
        conv="winograd",
        expected_action=not args.drawn,
    )
    planner = build_planner("rediffuser", diffuser, args.dataset, torch.device("cpu"), options)
    result = evaluate(planner, args.dataset, 10, [args.seed], progress=False)
    result["checkpoint"], result["value"], result["confidence"] = str(diffuser), str(value), confidence
    result["machine"] = machine()
    tag = "drawn" if args.drawn else "expected"
    out = HERE / f"{args.dataset}-{tag}-seed{args.seed}.json"
    write_json_atomic(out, result)
    print(f"{args.dataset} {tag} seed {args.seed}: {result['overall']['mean']:.1f}; wrote {out}")


if __name__ == "__main__":
    main()
