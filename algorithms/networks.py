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


def standard_normal(shape, generator, device: torch.device | str = "cpu") -> torch.Tensor:
    """N(0, 1) noise of ``shape`` from ``generator``, or from a list of generators, one per equal
    slice of the leading (member) axis: a seed ensemble's engine draws each seed's slice from that
    seed's own generator, the numbers the seed alone would draw (``algorithms.seeds``)."""
    if isinstance(generator, (list, tuple)):
        part = (shape[0] // len(generator), *shape[1:])
        return torch.cat([torch.randn(part, generator=g, device=device) for g in generator])
    return torch.randn(shape, generator=generator, device=device)


def squashed_gaussian_action(out: np.ndarray, action_dim: int, rng: np.random.Generator | None) -> np.ndarray:
    """Actions from a Gaussian actor's raw output ``[..., 2 * action_dim]`` (mean, log-std) in
    numpy: tanh(mean) without ``rng``, else a sample tanh(mean + std * noise)."""
    mean = out[..., :action_dim]
    if rng is None:
        return np.tanh(mean)
    log_std = np.clip(out[..., action_dim:], LOG_STD_MIN, LOG_STD_MAX)
    return np.tanh(mean + np.exp(log_std) * rng.standard_normal(mean.shape, dtype=np.float32))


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

    def sample(self, obs: torch.Tensor, generator=None) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised sample and its log-probability: ``([E, batch, action_dim], [E, batch])``.

        log pi(a) = log N(u) - sum log(1 - tanh(u)^2), u = mean + std * noise, expanded as
        sum(-noise^2 / 2 - log 2pi / 2 - 2 log 2) + sum(2 (u + softplus(-2u)) - log std): the first
        sum is a constant for autograd (the same value as ``gaussian_log_prob(noise, log_std) -
        tanh_log_det_jacobian(u)``; see the tests). ``generator``: a ``torch.Generator``, or one per
        seed of a seed ensemble (``standard_normal``)."""
        mean, log_std = self(obs)
        noise = standard_normal(mean.shape, generator, mean.device)
        pre_tanh = torch.addcmul(mean, log_std.exp(), noise)
        constant = (noise.square() * -0.5 - (_HALF_LOG_2PI + 2.0 * _LOG_2)).sum(-1)
        log_prob = (2.0 * (pre_tanh + nn.functional.softplus(-2.0 * pre_tanh)) - log_std).sum(-1) + constant
        return torch.tanh(pre_tanh), log_prob

    def act(self, obs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Acting in numpy: without ``rng`` the evaluation action tanh(mean) (the public code uses
        clamp(mean, -1, 1)), with it a sample tanh(mean + std * noise)."""
        return squashed_gaussian_action(numpy_mlp(numpy_layers(self.net), obs), self.action_dim, rng)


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


# --- DeepSets networks over per-entity features: any number of trackers N and targets M


def _mlp_shapes(num_members: int, sizes: Sequence[int]) -> list[tuple[int, ...]]:
    """Parameter shapes of one ensemble MLP, laid out as ``EnsembleMLP`` lays them out."""
    shapes: list[tuple[int, ...]] = []
    for fan_in, fan_out in zip(sizes[:-1], sizes[1:]):
        if num_members == 1:
            shapes += [(fan_in, fan_out), (fan_out,)]
        else:
            shapes += [(num_members, fan_in, fan_out), (num_members, 1, fan_out)]
    return shapes


def _ensemble_forward(layers, x: torch.Tensor, num_members: int, relu_last: bool) -> torch.Tensor:
    """``EnsembleMLP.forward`` on the given ``(weight, bias)`` layers: ``[E or 1, rows, in] -> [E, rows, out]``,
    with a ReLU after the last layer too when ``relu_last``."""
    last = len(layers) - 1
    if num_members == 1:
        h = x[0]
        for i, (w, b) in enumerate(layers):
            h = torch.addmm(b, h, w)
            if i < last or relu_last:
                h = torch.relu_(h)
        return h.unsqueeze(0)
    if x.shape[0] == 1:
        x = x.expand(num_members, -1, -1)
    for i, (w, b) in enumerate(layers):
        x = torch.baddbmm(b, x, w)
        if i < last or relu_last:
            x = torch.relu_(x)
    return x


def _numpy_forward(layers, x: np.ndarray, relu_last: bool) -> np.ndarray:
    """``_ensemble_forward`` in numpy (``numpy_mlp`` with the optional last ReLU)."""
    last = len(layers) - 1
    for i, (w, b) in enumerate(layers):
        x = np.matmul(x, w)
        x += b
        if i < last or relu_last:
            np.maximum(x, 0.0, out=x)
    return x


class _DeepSetsNetwork(_Network):
    """An ensemble of ``num_members`` DeepSets networks (Zaheer et al. 2017) on the entity tokens of
    ``algorithms.entities.entity_features``::

        phi_target(token) for every target, phi_tracker(token) for every other tracker (MLPs with a
        ReLU on their output, shared across the entities of a kind), each set pooled by mean and by
        max (an empty set, N = 1, pools to zeros), concatenated, [extra inputs], then rho (an MLP).

    The pooled vector has ``4 * entity_sizes[-1]`` features whatever N and M are, so the same weights
    run on any layout with the same velocity slots: ``layout`` is only how the observation is cut
    (assignable; ``frozen_copy`` copies the current one). All parameters are views into ``self.flat``
    (phi_target's layers, phi_tracker's, then rho's), initialised in that order like ``nn.Linear``.
    """

    def __init__(
        self, num_members, layout, extra_dim, out_dim, hidden_sizes, entity_sizes,
        generator=None, device="cpu", requires_grad=True,
    ):  # fmt: skip
        super().__init__()
        from algorithms.entities import TRACKER_FEATURES

        if num_members < 1 or not entity_sizes or min(entity_sizes) < 1 or min(hidden_sizes, default=1) < 1:
            raise ValueError(f"invalid DeepSets network: {num_members} members, entity sizes {list(entity_sizes)}")
        self.num_members = num_members
        self.entity_sizes = tuple(int(s) for s in entity_sizes)
        self.hidden_sizes = tuple(int(s) for s in hidden_sizes)
        self.target_sizes = (layout.target_features, *self.entity_sizes)
        self.tracker_sizes = (TRACKER_FEATURES, *self.entity_sizes)
        self.pooled_dim = 4 * self.entity_sizes[-1]
        self.head_sizes = (self.pooled_dim + extra_dim, *self.hidden_sizes, out_dim)
        self._layout = layout
        groups = (self.target_sizes, self.tracker_sizes, self.head_sizes)
        self.flat = FlatParameters(
            [shape for sizes in groups for shape in _mlp_shapes(num_members, sizes)], device=device, requires_grad=requires_grad
        )
        params, self._groups, start = self.flat.params, [], 0
        for sizes in groups:
            count = len(sizes) - 1
            self._groups.append([(params[start + 2 * i], params[start + 2 * i + 1]) for i in range(count)])
            start += 2 * count
        self._detached_groups = [[(w.detach(), b.detach()) for w, b in layers] for layers in self._groups]
        if self.flat.data.device.type == "cpu":
            self._numpy_groups = [[(w.numpy(), b.numpy()) for w, b in layers] for layers in self._detached_groups]
        for i, p in enumerate(params):
            self.register_parameter(f"p{i}", p)
        with torch.no_grad():
            for layers, sizes in zip(self._groups, groups):
                for (weight, bias), fan_in in zip(layers, sizes[:-1]):
                    bound = 1.0 / math.sqrt(fan_in)
                    weight.uniform_(-bound, bound, generator=generator)
                    bias.uniform_(-bound, bound, generator=generator)

    @property
    def layout(self):
        """The ``EntityLayout`` the observations are cut by."""
        return self._layout

    @layout.setter
    def layout(self, layout) -> None:
        if layout.target_features != self.target_sizes[0]:
            raise ValueError(
                f"layout {layout.describe()} has {layout.target_features} features per target; this network "
                f"was built for {self.target_sizes[0]} (the estimator must carry velocity or not, as in training)"
            )
        self._layout = layout

    def numpy_groups(self) -> list[list[tuple[np.ndarray, np.ndarray]]]:
        """The layers of phi_target, phi_tracker and rho as numpy arrays (live views on CPU)."""
        if self.flat.data.device.type == "cpu":
            return self._numpy_groups
        return [[(w.cpu().numpy(), b.cpu().numpy()) for w, b in layers] for layers in self._detached_groups]

    def _pool(self, tokens: torch.Tensor, layers) -> list[torch.Tensor]:
        """``[E', B, K, F] -> [mean, max]``, each ``[E, B, H]``: the encoded set pooled (zeros for K = 0)."""
        e_in, batch, count = tokens.shape[0], tokens.shape[1], tokens.shape[2]
        if count == 0:
            return [tokens.new_zeros((self.num_members, batch, 2 * self.entity_sizes[-1]))]
        encoded = _ensemble_forward(layers, tokens.reshape(e_in, batch * count, -1), self.num_members, True)
        encoded = encoded.view(self.num_members, batch, count, -1)
        return [encoded.mean(2), encoded.amax(2)]

    def _forward(self, obs: torch.Tensor, extra: torch.Tensor | None = None, detach_params: bool = False) -> torch.Tensor:
        """rho([pooled targets, pooled trackers, extra]) for observations ``[E or 1, B, obs_dim]``
        (and ``extra [E or 1, B, extra_dim]``): ``[E, B, out]``. The pieces are joined by one cat."""
        from algorithms.entities import entity_features

        groups = self._detached_groups if detach_params else self._groups
        targets, trackers = entity_features(obs, self._layout)
        pieces = self._pool(targets, groups[0]) + self._pool(trackers, groups[1])
        if extra is not None:
            pieces.append(extra if extra.shape[0] == self.num_members else extra.expand(self.num_members, -1, -1))
        return _ensemble_forward(groups[2], torch.cat(pieces, -1), self.num_members, False)

    def _numpy_pool(self, tokens: np.ndarray, layers) -> np.ndarray:
        e_in, batch, count = tokens.shape[:3]
        if count == 0:
            return [np.zeros((self.num_members, batch, 2 * self.entity_sizes[-1]), np.float32)]
        encoded = _numpy_forward(layers, tokens.reshape(e_in, batch * count, -1), True)
        encoded = encoded.reshape(self.num_members, batch, count, -1)
        total = np.add.reduce(encoded, 2)
        total *= np.float32(1.0 / count)
        return [total, np.maximum.reduce(encoded, 2)]

    def _numpy_forward(self, obs: np.ndarray) -> np.ndarray:
        """``_forward`` without extra inputs, in numpy (acting)."""
        from algorithms.entities import entity_features

        groups = self.numpy_groups()
        targets, trackers = entity_features(np.asarray(obs, dtype=np.float32), self._layout)
        pooled = np.concatenate(self._numpy_pool(targets, groups[0]) + self._numpy_pool(trackers, groups[1]), -1)
        return _numpy_forward(groups[2], pooled, False)


class DeepSetsGaussianActor(_DeepSetsNetwork):
    """``SquashedGaussianActor`` on a DeepSets trunk: the same ``forward`` / ``sample`` / ``act``
    contract (``[E or 1, batch, obs_dim]`` in, ``[E, batch, action_dim]`` out) for observations of
    any N x M of ``layout``'s kind. rho's ``2 * action_dim`` outputs are the mean and log-std heads."""

    def __init__(self, num_members, layout, action_dim, hidden_sizes, entity_sizes=(64, 64), generator=None, device="cpu", requires_grad=True):
        super().__init__(num_members, layout, 0, 2 * action_dim, hidden_sizes, entity_sizes, generator, device, requires_grad)
        self.action_dim = action_dim

    @property
    def _args(self):
        return (self.num_members, self.layout, self.action_dim, self.hidden_sizes, self.entity_sizes)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self._forward(obs)
        mean, log_std = out.split(self.action_dim, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    sample = SquashedGaussianActor.sample

    def act(self, obs: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """``SquashedGaussianActor.act`` (tanh(mean), or a sample with ``rng``) in numpy."""
        return squashed_gaussian_action(self._numpy_forward(obs), self.action_dim, rng)


class DeepSetsDeterministicActor(_DeepSetsNetwork):
    """``DeterministicActor`` (mu(o) = tanh(rho(...))) on a DeepSets trunk (DDPG, TD3)."""

    def __init__(self, num_members, layout, action_dim, hidden_sizes, entity_sizes=(64, 64), generator=None, device="cpu", requires_grad=True):
        super().__init__(num_members, layout, 0, action_dim, hidden_sizes, entity_sizes, generator, device, requires_grad)
        self.action_dim = action_dim

    @property
    def _args(self):
        return (self.num_members, self.layout, self.action_dim, self.hidden_sizes, self.entity_sizes)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self._forward(obs))

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.tanh(self._numpy_forward(obs))


class DeepSetsQEnsemble(_DeepSetsNetwork):
    """``QEnsemble`` on DeepSets trunks: ``num_q`` groups of ``num_members`` Q-functions on critic
    inputs ``x = [obs, action]`` (``[1 or num_members, batch, obs_dim + action_dim]``) returning
    ``[num_q, num_members, batch]``. The action joins after pooling (rho's input is
    ``[pooled, action]``); the observation part is a constant for autograd."""

    def __init__(self, num_q, num_members, layout, action_dim, hidden_sizes, entity_sizes=(64, 64), generator=None, device="cpu", requires_grad=True):
        super().__init__(num_q * num_members, layout, action_dim, 1, hidden_sizes, entity_sizes, generator, device, requires_grad)
        self.num_q, self.num_policies, self.action_dim = num_q, num_members, action_dim

    @property
    def _args(self):
        return (self.num_q, self.num_policies, self.layout, self.action_dim, self.hidden_sizes, self.entity_sizes)

    def forward(self, x: torch.Tensor, detach_params: bool = False) -> torch.Tensor:
        obs_dim = self.layout.obs_dim
        if x.shape[-1] != obs_dim + self.action_dim:
            raise ValueError(
                f"critic input has {x.shape[-1]} features; layout {self.layout.describe()} and "
                f"{self.action_dim} action(s) give {obs_dim + self.action_dim}"
            )
        if x.shape[0] != 1 and self.num_q > 1:
            x = x.repeat(self.num_q, 1, 1)
        q = self._forward(x[..., :obs_dim].detach(), x[..., obs_dim:], detach_params)
        return q.view(self.num_q, self.num_policies, -1)
