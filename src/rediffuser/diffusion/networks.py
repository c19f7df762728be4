"""Denoiser and value networks over trajectories ``[B, H, C]`` (Janner et al., 2022).

The temporal U-Net convolves over the time axis. Layer for layer it follows the reference Diffuser (see
``docs``/the spec): residual temporal blocks with a time embedding, stride-2 down- and transposed up-sampling,
optional linear attention. As in the reference, the highest-resolution skip connection is not used by the up
path, so that parameter counts and behaviour match the published models.

Speed: every Mish is :class:`Mish`, a one-exponential form of ``x tanh(softplus(x))`` that runs in place where its
input is a temporary (after GroupNorm), with a hand-written backward; on CPUs without a vectorised ``aten::mish``
it is about 4x faster and agrees with it to 1e-6. :func:`use_reference_kernels` switches a model back to
PyTorch's ``aten::mish`` and out-of-place residual sums, the reference implementation's numerics (the speed
benchmark's baseline).

Convolutions: every kernel-5 convolution of the residual blocks is a :class:`TemporalConv`, a ``Conv1d`` (same
weights and state-dict keys) that can run as Winograd's minimal filtering F(4, 5) (:func:`winograd_conv1d`), 2.5x
fewer multiplications than the direct form; :func:`set_conv_algorithm` chooses ``direct`` (oneDNN) or
``winograd`` for a model. Both give the same function up to float32 rounding (tested against float64).

Short sequences: HalfCheetah's U-Net plans 4 steps, so its inner levels convolve sequences of 1 or 2 steps, where
oneDNN's convolutions and PyTorch's softmax over a last axis of a few elements spend most of their time outside the
arithmetic. Every convolution of a :class:`TemporalUnet` on at most :data:`SHORT_CONV_MAX_LENGTH` steps (attention
projections: :data:`SHORT_ATTENTION_MAX_LENGTH`) runs as one matrix product with the convolution's matrix
(:func:`short_sequence_conv1d`), and :class:`LinearAttention` on at most :data:`SHORT_ATTENTION_MAX_LENGTH` steps
contracts in the order that is cheap there. Same functions up to float32 rounding (tested in float64), in training
too. Which models this reaches follows from their shapes, not their task: a U-Net whose innermost level has at
most 2 steps, or with attention on at most 4, and a value network whose innermost level has at most 2 steps (of
the presets only HalfCheetah's). :func:`use_reference_kernels` switches all of this off.
"""

from __future__ import annotations

import collections
import itertools
import math
import time
from collections.abc import Callable

import torch
from torch import nn

from rediffuser.errors import ConfigError

MISH_LINEAR_ABOVE = 20.0  # mish(x) == x in float32 above this; the exponential is clamped there


def _fast_mish(x: torch.Tensor, overwrite: bool = False) -> torch.Tensor:
    """``x tanh(softplus(x))`` with one exponential and in-place passes (into ``x`` itself if ``overwrite``).

    With ``n = e^x`` and ``p = n (n + 2)``: ``tanh(log(1 + n)) = p / (p + 2)``, so ``mish(x) = x p / (p + 2)``.
    Half-precision inputs are computed in float32 and rounded once, as ``aten::mish`` does.
    """
    if x.dtype in (torch.bfloat16, torch.float16):
        return _fast_mish(x.float()).to(x.dtype) if not overwrite else x.copy_(_fast_mish(x.float()))
    n = x.clamp(max=MISH_LINEAR_ABOVE).exp_()
    p = n.add(2.0).mul_(n)
    ratio = n.copy_(p).add_(2.0).reciprocal_().mul_(p)
    return x.mul_(ratio) if overwrite else ratio.mul_(x)


