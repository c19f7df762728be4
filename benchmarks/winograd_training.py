"""Why training keeps the direct convolutions: a training step (batch 32, Adam) of the temporal U-Net with every
eligible kernel-5 convolution as Winograd F(4, 5) in the forward *and* the backward, against the direct one, in
the same run, round-robin (best of ``--repeats`` rounds).

The Winograd step uses an autograd function defined here: the forward is
:func:`rediffuser.diffusion.networks.winograd_conv1d`; the input gradient is the correlation of the output
gradient with the flipped, transposed kernels (again F(4, 5)); kernel and bias gradients come from PyTorch's
convolution backward. Its gradients are checked against the direct ones in float64 before timing.

    python benchmarks/winograd_training.py --threads 1 --out benchmarks/results/winograd_training.json
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from torch.nn import functional as F

from _common import write_result
from rediffuser.diffusion.networks import TemporalConv, TemporalUnet, winograd_conv1d
from rediffuser.hardware import machine

SETTINGS = {  # name: (transition dim, width, dim_mults, horizon)
    "maze2d-umaze": (6, 32, (1, 4, 8), 128),
    "maze2d-umaze-quick": (6, 16, (1, 4, 8), 128),
    "maze2d-large": (6, 32, (1, 4, 8), 384),
    "hopper": (14, 32, (1, 2, 4, 8), 32),
    "hopper-quick": (14, 16, (1, 2, 4, 8), 32),
}


class WinogradConv(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x, weight)
        return winograd_conv1d(x, weight, bias)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x, weight = ctx.saved_tensors
        grad_x = winograd_conv1d(grad, weight.flip(2).transpose(0, 1), None)
        _, grad_weight, grad_bias = torch.ops.aten.convolution_backward(
            grad.contiguous(), x, weight, [weight.shape[0]], [1], [2], [1], False, [0], 1, [False, True, True]
        )
        return grad_x, grad_weight, grad_bias


def use_winograd_in_training(net: torch.nn.Module, enabled: bool) -> None:
    for module in net.modules():
        if isinstance(module, TemporalConv):
            eligible = module.kernel_size == (5,) and min(module.in_channels, module.out_channels) >= 64
            if enabled and eligible:
                module.forward = lambda x, m=module: WinogradConv.apply(x, m.weight, m.bias)
            else:
                module.__dict__.pop("forward", None)


def check_gradients() -> float:
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(2, 64, 16, generator=generator, dtype=torch.float64, requires_grad=True)
    weight = torch.randn(96, 64, 5, generator=generator, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(96, generator=generator, dtype=torch.float64, requires_grad=True)
    grad = torch.randn(2, 96, 16, generator=generator, dtype=torch.float64)
    fast = torch.autograd.grad(WinogradConv.apply(x, weight, bias), (x, weight, bias), grad)
    direct = torch.autograd.grad(F.conv1d(x, weight, bias, padding=2), (x, weight, bias), grad)
    return max(float((a - b).abs().max()) for a, b in zip(fast, direct, strict=True))


def measure(name: str, repeats: int) -> dict:
    channels, width, mults, horizon = SETTINGS[name]
    torch.manual_seed(0)
    net = TemporalUnet(channels, width, mults).train()
    optimizer = torch.optim.Adam(net.parameters(), lr=2e-4)
    x = torch.randn(32, horizon, channels)
    t = torch.randint(0, 20, (32,))

    def step() -> None:
        optimizer.zero_grad()
        net(x, t).square().mean().backward()
        optimizer.step()

    best = {"direct": float("inf"), "winograd": float("inf")}
    for path in best:  # warm-up
        use_winograd_in_training(net, path == "winograd")
        step()
    for _ in range(repeats):
        for path in best:
            use_winograd_in_training(net, path == "winograd")
            start = time.perf_counter()
            step()
            best[path] = min(best[path], time.perf_counter() - start)
    use_winograd_in_training(net, False)
    return {
        "setting": name,
        "train_step_ms": {path: 1000 * seconds for path, seconds in best.items()},
        "winograd_speedup": best["direct"] / best["winograd"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/winograd_training.json"))
    parser.add_argument("--repeats", type=int, default=8)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    error = check_gradients()
    print(f"float64 gradients, Winograd vs direct: max difference {error:.1e}")
    results = []
    for name in SETTINGS:
        result = measure(name, args.repeats)
        results.append(result)
        ms = result["train_step_ms"]
        print(f"{name:20s} direct {ms['direct']:7.1f} ms  winograd {ms['winograd']:7.1f} ms  "
              f"{result['winograd_speedup']:.2f}x")  # fmt: skip
    payload = {
        "command": f"python benchmarks/winograd_training.py --repeats {args.repeats} --threads {args.threads}",
        "machine": machine(),
        "float64_gradient_difference": error,
        "results": results,
    }
    write_result(args.out, payload)


if __name__ == "__main__":
    main()
