"""Rank the candidates by the return their plan predicts: learned rewards and terminations along the plan, a state
value at its end (a probe of issue 13, not a planner option yet).

The value probe (``../value-steps/``) showed that the quick value ``J(tau)`` ranks generated candidates by luck:
three values trained alike plan 22 points apart on walker2d-medium-expert, and on halfcheetah-medium ``J`` explains
5% of the returns' variance. ``J`` must learn, from windows whose first state fixes most of the target, the small
part of the return that the rest of the window decides. This probe makes that part explicit, as model-predictive
control does (the H-step return with a terminal value, e.g. Feinberg et al. 2018, "Model-Based Value Expansion"):

    score(tau) = sum_{t<H-1} gamma^t S_t (r(a_t, s_t, s_t+1) + p_t * penalty) + gamma^(H-1) S_(H-1) V(s_(H-1)),
    S_0 = 1,  S_(t+1) = S_t (1 - p_t),  p_t = P(terminal | a_t, s_t, s_t+1)

with ``r`` and ``p`` one small network (two heads) fitted to the dataset's transitions, ``V`` a network of the
state fitted to the same discounted returns as the value's targets (discount 0.997, termination penalty -100, as
``rediffuser train value``), all on the Diffuser's normalized rows. Everything else is ``eval_value.sh``'s
evaluation (64 unguided candidates, DPM-Solver++(2M) 5, Winograd, 10 episodes of one seed):

    OMP_NUM_THREADS=1 taskset -c 0 python results/locomotion/probes/plan-return/plan_return.py \
        train halfcheetah-medium-v2 --out runs/halfcheetah-medium-v2-plan-return
    OMP_NUM_THREADS=1 taskset -c 0 python results/locomotion/probes/plan-return/plan_return.py \
        eval halfcheetah-medium-v2 plan-return 0 --model runs/halfcheetah-medium-v2-plan-return

``eval`` writes ``DATASET-TAG-seedSEED.json`` here, which ``../value-steps/paired.py --tag TAG --points
results/locomotion/probes/plan-return DATASETS`` pairs with the experiment by reset state.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file
from torch import nn

from rediffuser._io import write_json_atomic
from rediffuser.data.episodes import episode_bounds
from rediffuser.data.hdf5 import load_d4rl
from rediffuser.data.normalizers import normalizer_from_dict
from rediffuser.data.registry import resolve_dataset
from rediffuser.data.windows import discounted_returns
from rediffuser.evaluation.harness import evaluate
from rediffuser.evaluation.loading import build_planner
from rediffuser.hardware import machine
from rediffuser.planning.options import GuideOptions, PlannerOptions
from rediffuser.training.runs import load_diffusion_model

HERE = Path(__file__).parent
DISCOUNT = 0.997
PENALTY = -100.0


def mlp(inputs: int, outputs: int, width: int = 256) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(inputs, width), nn.Mish(), nn.Linear(width, width), nn.Mish(), nn.Linear(width, outputs)
    )


class PlanReturn(nn.Module):
    """``score(tau)`` of the module docstring on normalized ``[action, state]`` plans of shape (B, H, A + S)."""

    def __init__(self, action_dim: int, observation_dim: int, stats: dict[str, float]) -> None:
        super().__init__()
        self.action_dim = action_dim
        self.transition = mlp(action_dim + 2 * observation_dim, 2)  # reward (standardized), terminal logit
        self.state_value = mlp(observation_dim, 1)  # standardized
        for name, value in stats.items():
            self.register_buffer(name, torch.tensor(float(value)), persistent=True)

    def heads(self, rows: torch.Tensor, next_states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.transition(torch.cat([rows, next_states], dim=-1))
        return out[..., 0] * self.reward_std + self.reward_mean, out[..., 1] + self.logit_shift

    def value(self, states: torch.Tensor) -> torch.Tensor:
        return self.state_value(states)[..., 0] * self.value_std + self.value_mean

    def forward(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        del t  # ranked at step 0 only (the planner never guides with this)
        rows, next_states = x[:, :-1], x[:, 1:, self.action_dim :]
        rewards, logits = self.heads(rows, next_states)
        p_end = torch.sigmoid(logits)
        horizon = rewards.shape[1]
        discounts = DISCOUNT ** torch.arange(horizon + 1, dtype=x.dtype, device=x.device)
        alive = torch.cumprod(torch.cat([torch.ones_like(p_end[:, :1]), 1 - p_end], dim=1), dim=1)
        collected = (discounts[:horizon] * alive[:, :horizon] * (rewards + p_end * PENALTY)).sum(dim=1)
        tail = discounts[horizon] * alive[:, horizon] * self.value(x[:, -1, self.action_dim :])
        return (collected + tail)[:, None]


def transitions(dataset: str, normalizer_payload: dict) -> dict[str, np.ndarray]:
    """Normalized ``[a, s]`` rows, normalized next states, rewards, terminal flags and discounted returns."""
    data = load_d4rl(resolve_dataset(dataset))
    normalizer = normalizer_from_dict(normalizer_payload)
    action_dim = data.action_dim
    rows = np.asarray(normalizer.normalize(np.concatenate([data.actions, data.observations], 1)), np.float32)
    next_rows = np.concatenate([data.actions, data.next_observations], 1)
    next_states = np.asarray(normalizer.normalize(next_rows), np.float32)[:, action_dim:]
    bounds = episode_bounds(data.terminals, data.timeouts)
    rewards = data.rewards.astype(np.float64).copy()
    ended = bounds[data.terminals[bounds[:, 1] - 1], 1] - 1
    rewards[ended] += PENALTY
    returns = discounted_returns(rewards, bounds, DISCOUNT).astype(np.float32)
    return {
        "rows": rows, "next_states": next_states, "rewards": data.rewards.astype(np.float32),
        "terminals": data.terminals.astype(np.float32), "returns": returns, "action_dim": action_dim,
    }  # fmt: skip


def train(args: argparse.Namespace) -> None:
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    diffuser = args.diffuser or f"runs/{args.dataset}-quick-diffuser"
    _, meta = load_diffusion_model(diffuser, "cpu")
    data = transitions(args.dataset, meta["normalizer"])
    n = len(data["rewards"])
    held_out = rng.random(n) < 0.02
    train_index, test_index = np.flatnonzero(~held_out), np.flatnonzero(held_out)
    positive = train_index[data["terminals"][train_index] > 0]
    negative = train_index[data["terminals"][train_index] == 0]
    # terminals are rare (0-1% of steps): a fixed share of each batch, the logit shifted back to the data's odds
    share = 0.1 if positive.size else 0.0
    odds_data = positive.size / max(negative.size, 1)
    logit_shift = float(np.log(odds_data / (share / (1 - share)))) if positive.size else -20.0
    stats = {
        "reward_mean": data["rewards"].mean(), "reward_std": data["rewards"].std() + 1e-6,
        "value_mean": data["returns"].mean(), "value_std": data["returns"].std() + 1e-6, "logit_shift": logit_shift,
    }  # fmt: skip
    obs_dim = data["rows"].shape[1] - data["action_dim"]
    model = PlanReturn(data["action_dim"], obs_dim, stats)
    tensors = {k: torch.from_numpy(v) for k, v in data.items() if isinstance(v, np.ndarray)}
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    schedule = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, args.steps)
    start = time.time()
    for step in range(1, args.steps + 1):
        n_pos = round(share * args.batch)
        if n_pos:
            drawn = np.concatenate([rng.choice(negative, args.batch - n_pos), rng.choice(positive, n_pos)])
        else:
            drawn = rng.choice(train_index, args.batch)
        index = torch.from_numpy(drawn)
        out = model.transition(torch.cat([tensors["rows"][index], tensors["next_states"][index]], dim=1))
        reward_target = (tensors["rewards"][index] - model.reward_mean) / model.reward_std
        reward_loss = ((out[:, 0] - reward_target) ** 2).mean()
        end_loss = nn.functional.binary_cross_entropy_with_logits(out[:, 1], tensors["terminals"][index])
        value_index = torch.from_numpy(rng.choice(train_index, args.batch))
        value_target = (tensors["returns"][value_index] - model.value_mean) / model.value_std
        states = tensors["rows"][value_index, data["action_dim"] :]
        value_loss = ((model.state_value(states)[:, 0] - value_target) ** 2).mean()
        loss = reward_loss + value_loss + (end_loss if n_pos else 0.0)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        schedule.step()
        if step % 500 == 0 or step == args.steps:
            eta = (time.time() - start) / step * (args.steps - step)
            losses = f"reward {reward_loss.item():.4f} end {end_loss.item():.4f} value {value_loss.item():.4f}"
            print(f"step {step}: {losses} (ETA {eta:.0f} s)", flush=True)
    fit = held_out_fit(model, tensors, test_index, data["action_dim"])
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    save_file(model.state_dict(), str(out_dir / "model.safetensors.tmp"))
    (out_dir / "model.safetensors.tmp").rename(out_dir / "model.safetensors")
    info = {"dataset": args.dataset, "diffuser": diffuser, "steps": args.steps, "batch": args.batch, "seed": args.seed,
            "action_dim": data["action_dim"], "observation_dim": obs_dim, "held_out_fit": fit,
            "seconds": round(time.time() - start, 1), "machine": machine()}  # fmt: skip
    write_json_atomic(out_dir / "info.json", info)
    print(json.dumps(fit))


@torch.no_grad()
def held_out_fit(model: PlanReturn, tensors: dict, index: np.ndarray, action_dim: int) -> dict[str, float]:
    """R^2 of reward and value, and the terminal head's accuracy on terminal / other steps, on held-out steps."""
    index = torch.from_numpy(index)
    rewards, logits = model.heads(tensors["rows"][index], tensors["next_states"][index])
    values = model.value(tensors["rows"][index, action_dim:])
    target_r, target_v, ends = tensors["rewards"][index], tensors["returns"][index], tensors["terminals"][index] > 0
    predicted_end = logits > 0
    return {
        "reward_r2": float(1 - ((rewards - target_r) ** 2).mean() / target_r.var()),
        "value_r2": float(1 - ((values - target_v) ** 2).mean() / target_v.var()),
        "terminal_recall": float(predicted_end[ends].float().mean()) if ends.any() else None,
        "false_terminal_rate": float(predicted_end[~ends].float().mean()),
        "held_out_steps": int(index.numel()),
    }


