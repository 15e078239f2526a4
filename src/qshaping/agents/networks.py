"""Population-stacked MLPs: every weight has a leading member dimension ``P``.

One forward pass of ``P`` members is one batched matmul per layer (``torch.baddbmm``), so a population costs
about what one agent costs on hardware with spare parallelism. Each member is initialised from its own torch
generator, exactly as ``torch.nn.Linear`` would initialise it (U(-1/sqrt(fan_in), 1/sqrt(fan_in)) for weights
and biases), so member ``i`` of a population equals a single agent built with member ``i``'s generator.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn


class StackedLinear(nn.Module):
    """``P`` independent linear layers: ``y[p] = x[p] @ W[p] + b[p]`` for ``x`` of shape (P, B, in).

    ``compute_dtype=torch.bfloat16`` runs the matmul in bfloat16 (fp32 accumulation; weights, gradients and
    Adam stay fp32): on CPUs with AMX or AVX512-BF16 a 256x256 layer is then ~4x faster. Such a layer returns
    bfloat16 (the ReLU after it touches half the bytes); an fp32 layer casts its input back to fp32.
    """

    def __init__(self, n_members: int, fan_in: int, fan_out: int, generators: Sequence[torch.Generator],
                 compute_dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        self.compute_dtype = compute_dtype
        if len(generators) != n_members:
            raise ValueError(f"need one generator per member ({n_members}), got {len(generators)}")
        bound = 1.0 / math.sqrt(fan_in)
        w = torch.empty(n_members, fan_in, fan_out)
        b = torch.empty(n_members, 1, fan_out)
        for p, g in enumerate(generators):
            # Same distribution as nn.Linear's default init; drawn member by member from its own stream.
            w[p].uniform_(-bound, bound, generator=g)
            b[p].uniform_(-bound, bound, generator=g)
        self.weight = nn.Parameter(w)
        self.bias = nn.Parameter(b)

    def forward(self, x: torch.Tensor, exact: bool = False) -> torch.Tensor:
        """``exact=True`` computes in fp32 whatever ``compute_dtype`` is (``x`` must then be fp32)."""
        if exact or self.compute_dtype == torch.float32:
            return torch.baddbmm(self.bias, x, self.weight)
        dt = self.compute_dtype
        return torch.baddbmm(self.bias.to(dt), x.to(dt), self.weight.to(dt))


class StackedLayerNorm(nn.Module):
    """Layer normalisation over the features of each row, with a per-member affine map (initialised 1, 0).

    Computed in fp32 whatever the input dtype. Used after the critic's hidden layers when
    ``TD3Config.critic_layer_norm`` is set (Ball et al. 2023, RLPD: it bounds how far Q extrapolates to
    actions the data does not cover).
    """

    def __init__(self, n_members: int, features: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.features, self.eps = features, eps
        self.weight = nn.Parameter(torch.ones(n_members, 1, features))
        self.bias = nn.Parameter(torch.zeros(n_members, 1, features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.nn.functional.layer_norm(x.float(), (self.features,), eps=self.eps) * self.weight + self.bias


class StackedMLP(nn.Module):
    """ReLU MLP with stacked members; optional ``tanh`` on the output (the actor's squashing).

    ``hidden_dtype`` is the matmul dtype of the hidden-to-hidden layers only; the input layer (raw
    observations and actions) and the output layer (Q values, actions) always compute in fp32.
    """

    def __init__(self, n_members: int, sizes: Sequence[int], generators: Sequence[torch.Generator],
                 tanh_output: bool = False, hidden_dtype: torch.dtype = torch.float32,
                 layer_norm: bool = False) -> None:
        """``layer_norm``: a :class:`StackedLayerNorm` between every hidden layer and its ReLU."""
        super().__init__()
        n = len(sizes) - 1
        self.layers = nn.ModuleList(
            StackedLinear(n_members, i, o, generators, hidden_dtype if 0 < k < n - 1 else torch.float32)
            for k, (i, o) in enumerate(zip(sizes[:-1], sizes[1:])))
        self.norms = nn.ModuleList(StackedLayerNorm(n_members, o) for o in sizes[1:-1]) if layer_norm else None
        self.tanh_output = tanh_output

    def forward(self, x: torch.Tensor, exact: bool = False) -> torch.Tensor:
        """``exact=True``: every layer in fp32 (used for acting, where the casts would cost more than the
        bfloat16 matmuls save on a batch of one row per member)."""
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            x = layer(x, exact)
            if i < last:
                if self.norms is not None:
                    x = self.norms[i](x)
                # Cast for the next layer before the ReLU (which then, and in backward, touches half the bytes
                # when the next layer is bfloat16); in place: baddbmm's backward needs its inputs only.
                x = torch.relu_(x if exact else x.to(self.layers[i + 1].compute_dtype))
        return torch.tanh(x) if self.tanh_output else x


def select_members(module: nn.Module, index: torch.Tensor) -> None:
    """Keep (and reorder) the members ``index`` of every stacked parameter of ``module``, in place."""
    for layer in module.modules():
        if isinstance(layer, (StackedLinear, StackedLayerNorm)):
            layer.weight = nn.Parameter(layer.weight.detach()[index].clone())
            layer.bias = nn.Parameter(layer.bias.detach()[index].clone())


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging: ``target <- tau * source + (1 - tau) * target``."""
    with torch.no_grad():
        t_params = list(target.parameters())
        s_params = list(source.parameters())
        torch._foreach_mul_(t_params, 1.0 - tau)
        torch._foreach_add_(t_params, s_params, alpha=tau)