def _fast_mish_backward(grad: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """``grad * mish'(x)`` with one exponential: ``mish'(x) = t + x (1 - t^2) sigmoid(x)``, ``t = tanh(softplus(x))
    = p / (p + 2)`` as in :func:`_fast_mish`, ``sigmoid(x) = n / (n + 1)``. About 2.5x faster than ATen's
    ``mish_backward`` on an AVX2 CPU, equal to it within 1e-5. Half-precision inputs are computed in float32."""
    if x.dtype in (torch.bfloat16, torch.float16):
        return _fast_mish_backward(grad.float(), x.float()).to(grad.dtype)
    n = x.clamp(max=MISH_LINEAR_ABOVE).exp_()
    p = n.add(2.0).mul_(n)
    t = p.div_(p.add(2.0))
    derivative = (1.0 - t * t).mul_(x).mul_(n.div_(n.add(1.0))).add_(t)
    return derivative.mul_(grad)


class _MishFunction(torch.autograd.Function):
    """Mish with the one-exponential forward of :func:`_fast_mish` and backward of :func:`_fast_mish_backward`
    (``benchmarks/training_speed.py`` times the training step against PyTorch's own Mish)."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        ctx.save_for_backward(x)
        return _fast_mish(x)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        (x,) = ctx.saved_tensors
        return _fast_mish_backward(grad, x)


class Mish(nn.Module):
    """Mish (Misra, 2019), ``x tanh(softplus(x))``: the fast one-exponential form, or ``aten::mish`` when
    ``reference`` is set.

    Args:
        inplace: overwrite the input when no gradient is needed (only where the input is a temporary).
    """

    def __init__(self, inplace: bool = False) -> None:
        super().__init__()
        self.inplace = inplace
        self.reference = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.reference:
            return nn.functional.mish(x)
        if torch.is_grad_enabled() and x.requires_grad:
            return _MishFunction.apply(x)
        return _fast_mish(x, overwrite=self.inplace)


def use_reference_kernels(model: nn.Module, enabled: bool = True) -> nn.Module:
    """Run ``model`` with PyTorch's own Mish, out-of-place sums, oneDNN's convolutions on short sequences and the
    einsum attention (the reference numerics), or back to the fast kernels; weights and outputs are unchanged up to
    float rounding. Returns ``model``."""
    for module in model.modules():
        if isinstance(
            module, Mish | ResidualTemporalBlock | ShortSequenceConv1d | ShortSequenceConvTranspose1d | LinearAttention
        ):
            module.reference = enabled
    return model


SHORT_CONV_MAX_LENGTH = 2  # a denoiser convolution on at most this many steps runs as one matrix product
SHORT_ATTENTION_MAX_LENGTH = 4  # attention (and its projections) on at most this many steps takes the short form


def _tap_index(
    in_length: int, out_length: int, kernel: int, stride: int, padding: int, transposed: bool, device: torch.device
) -> torch.Tensor:
    """``[out_length, in_length]`` index of the kernel tap that joins input step ``s`` to output step ``t`` (``kernel``,
    a zero slot, where none does): ``k = s - t stride + padding`` for a convolution, ``k = t - s stride + padding``
    for a transposed one. Built on ``device`` (no host-to-device copy per call)."""
    t = torch.arange(out_length, device=device)[:, None]
    s = torch.arange(in_length, device=device)[None, :]
    k = t - s * stride + padding if transposed else s - t * stride + padding
    return torch.where((k >= 0) & (k < kernel), k, kernel)


def short_sequence_matrix(
    weight: torch.Tensor,
    in_length: int,
    stride: int = 1,
    padding: int = 0,
    transposed: bool = False,
    output_padding: int = 0,
) -> torch.Tensor:
    """The ``[C_out L_out, C_in L_in]`` matrix of a 1-D convolution (or transposed convolution) on ``in_length`` steps:
    ``y[o, t] = sum_{c, s} M[(o, t), (c, s)] x[c, s]`` with ``M[(o, t), (c, s)] = w[o, c, k(t, s)]`` (see
    :func:`_tap_index`; zero where no tap joins them). Differentiable in ``weight``."""
    if transposed:
        in_channels, out_channels, kernel = weight.shape
        out_length = (in_length - 1) * stride - 2 * padding + kernel + output_padding
    else:
        out_channels, in_channels, kernel = weight.shape
        out_length = (in_length + 2 * padding - kernel) // stride + 1
    index = _tap_index(in_length, out_length, kernel, stride, padding, transposed, weight.device)
    taps = nn.functional.pad(weight, (0, 1))[:, :, index]  # [C_a, C_b, L_out, L_in], the zero slot last
    layout = (1, 2, 0, 3) if transposed else (0, 2, 1, 3)  # -> [C_out, L_out, C_in, L_in]
    return taps.permute(*layout).reshape(out_channels * out_length, in_channels * in_length)


def short_sequence_conv1d(
    x: torch.Tensor,
    weight: torch.Tensor,
    bias: torch.Tensor | None,
    stride: int = 1,
    padding: int = 0,
    transposed: bool = False,
    output_padding: int = 0,
) -> torch.Tensor:
    """``conv1d`` (or ``conv_transpose1d``) of ``x`` ``[B, C_in, L]`` as one matrix product
    ``[B, C_in L] x [C_in L, C_out L_out]`` with :func:`short_sequence_matrix`: on a sequence of one or two steps
    (nearly) every entry of that matrix is a tap that sees data, so the product does about the direct form's
    arithmetic in one GEMM instead of oneDNN's per-call set-up (a ``[640, 128, 1]`` kernel-5 layer: 11 ms -> 0.6 ms
    on an AVX2 core).
    A pointwise convolution (kernel 1), whose matrix would be block-diagonal, is ``[B L, C_in] x [C_in, C_out]``
    instead, returned as a transposed view (6% of a HalfCheetah denoiser call)."""
    batch, in_channels, length = x.shape
    out_channels = weight.shape[1] if transposed else weight.shape[0]
    if weight.shape[-1] == 1 and stride == 1 and padding == 0 and not transposed:
        # pointwise: one product over every (row, step), [B L, C_in] x [C_in, C_out]; the result is a transposed view
        rows = x.transpose(1, 2).reshape(batch * length, in_channels)
        kernel = weight[:, :, 0].T
        y = rows @ kernel if bias is None else torch.addmm(bias, rows, kernel)
        return y.view(batch, length, out_channels).transpose(1, 2)
    matrix = short_sequence_matrix(weight, length, stride, padding, transposed, output_padding)
    out_length = matrix.shape[0] // out_channels
    flat = x.reshape(batch, in_channels * length)
    y = flat @ matrix.T if bias is None else torch.addmm(bias.repeat_interleave(out_length), flat, matrix.T)
    return y.view(batch, out_channels, out_length)


class ShortSequenceConv1d(nn.Conv1d):
    """``nn.Conv1d`` (same weights and state-dict keys) that runs as :func:`short_sequence_conv1d` on sequences of at
    most ``short_max_length`` steps (0, the default, never; :func:`set_short_sequence_lengths` sets it), unless
    ``reference``."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.short_max_length = 0
        self.reference = False

    def _short_applies(self, x: torch.Tensor) -> bool:
        return (
            not self.reference
            and x.dim() == 3
            and 1 <= x.shape[-1] <= self.short_max_length
            and self.groups == 1
            and self.dilation == (1,)
            and self.padding_mode == "zeros"
            and isinstance(self.padding, tuple)
            and x.shape[-1] + 2 * self.padding[0] >= self.kernel_size[0]  # else nn.Conv1d's own error
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self._short_applies(x):
            return short_sequence_conv1d(x, self.weight, self.bias, self.stride[0], self.padding[0])
        return super().forward(x)


class ShortSequenceConvTranspose1d(nn.ConvTranspose1d):
    """``nn.ConvTranspose1d`` that runs as :func:`short_sequence_conv1d` on at most ``short_max_length`` input steps,
    as :class:`ShortSequenceConv1d`."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.short_max_length = 0
        self.reference = False

    def _short_applies(self, x: torch.Tensor, output_size: list[int] | None) -> bool:
        return (
            not self.reference
            and output_size is None
            and x.dim() == 3
            and 1 <= x.shape[-1] <= self.short_max_length
            and self.groups == 1
            and self.dilation == (1,)
            # an output of at least one step, else nn.ConvTranspose1d's own error
            and (x.shape[-1] - 1) * self.stride[0] + self.kernel_size[0] + self.output_padding[0] > 2 * self.padding[0]
        )

    def forward(self, x: torch.Tensor, output_size: list[int] | None = None) -> torch.Tensor:
        if self._short_applies(x, output_size):
            return short_sequence_conv1d(
                x, self.weight, self.bias, self.stride[0], self.padding[0], True, self.output_padding[0]
            )
        return super().forward(x, output_size)


def set_short_sequence_lengths(
    model: nn.Module, conv: int = SHORT_CONV_MAX_LENGTH, attention: int = SHORT_ATTENTION_MAX_LENGTH
) -> nn.Module:
    """Let every convolution of ``model`` run as one matrix product on at most ``conv`` steps, and its attention
    (with its projections) take the short form on at most ``attention`` steps; 0 switches either off. Returns
    ``model``."""
    for module in model.modules():
        if isinstance(module, ShortSequenceConv1d | ShortSequenceConvTranspose1d):
            module.short_max_length = conv
    for module in model.modules():
        if isinstance(module, LinearAttention):
            module.short_max_length = module.to_qkv.short_max_length = module.to_out.short_max_length = attention
    return model


CONV_ALGORITHMS = ("direct", "winograd", "auto")
WINOGRAD_TILE = 4  # outputs per tile of F(4, 5)
WINOGRAD_POINTS = (0.0, 1.0, -1.0, 2.0, -2.0, 0.5, -0.5)  # the finite Toom-Cook points; the eighth is infinity
WINOGRAD_MIN_CHANNELS = 64  # narrower layers stay direct: the transforms cost more than the products save there


def winograd_matrices(tile: int, kernel: int, points: tuple[float, ...]) -> tuple[torch.Tensor, ...]:
    """``(A^T, G, B^T)`` of the 1-D minimal filtering algorithm F(tile, kernel) (Winograd, 1980; Lavin & Gray,
    2016, Eq. 6): ``y = A^T [(G g) * (B^T d)]`` is the correlation of an input tile ``d`` (``tile + kernel - 1``
    values) with a kernel ``g``, ``y_i = sum_k d_{i+k} g_k``.

    Built by Toom-Cook in float64: with ``E_n`` the matrix that evaluates a polynomial of ``n`` coefficients at
    ``points`` and infinity, the linear convolution is ``V^{-1} (E_tile a * E_kernel g)`` (``V = E_alpha``), and the
    correlation is its transpose: ``A^T = E_tile^T``, ``G = E_kernel``, ``B^T = V^{-T}``.
    """
    alpha = tile + kernel - 1
    if len(points) != alpha - 1:
        raise ConfigError(f"F({tile}, {kernel}) needs {alpha - 1} finite points, got {len(points)}")

    def evaluation(n: int) -> torch.Tensor:
        rows = torch.zeros(alpha, n, dtype=torch.float64)
        for row, point in enumerate(points):
            rows[row] = torch.tensor([point**k for k in range(n)], dtype=torch.float64)
        rows[alpha - 1, n - 1] = 1.0  # the point at infinity: the leading coefficient
        return rows

    return evaluation(tile).T.contiguous(), evaluation(kernel), torch.linalg.inv(evaluation(alpha)).T.contiguous()


_WINOGRAD_F45 = winograd_matrices(WINOGRAD_TILE, 5, WINOGRAD_POINTS)


def winograd_weights(weight: torch.Tensor) -> torch.Tensor:
    """The kernels in the transformed domain, ``U[j] = (G g)_j`` laid out ``[alpha, C_in, C_out]`` for the batched
    products of :func:`winograd_conv1d`."""
    out_channels, in_channels, kernel = weight.shape
    g = _WINOGRAD_F45[1].to(weight.device, weight.dtype)
    return (weight.reshape(-1, kernel) @ g.T).reshape(out_channels, in_channels, -1).permute(2, 1, 0).contiguous()


def winograd_conv1d(
    x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, transformed: torch.Tensor | None = None
) -> torch.Tensor:
    """``conv1d(x, weight, bias, padding=2)`` for kernel 5 as Winograd F(4, 5) (see :func:`winograd_matrices`).

    ``x`` is ``[B, C_in, H]`` with ``H`` a multiple of 4. The input is cut into ``H / 4`` overlapping tiles of 8,
    transformed by ``B^T``; the channel mixing is 8 matrix products ``[B H / 4, C_in] x [C_in, C_out]`` (2 multiplies
    per output and channel pair instead of the direct form's 5); ``A^T`` maps the products back to 4 outputs per tile.
    ``transformed`` is :func:`winograd_weights` of ``weight``, when cached. Differentiable.
    """
    batch, in_channels, length = x.shape
    a_t, _, b_t = (m.to(x.device, x.dtype) for m in _WINOGRAD_F45)
    alpha, tiles = b_t.shape[0], length // WINOGRAD_TILE
    u = winograd_weights(weight) if transformed is None else transformed
    out_channels = u.shape[2]
    d = nn.functional.pad(x, (2, 2)).unfold(2, alpha, WINOGRAD_TILE)  # [B, C, tiles, alpha]
    d = d.permute(3, 0, 2, 1).reshape(alpha, -1)  # [alpha, B * tiles * C]
    v = (b_t @ d).view(alpha, batch * tiles, in_channels)
    m = torch.bmm(v, u)  # [alpha, B * tiles, C_out]
    y = (a_t @ m.view(alpha, -1)).view(WINOGRAD_TILE, batch, tiles, out_channels)
    y = y.permute(1, 3, 2, 0).reshape(batch, out_channels, length)
    return y if bias is None else y + bias[:, None]


WINOGRAD_CACHE_SIZE = 1024  # weights whose transformed kernels are kept (the least recently used go)
_winograd_cache: collections.OrderedDict[tuple, tuple[torch.Tensor, int, torch.Tensor]] = collections.OrderedDict()


def cached_winograd_weights(weight: torch.Tensor) -> torch.Tensor:
    """:func:`winograd_weights` of ``weight``, cached by its storage and layout: one entry per weight, rebuilt when
    its version counter moved (every in-place update: an optimizer or EMA step, ``load_state_dict``). The entry
    holds a detached view of the weight's storage, so no other tensor can take that storage's address while it is
    cached (not even after ``Module.to`` swaps the parameter's data). Entries leave least recently used first, so
    a freed model's kernels stay until :data:`WINOGRAD_CACHE_SIZE` newer weights pushed them out."""
    key = (weight.data_ptr(), tuple(weight.shape), weight.stride(), weight.dtype, weight.device)
    entry = _winograd_cache.get(key)
    if entry is None or entry[1] != weight._version:
        entry = (weight.detach(), weight._version, winograd_weights(weight.detach()))
        _winograd_cache[key] = entry
        if len(_winograd_cache) > WINOGRAD_CACHE_SIZE:
            _winograd_cache.popitem(last=False)
    _winograd_cache.move_to_end(key)
    return entry[2]


class TemporalConv(ShortSequenceConv1d):
    """``Conv1d(kernel k, padding k // 2)`` over time that runs as :func:`winograd_conv1d` when
    ``algorithm == "winograd"`` and the call allows it (no gradient recorded, kernel 5, float32 outside autocast,
    horizon a multiple of 4, at least :data:`WINOGRAD_MIN_CHANNELS` channels in and out); otherwise PyTorch's
    direct convolution. The transformed kernels come from :func:`cached_winograd_weights` (eager and compiled
    calls share it), rebuilt whenever the weights change.

    Inference only: in training (and for value-guidance gradients) the transforms' copies and their backward cost
    more than the smaller products save on this project's layer sizes: a training step of batch 32 with a
    Winograd forward and input gradient against the direct one measured umaze 0.89x, large 1.01x, hopper 0.74x
    on one AMD EPYC core (``benchmarks/winograd_training.py``).
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int) -> None:
        super().__init__(in_channels, out_channels, kernel_size, padding=kernel_size // 2)
        self.algorithm = "direct"

    def _winograd_applies(self, x: torch.Tensor) -> bool:
        return (
            self.algorithm == "winograd"
            and not torch.is_grad_enabled()
            and self.kernel_size == (5,)
            and min(self.in_channels, self.out_channels) >= WINOGRAD_MIN_CHANNELS
            and x.dtype == torch.float32
            and x.shape[-1] % WINOGRAD_TILE == 0
            and not torch.is_autocast_enabled(x.device.type)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self._short_applies(x) and self._winograd_applies(x):
            if torch.compiler.is_compiling():  # one opaque node: the graph stays whole around it
                return torch.ops.rediffuser.winograd_conv1d(x, self.weight, self.bias)
            return winograd_conv1d(x, self.weight, self.bias, cached_winograd_weights(self.weight))
        return super().forward(x)  # the short-sequence GEMM where it applies, else PyTorch's convolution


@torch.library.custom_op("rediffuser::winograd_conv1d", mutates_args=())
def _winograd_conv1d_operator(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """:func:`winograd_conv1d` as one operator for ``torch.compile``: inductor fuses the GroupNorm and Mish around
    it and calls this eager implementation (its kernel transforms cached) for the products. Inference only."""
    return winograd_conv1d(x.contiguous(), weight, bias, cached_winograd_weights(weight)).contiguous()  # as faked


@_winograd_conv1d_operator.register_fake
def _(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    return x.new_empty(x.shape[0], weight.shape[0], x.shape[2])


WINOGRAD_MIN_SPEEDUP = 1.10  # measured ``auto`` takes Winograd only when a call is at least this much faster


def resolve_conv_algorithm(algorithm: str, device: torch.device) -> str:
    """``direct``, ``winograd`` or (CPUs) ``auto`` for ``algorithm`` (:data:`CONV_ALGORITHMS`). On GPUs ``auto`` is
    ``direct`` (cuDNN chooses its own convolution algorithms, Winograd among them). On CPUs it stays ``auto``, to be
    decided by measuring a call at the shape it will run (:func:`choose_conv_algorithm`; the planners do): which
    one is faster depends on the CPU's convolution library, not on its instruction set alone. Measured
    (``benchmarks/diffuser_speed.py``, ``benchmarks/locomotion_step.py``, one core each): Winograd 1.37x faster
    than direct per umaze DDPM decision on an AVX2-only AMD EPYC, 1.27x on an Intel Xeon with AMX, and 0.88x
    (slower) on an AMD EPYC with AVX-512 (Zen 5), whose hopper lockstep step was 0.83x."""
    if algorithm not in CONV_ALGORITHMS:
        raise ConfigError(f"unknown convolution algorithm '{algorithm}'; choose one of {', '.join(CONV_ALGORITHMS)}")
    if algorithm == "auto" and torch.device(device).type != "cpu":
        return "direct"
    return algorithm


def choose_conv_algorithm(
    model: nn.Module, call: Callable[[], object], repeats: int = 3
) -> tuple[str, dict[str, float]]:
    """Time ``call`` (one forward of ``model`` at the shape it will run) with direct and with Winograd
    convolutions, round-robin after one warm-up each, and return the faster algorithm with the best milliseconds
    of each. Winograd is chosen only when at least :data:`WINOGRAD_MIN_SPEEDUP` faster, so that a close race on a
    busy machine settles the same way (and on the PyTorch numerics) run after run. Leaves ``model`` on the
    chosen algorithm."""
    best = dict.fromkeys(("direct", "winograd"), float("inf"))
    with torch.inference_mode():
        for algorithm in best:
            set_conv_algorithm(model, algorithm)
            call()
        for _ in range(repeats):
            for algorithm in best:
                set_conv_algorithm(model, algorithm)
                start = time.perf_counter()
                call()
                best[algorithm] = min(best[algorithm], time.perf_counter() - start)
    chosen = "winograd" if best["direct"] >= WINOGRAD_MIN_SPEEDUP * best["winograd"] else "direct"
    set_conv_algorithm(model, chosen)
    return chosen, {algorithm: 1000 * seconds for algorithm, seconds in best.items()}


def set_conv_algorithm(model: nn.Module, algorithm: str) -> nn.Module:
    """Run every :class:`TemporalConv` of ``model`` with ``algorithm`` (``direct`` or ``winograd``; ``auto`` only
    where it resolves without a measurement, i.e. on GPUs: see :func:`choose_conv_algorithm`). Returns ``model``."""
    parameter = next(model.parameters(), None)
    algorithm = resolve_conv_algorithm(algorithm, torch.device("cpu") if parameter is None else parameter.device)
    if algorithm == "auto":
        raise ConfigError("conv 'auto' on a CPU is decided by measuring a call: use choose_conv_algorithm")
    for module in model.modules():
        if isinstance(module, TemporalConv):
            module.algorithm = algorithm
    return model


class SinusoidalEmbedding(nn.Module):
    """Sinusoidal step embedding ``[sin(t w_i), cos(t w_i)]`` with ``w_i = exp(-i ln(1e4) / (half - 1))``."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        if dim < 4 or dim % 2:
            raise ConfigError(f"the time-embedding size must be even and at least 4, got {dim}")
        half = dim // 2
        frequencies = torch.exp(torch.arange(half, dtype=torch.float32) * -(math.log(10000.0) / (half - 1)))
        self.register_buffer("frequencies", frequencies, persistent=False)

    def forward(self, t: torch.Tensor) -> torch.Tensor:
        angles = t.float()[:, None] * self.frequencies[None, :]
        return torch.cat([angles.sin(), angles.cos()], dim=-1)


def time_mlp(dim: int) -> nn.Sequential:
    """Step embedding: sinusoidal(dim) -> Linear(dim, 4 dim) -> Mish -> Linear(4 dim, dim)."""
    return nn.Sequential(SinusoidalEmbedding(dim), nn.Linear(dim, dim * 4), Mish(), nn.Linear(dim * 4, dim))


class Conv1dBlock(nn.Sequential):
    """Conv1d(kernel k, padding k // 2) -> GroupNorm(8 groups, fewer for narrow tiny layers) -> Mish."""

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, groups: int = 8) -> None:
        super().__init__(
            TemporalConv(in_channels, out_channels, kernel_size),
            nn.GroupNorm(math.gcd(groups, out_channels), out_channels),
            Mish(inplace=True),
        )


class ResidualTemporalBlock(nn.Module):
    """Two Conv1dBlocks (kernel 5); the projected time embedding is added after the first; 1x1 conv residual."""

    def __init__(self, in_channels: int, out_channels: int, embed_dim: int, kernel_size: int = 5) -> None:
        super().__init__()
        self.block1 = Conv1dBlock(in_channels, out_channels, kernel_size)
        self.block2 = Conv1dBlock(out_channels, out_channels, kernel_size)
        self.time_projection = nn.Sequential(Mish(), nn.Linear(embed_dim, out_channels))
        self.residual = (
            ShortSequenceConv1d(in_channels, out_channels, 1) if in_channels != out_channels else nn.Identity()
        )
        self.reference = False

    def forward(self, x: torch.Tensor, time_embedding: torch.Tensor) -> torch.Tensor:
        if self.reference:
            out = self.block1(x) + self.time_projection(time_embedding)[:, :, None]
            return self.block2(out) + self.residual(x)
        # block outputs are temporaries (the Mish saves its input, not its output): sum into them in place
        out = self.block1(x).add_(self.time_projection(time_embedding)[:, :, None])
        return self.block2(out).add_(self.residual(x))


class ChannelLayerNorm(nn.Module):
    """Layer norm over the channel axis of ``[B, C, H]`` with a per-channel gain and bias."""

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        self.gain = nn.Parameter(torch.ones(1, channels, 1))
        self.bias = nn.Parameter(torch.zeros(1, channels, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        var, mean = torch.var_mean(x, dim=1, unbiased=False, keepdim=True)
        return (x - mean) / (var + self.eps).sqrt() * self.gain + self.bias


class LinearAttention(nn.Module):
    """Residual, pre-normalized linear attention over time (4 heads of 32), as used for HalfCheetah:
    ``out = (v softmax_n(k)^T) q / sqrt(d)`` per head, summed into ``x`` after a 1x1 projection.

    On at most ``short_max_length`` steps (0 by default; :class:`TemporalUnet` sets it, ``reference`` switches it
    off) the same product is contracted the other way, ``v (softmax_n(k)^T q)``, through an ``[n, n]`` matrix instead
    of a ``[d, d]`` one, with the softmax taken over a transposed view (PyTorch's softmax over a last axis of 2-4
    elements is slow) and skipped at ``n = 1``, where it is exactly 1.
    """

    def __init__(self, channels: int, heads: int = 4, head_dim: int = 32) -> None:
        super().__init__()
        self.heads, self.scale = heads, head_dim**-0.5
        hidden = heads * head_dim
        self.norm = ChannelLayerNorm(channels)
        self.to_qkv = ShortSequenceConv1d(channels, hidden * 3, 1, bias=False)
        self.to_out = ShortSequenceConv1d(hidden, channels, 1)
        self.short_max_length = 0
        self.reference = False

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        batch, _, length = x.shape
        q, k, v = self.to_qkv(self.norm(x)).reshape(batch, 3, self.heads, -1, length).unbind(dim=1)
        q = q * self.scale
        if not self.reference and length <= self.short_max_length:
            out = _short_linear_attention(q, k, v)
        else:
            k = k.softmax(dim=-1)
            context = torch.einsum("bhdn,bhen->bhde", k, v)
            out = torch.einsum("bhde,bhdn->bhen", context, q)
        return x + self.to_out(out.reshape(batch, -1, length))


def _short_linear_attention(q: torch.Tensor, k: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``(v softmax_n(k)^T) q`` of ``[B, heads, d, n]`` tensors as ``v (softmax_n(k)^T q)``: equal by associativity,
    cheaper for ``n < d``. At ``n = 1`` the softmax is 1 and the product is ``v * sum_d q``."""
    if k.shape[-1] == 1:
        return v * q.sum(dim=-2, keepdim=True)
    weights = k.transpose(-1, -2).softmax(dim=-2)  # [B, h, n, d], normalised over n
    return v @ (weights @ q)  # [B, h, e, n] @ ([B, h, n, d] @ [B, h, d, n])


def innermost_length(horizon: int, dim_mults: tuple[int, ...]) -> int:
    """Steps at a U-Net's innermost level: ``horizon`` halved at every level but the last."""
    return horizon // 2 ** (len(dim_mults) - 1)


def check_horizon(horizon: int, dim_mults: tuple[int, ...]) -> None:
    """Raise a clear error unless ``horizon`` is divisible by ``2 ** (len(dim_mults) - 1)``."""
    factor = 2 ** (len(dim_mults) - 1)
    if horizon < 1 or horizon % factor:
        raise ConfigError(
            f"horizon {horizon} is not divisible by {factor} (2^(levels-1) for dim_mults {tuple(dim_mults)}); "
            f"use a multiple of {factor}, e.g. {max(factor, round(horizon / factor) * factor)}"
        )


class TemporalUnet(nn.Module):
    """The Diffuser denoiser: ``[B, H, C]`` noisy trajectories and steps ``[B]`` -> ``[B, H, C]``.

    Args:
        transition_dim: C = action_dim + observation_dim.
        dim: base width (32 in every published model).
        dim_mults: width multipliers per resolution level, e.g. (1, 2, 4, 8) or (1, 4, 8).
        attention: add linear attention after each residual pair (HalfCheetah).
        condition_dim: size of a condition vector (see :func:`~rediffuser.diffusion.gaussian.condition_features`)
            whose MLP embedding (Linear -> Mish -> Linear, as the step's) is added to the step embedding, so that
            every residual block sees the conditioned states; 0 (Diffuser's): none, the states reach the network
            only as the inpainted rows of its input.
    """

    def __init__(
        self,
        transition_dim: int,
        dim: int = 32,
        dim_mults: tuple[int, ...] = (1, 2, 4, 8),
        attention: bool = False,
        condition_dim: int = 0,
    ) -> None:
        super().__init__()
        self.dim_mults = tuple(dim_mults)
        self.condition_dim = condition_dim
        dims = [transition_dim, *(dim * m for m in dim_mults)]
        in_out = list(itertools.pairwise(dims))
        self.time_mlp = time_mlp(dim)
        if condition_dim:
            self.condition_mlp = nn.Sequential(nn.Linear(condition_dim, dim * 4), Mish(), nn.Linear(dim * 4, dim))

        def attend(channels: int) -> nn.Module:
            return LinearAttention(channels) if attention else nn.Identity()

        self.downs = nn.ModuleList()
        for level, (c_in, c_out) in enumerate(in_out):
            last = level == len(in_out) - 1
            self.downs.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(c_in, c_out, dim),
                        ResidualTemporalBlock(c_out, c_out, dim),
                        attend(c_out),
                        nn.Identity() if last else ShortSequenceConv1d(c_out, c_out, 3, stride=2, padding=1),
                    ]
                )
            )
        mid = dims[-1]
        self.mid1 = ResidualTemporalBlock(mid, mid, dim)
        self.mid_attention = attend(mid)
        self.mid2 = ResidualTemporalBlock(mid, mid, dim)
        self.ups = nn.ModuleList()
        for c_in, c_out in reversed(in_out[1:]):
            self.ups.append(
                nn.ModuleList(
                    [
                        ResidualTemporalBlock(c_out * 2, c_in, dim),
                        ResidualTemporalBlock(c_in, c_in, dim),
                        attend(c_in),
                        ShortSequenceConvTranspose1d(c_in, c_in, 4, stride=2, padding=1),
                    ]
                )
            )
        self.final = nn.Sequential(Conv1dBlock(dim, dim, 5), ShortSequenceConv1d(dim, transition_dim, 1))
        set_short_sequence_lengths(self)

    def takes_short_kernels(self, horizon: int) -> bool:
        """Whether a call on ``horizon`` steps runs any layer (its innermost level first) on the short-sequence
        kernels (see :func:`set_short_sequence_lengths`): float rounding differs from the oneDNN path there."""
        innermost = innermost_length(horizon, self.dim_mults)
        lengths = [
            m.short_max_length
            for m in self.modules()
            if isinstance(m, ShortSequenceConv1d | ShortSequenceConvTranspose1d) and not m.reference
        ]
        return innermost <= max(lengths, default=0)

    def forward(self, x: torch.Tensor, t: torch.Tensor, condition: torch.Tensor | None = None) -> torch.Tensor:
        """``condition``: ``[B, condition_dim]``, required when the network was built with a ``condition_dim``."""
        check_horizon(x.shape[1], self.dim_mults)
        x = x.transpose(1, 2)
        embedding = self.time_mlp(t)
        if self.condition_dim:
            if condition is None or condition.shape != (x.shape[0], self.condition_dim):
                got = None if condition is None else tuple(condition.shape)
                raise ValueError(
                    f"this U-Net embeds its conditions: pass a condition of shape "
                    f"({x.shape[0]}, {self.condition_dim}), not {got}"
                )
            embedding = embedding + self.condition_mlp(condition)
        skips = []
        for block1, block2, attention, downsample in self.downs:
            x = attention(block2(block1(x, embedding), embedding))
            skips.append(x)
            x = downsample(x)
        x = self.mid2(self.mid_attention(self.mid1(x, embedding)), embedding)
        for block1, block2, attention, upsample in self.ups:
            x = torch.cat([x, skips.pop()], dim=1)
            x = upsample(attention(block2(block1(x, embedding), embedding)))
        return self.final(x).transpose(1, 2)


class ValueNetwork(nn.Module):
    """Value of a noisy trajectory: the U-Net's down path, two width-halving blocks, then an MLP on [flat, t].

    The flattened size is computed from the real shapes (the reference computes it wrongly for long horizons).
    It takes the short-sequence kernels where its innermost level has at most :data:`SHORT_CONV_MAX_LENGTH` steps
    (HalfCheetah's H 4; not the H 32 tasks, whose value networks run as before bit for bit): a HalfCheetah value
    training step 2.0x (quick width) / 1.8x (paper), a 640-row call 3.0x / 4.7x on an AVX2 core
    (``benchmarks/results/short_horizon.json``).
    """

    def __init__(
        self, transition_dim: int, horizon: int, dim: int = 32, dim_mults: tuple[int, ...] = (1, 2, 4, 8)
    ) -> None:
        super().__init__()
        dims = [transition_dim, *(dim * m for m in dim_mults)]
        self.time_mlp = time_mlp(dim)
        self.blocks = nn.ModuleList(
            nn.ModuleList(
                [
                    ResidualTemporalBlock(c_in, c_out, dim),
                    ResidualTemporalBlock(c_out, c_out, dim),
                    ShortSequenceConv1d(c_out, c_out, 3, stride=2, padding=1),
                ]
            )
            for c_in, c_out in itertools.pairwise(dims)
        )
        mid = dims[-1]
        self.mid1 = ResidualTemporalBlock(mid, mid // 2, dim)
        self.mid_down1 = ShortSequenceConv1d(mid // 2, mid // 2, 3, stride=2, padding=1)
        self.mid2 = ResidualTemporalBlock(mid // 2, mid // 4, dim)
        self.mid_down2 = ShortSequenceConv1d(mid // 4, mid // 4, 3, stride=2, padding=1)
        length = horizon
        for _ in range(len(dim_mults) + 2):
            length = (length - 1) // 2 + 1
        flat = (mid // 4) * length
        self.horizon = horizon
        self.head = nn.Sequential(nn.Linear(flat + dim, flat // 2), Mish(), nn.Linear(flat // 2, 1))
        if innermost_length(horizon, dim_mults) <= SHORT_CONV_MAX_LENGTH:  # as the U-Net of this shape
            set_short_sequence_lengths(self)

    def forward(self, x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        if x.shape[1] != self.horizon:
            raise ConfigError(f"the value network was built for horizon {self.horizon}, got {x.shape[1]}")
        x = x.transpose(1, 2)
        embedding = self.time_mlp(t)
        for block1, block2, downsample in self.blocks:
            x = downsample(block2(block1(x, embedding), embedding))
        x = self.mid_down1(self.mid1(x, embedding))
        x = self.mid_down2(self.mid2(x, embedding))
        return self.head(torch.cat([x.flatten(1), embedding], dim=-1))


def parameter_count(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