def load(path: Path) -> PlanReturn:
    info = json.loads((path / "info.json").read_text())
    state = load_file(str(path / "model.safetensors"))
    stats = {k: float(state[k]) for k in ("reward_mean", "reward_std", "value_mean", "value_std", "logit_shift")}
    model = PlanReturn(info["action_dim"], info["observation_dim"], stats)
    model.load_state_dict(state)
    return model.eval()


def run_eval(args: argparse.Namespace) -> None:
    torch.set_num_threads(1)
    diffuser = args.diffuser or f"runs/{args.dataset}-quick-diffuser"
    value = args.value or f"runs/{args.dataset}-quick-value"
    options = PlannerOptions(
        sampler="dpm++2m", steps=5, candidates=64, value=value, guide=GuideOptions(scale=0.0), conv="winograd"
    )
    planner = build_planner("diffuser", diffuser, args.dataset, torch.device("cpu"), options)
    planner.guide = dataclasses.replace(planner.guide, value=load(Path(args.model)))
    result = evaluate(planner, args.dataset, 10, [args.seed], progress=False)
    result["checkpoint"] = diffuser
    result["ranking"] = {"plan_return": args.model, "discount": DISCOUNT, "termination_penalty": PENALTY}
    result["machine"] = machine()
    out = HERE / f"{args.dataset}-{args.tag}-seed{args.seed}.json"
    write_json_atomic(out, result)
    print(f"{args.dataset} seed {args.seed}: {result['overall']['mean']:.1f}; wrote {out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_train = sub.add_parser("train")
    p_train.add_argument("dataset")
    p_train.add_argument("--out", required=True)
    p_train.add_argument("--steps", type=int, default=6000)
    p_train.add_argument("--batch", type=int, default=1024)
    p_train.add_argument("--seed", type=int, default=0)
    p_train.add_argument("--diffuser", default=None, help="whose normalizer (default: runs/DATASET-quick-diffuser)")
    p_eval = sub.add_parser("eval")
    p_eval.add_argument("dataset")
    p_eval.add_argument("tag")
    p_eval.add_argument("seed", type=int)
    p_eval.add_argument("--model", required=True)
    p_eval.add_argument("--diffuser", default=None)
    p_eval.add_argument("--value", default=None, help="only for the planner's compatibility check")
    args = parser.parse_args()
    torch.set_num_threads(1)
    (train if args.command == "train" else run_eval)(args)


if __name__ == "__main__":
    main()
