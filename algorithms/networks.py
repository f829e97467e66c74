"""Actor and critic MLPs, stored so that the hot path of a gradient step stays short.

Every network here is an *ensemble* of ``E`` MLPs of identical shape evaluated together: layer
``l`` holds one weight tensor ``[E, in, out]`` and one bias ``[E, 1, out]`` and runs as a single
``torch.baddbmm``. The twin critics of TD3 and SAC are one ensemble with ``E = 2`` (one forward, one
backward for both Q-heads); with per-tracker learners (``multi_agent="centralised"``) the ``N``
actors are one ensemble with ``E = N`` and the ``2N`` critics another. An ensemble with ``E = 1``
takes a plain ``torch.addmm`` path.

All parameters of one network are views into one flat buffer (``FlatParameters``) and so are their
gradients: zeroing the gradients, an Adam step (``algorithms.optim.FlatAdam``), a soft target update
and gradient clipping are each a handful of tensor operations on one contiguous tensor, instead of
a Python loop over parameter tensors. This is the largest single speed-up of the update (see
``docs/performance.md``).

Shapes: inputs and outputs carry the member axis first, ``[E, batch, features]``; an input with a
leading axis of 1 is shared by all members (broadcast without a copy).

Acting (a handful of rows per env step) runs the same MLPs in numpy on views of the same parameter
storage (``numpy_layers``, ``numpy_mlp``): at 8 rows a torch op costs ~5 us of dispatch, a numpy
op ~1 us, and acting was a third of the whole training loop's time.

Defaults follow the paper (Table I): hidden sizes [64, 32] with ReLU for actor and critic; the
deterministic actor ends in tanh; the SAC actor is a squashed Gaussian with its log-std clamped to
[-20, 2] (the public code's range).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

LOG_STD_MIN = -20.0
LOG_STD_MAX = 2.0
_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_LOG_2 = math.log(2.0)


class FlatParameters:
    """Parameters of given shapes packed into one contiguous buffer, gradients into another.

    ``params[i]`` is an ``nn.Parameter`` that views ``data``; its ``.grad`` views ``grad``, so
    autograd accumulates into ``grad`` in place (as DDP's ``gradient_as_bucket_view`` does). Never
    set the gradients to ``None``: zero ``grad`` instead.
    """

    def __init__(self, shapes: Sequence[Sequence[int]], device: torch.device | str = "cpu", requires_grad: bool = True):
        sizes = [math.prod(shape) for shape in shapes]
        self.data = torch.zeros(sum(sizes), device=device)
        self.grad = torch.zeros_like(self.data) if requires_grad else None
        self.params: list[nn.Parameter] = []
        offset = 0
        for shape, size in zip(shapes, sizes):
            param = nn.Parameter(self.data[offset : offset + size].view(*shape), requires_grad=requires_grad)
            if requires_grad:
                param.grad = self.grad[offset : offset + size].view(*shape)
            self.params.append(param)
            offset += size

    def zero_grad(self) -> None:
        self.grad.zero_()


class EnsembleMLP(nn.Module):
    """``num_members`` independent MLPs ``sizes[0] -> ... -> sizes[-1]`` with ReLU between layers.

    ``layers[l]`` is ``(weight, bias)``: ``[E, in, out]`` and ``[E, 1, out]``, or for one member
    ``[in, out]`` and ``[out]``.

    Each member is initialised like ``nn.Linear`` (weights and biases ~ U(-1/sqrt(in), 1/sqrt(in)))
    from ``generator``, so a seed fixes the initial parameters without touching torch's global RNG.
    """

    def __init__(
        self,
        num_members: int,
        sizes: Sequence[int],
        generator: torch.Generator | None = None,
        device: torch.device | str = "cpu",
        requires_grad: bool = True,
    ):
        super().__init__()
        if num_members < 1 or len(sizes) < 2 or min(sizes) < 1:
            raise ValueError(f"invalid ensemble: {num_members} members of sizes {list(sizes)}")
        self.num_members = num_members
        self.sizes = tuple(int(s) for s in sizes)
        shapes = []
        for fan_in, fan_out in zip(self.sizes[:-1], self.sizes[1:]):
            if num_members == 1:  # plain [in, out] and [out]: no per-member indexing node in autograd
                shapes += [(fan_in, fan_out), (fan_out,)]
            else:
                shapes += [(num_members, fan_in, fan_out), (num_members, 1, fan_out)]
        self.flat = FlatParameters(shapes, device=device, requires_grad=requires_grad)
        self.layers = [(self.flat.params[2 * i], self.flat.params[2 * i + 1]) for i in range(len(self.sizes) - 1)]
        # detached aliases of the same storage, made once: they follow every in-place update
        self._detached_layers = [(w.detach(), b.detach()) for w, b in self.layers]
        if self.flat.data.device.type == "cpu":
            self._numpy_layers = [(w.numpy(), b.numpy()) for w, b in self._detached_layers]
        for i, p in enumerate(self.flat.params):
            self.register_parameter(f"p{i}", p)
        with torch.no_grad():
            for (weight, bias), fan_in in zip(self.layers, self.sizes[:-1]):
                bound = 1.0 / math.sqrt(fan_in)
                weight.uniform_(-bound, bound, generator=generator)
                bias.uniform_(-bound, bound, generator=generator)

    def forward(self, x: torch.Tensor, detach_params: bool = False) -> torch.Tensor:
        """``x [E or 1, batch, in] -> [E, batch, out]``. ``detach_params`` makes the parameters
        constants: gradients flow to ``x`` only (the actor loss backpropagates through the critic
        this way without touching the critic's gradient buffer)."""
        layers = self._detached_layers if detach_params else self.layers
        last = len(layers) - 1
        if self.num_members == 1:
            h = x[0]
            for i, (w, b) in enumerate(layers):
                h = torch.addmm(b, h, w)
                if i < last:
                    h = torch.relu_(h)  # in place: the matmul's backward needs its inputs, not its output
            return h.unsqueeze(0)
        if x.shape[0] == 1:
            x = x.expand(self.num_members, -1, -1)
        for i, (w, b) in enumerate(layers):
            x = torch.baddbmm(b, x, w)
            if i < last:
                x = torch.relu_(x)
        return x


def numpy_layers(net: EnsembleMLP) -> list[tuple[np.ndarray, np.ndarray]]:
    """``EnsembleMLP.layers`` as numpy arrays: views of the live parameters on CPU (they follow
    every in-place update), a fresh host copy on other devices."""
    if net.flat.data.device.type == "cpu":
        return net._numpy_layers
    return [(w.detach().cpu().numpy(), b.detach().cpu().numpy()) for w, b in net.layers]


def numpy_mlp(layers: list[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """``EnsembleMLP.forward`` in numpy: ``x [E or 1, batch, in] -> [E, batch, out]`` (float32)."""
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        x = np.matmul(x, w)
        x += b
        if i < last:
            np.maximum(x, 0.0, out=x)
    return x


def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """Polyak averaging theta' <- (1 - tau) theta' + tau theta (Lillicrap et al.; tau = 0.01, Table I)."""
    with torch.no_grad():
        target.flat.data.lerp_(source.flat.data, tau)


class _Network(nn.Module):
    """A network whose parameters live in ``self.flat``; ``frozen_copy`` makes its target network."""

    flat: FlatParameters

    def frozen_copy(self):
        """Same architecture and parameters, no gradients (a target network)."""
        device = self.flat.data.device
        twin = type(self)(*self._args, generator=torch.Generator(device=device), device=device, requires_grad=False)
        twin.flat.data.copy_(self.flat.data)
        return twin


class DeterministicActor(_Network):
    """mu(o) = tanh(MLP(o)) in [-1, 1]^action_dim (DDPG, TD3)."""

    def __init__(self, num_members, obs_dim, action_dim, hidden_sizes, generator=None, device="cpu", requires_grad=True):
        super().__init__()
        self._args = (num_members, obs_dim, action_dim, hidden_sizes)
        self.net = EnsembleMLP(num_members, (obs_dim, *hidden_sizes, action_dim), generator, device, requires_grad)
        self.flat = self.net.flat

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(obs))

    def act(self, obs: np.ndarray) -> np.ndarray:
        """mu(o) in numpy, for acting: ``[E or 1, batch, obs_dim] -> [E, batch, action_dim]``."""
        return np.tanh(numpy_mlp(numpy_layers(self.net), obs))


def tanh_log_det_jacobian(pre_tanh: torch.Tensor) -> torch.Tensor:
    """sum_i log(1 - tanh(u_i)^2) over the last axis, computed stably as 2 (log 2 - u - softplus(-2u)).

    This is the log-determinant of the Jacobian of a = tanh(u) (Haarnoja et al. 2018, appendix C);
    the public code uses log(1 - a^2 + 1e-6) instead, which is biased near |a| = 1.
    """
    return (2.0 * (_LOG_2 - pre_tanh - nn.functional.softplus(-2.0 * pre_tanh))).sum(-1)


def gaussian_log_prob(noise: torch.Tensor, log_std: torch.Tensor) -> torch.Tensor:
    """log N(u; mean, std) summed over the last axis, written with the standard draw ``noise = (u - mean) / std``."""
    return (-0.5 * noise.square() - log_std - _HALF_LOG_2PI).sum(-1)


class SquashedGaussianActor(_Network):
    """pi(a|o): a = tanh(u), u ~ N(mean(o), std(o)) (SAC, Haarnoja et al. 2018).

    One MLP with ``2 * action_dim`` outputs provides the mean and the log-std heads (equivalent to two
    linear heads on the shared trunk, in one matmul). The log-std is clamped to [-20, 2].
    """

    def __init__(self, num_members, obs_dim, action_dim, hidden_sizes, generator=None, device="cpu", requires_grad=True):
        super().__init__()
        self._args = (num_members, obs_dim, action_dim, hidden_sizes)
        self.action_dim = action_dim
        self.net = EnsembleMLP(num_members, (obs_dim, *hidden_sizes, 2 * action_dim), generator, device, requires_grad)
        self.flat = self.net.flat

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and clamped log-std of the pre-tanh Gaussian, each ``[E, batch, action_dim]``."""
        out = self.net(obs)
        mean, log_std = out.split(self.action_dim, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, obs: torch.Tensor, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised sample and its log-probability: ``([E, batch, action_dim], [E, batch])``.

        log pi(a) = log N(u) - sum log(1 - tanh(u)^2), u = mean + std * noise, expanded as
        sum(-noise^2 / 2 - log 2pi / 2 - 2 log 2) + sum(2 (u + softplus(-2u)) - log std): the first
        sum is a constant for autograd (the same value as ``gaussian_log_prob(noise, log_std) -
        tanh_log_det_jacobian(u)``; see the tests)."""
        mean, log_std = self(obs)
        noise = torch.randn(mean.shape, generator=generator, device=mean.device)
        pre_tanh = torch.addcmul(mean, log_std.exp(), noise)
        constant = (noise.square() * -0.5 - (_HALF_LOG_2PI + 2.0 * _LOG_2)).sum(-1)
        log_prob = (2.0 * (pre_tanh + nn.functional.softplus(-2.0 * pre_tanh)) - log_std).sum(-1) + constant
        return torch.tanh(pre_tanh), log_prob

    def act(self, obs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Acting in numpy: without ``rng`` the evaluation action tanh(mean) (the public code uses
        clamp(mean, -1, 1)), with it a sample tanh(mean + std * noise)."""
        out = numpy_mlp(numpy_layers(self.net), obs)
        mean = out[..., : self.action_dim]
        if rng is None:
            return np.tanh(mean)
        log_std = np.clip(out[..., self.action_dim :], LOG_STD_MIN, LOG_STD_MAX)
        return np.tanh(mean + np.exp(log_std) * rng.standard_normal(mean.shape, dtype=np.float32))


class QEnsemble(_Network):
    """``num_q`` groups of ``num_members`` Q-functions Q(x) on critic inputs x = [obs, actions].

    ``forward(x)`` with ``x [1 or num_members, batch, in]`` returns ``[num_q, num_members, batch]``:
    the same input goes to all ``num_q`` heads of a member (twin critics: ``num_q = 2``).
    """

    def __init__(self, num_q, num_members, in_dim, hidden_sizes, generator=None, device="cpu", requires_grad=True):
        super().__init__()
        self._args = (num_q, num_members, in_dim, hidden_sizes)
        self.num_q = num_q
        self.num_members = num_members
        self.net = EnsembleMLP(num_q * num_members, (in_dim, *hidden_sizes, 1), generator, device, requires_grad)
        self.flat = self.net.flat

    def forward(self, x: torch.Tensor, detach_params: bool = False) -> torch.Tensor:
        if x.shape[0] != 1 and self.num_q > 1:
            x = x.repeat(self.num_q, 1, 1)
        q = self.net(x, detach_params=detach_params)
        return q.view(self.num_q, self.num_members, -1)
