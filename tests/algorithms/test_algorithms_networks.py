"""Networks, the flat-buffer Adam and the soft update (algorithms.networks, algorithms.optim)."""

import math

import numpy as np
import pytest
import torch

from algorithms.networks import (
    LOG_STD_MAX,
    LOG_STD_MIN,
    DeterministicActor,
    EnsembleMLP,
    QEnsemble,
    SquashedGaussianActor,
    gaussian_log_prob,
    soft_update,
    tanh_log_det_jacobian,
)
from algorithms.optim import FlatAdam


def _numerical_log_det_jacobian(u: torch.Tensor, h: float = 1e-6) -> torch.Tensor:
    """log|det J| of a = tanh(u) per row, from central finite differences of the full map."""
    out = []
    for row in u:
        dim = row.shape[0]
        jac = torch.empty(dim, dim, dtype=torch.float64)
        for j in range(dim):
            step = torch.zeros(dim, dtype=torch.float64)
            step[j] = h
            jac[:, j] = (torch.tanh(row + step) - torch.tanh(row - step)) / (2 * h)
        out.append(torch.linalg.slogdet(jac).logabsdet)
    return torch.stack(out)


def test_tanh_log_prob_correction_matches_numerical_jacobian():
    g = torch.Generator().manual_seed(0)
    mean = torch.randn(64, 3, generator=g, dtype=torch.float64)
    log_std = torch.empty(64, 3, dtype=torch.float64).uniform_(-2.0, 1.0, generator=g)
    noise = torch.randn(64, 3, generator=g, dtype=torch.float64)
    u = mean + log_std.exp() * noise
    ours = gaussian_log_prob(noise, log_std) - tanh_log_det_jacobian(u)
    reference = torch.distributions.Normal(mean, log_std.exp()).log_prob(u).sum(-1) - _numerical_log_det_jacobian(u)
    assert torch.allclose(ours, reference, atol=1e-6)
    # stable where log(1 - tanh(u)^2) underflows in float32 (|u| = 12: 1 - tanh^2 rounds to 0)
    big = torch.tensor([[12.0], [-12.0]])
    assert torch.isfinite(tanh_log_det_jacobian(big)).all()
    assert torch.allclose(tanh_log_det_jacobian(big), torch.full((2,), math.log(4.0) - 24.0), atol=1e-4)


def test_squashed_gaussian_sample_log_prob_is_the_density_of_the_returned_action():
    actor = SquashedGaussianActor(1, 4, 2, (16, 8), generator=torch.Generator().manual_seed(1))
    obs = torch.randn(1, 32, 4, generator=torch.Generator().manual_seed(2))
    action, log_prob = actor.sample(obs, torch.Generator().manual_seed(3))
    mean, log_std = actor(obs)
    noise = torch.randn(mean.shape, generator=torch.Generator().manual_seed(3))
    u = (mean + log_std.exp() * noise).double()[0]
    assert torch.allclose(action[0].double(), torch.tanh(u), atol=1e-6)
    reference = (
        torch.distributions.Normal(mean.double()[0], log_std.exp().double()[0]).log_prob(u).sum(-1)
        - _numerical_log_det_jacobian(u)
    )
    assert torch.allclose(log_prob[0].double(), reference, atol=1e-4)


@pytest.mark.parametrize("members", [1, 3])
def test_numpy_acting_matches_the_torch_networks(members):
    """Acting runs in numpy on views of the live parameters: same outputs, and it follows updates."""
    obs = torch.randn(members, 9, 4, generator=torch.Generator().manual_seed(0))
    deterministic = DeterministicActor(members, 4, 2, (16, 8), generator=torch.Generator().manual_seed(1))
    assert np.allclose(deterministic.act(obs.numpy()), deterministic(obs).detach().numpy(), atol=1e-6)
    gaussian = SquashedGaussianActor(members, 4, 2, (16, 8), generator=torch.Generator().manual_seed(2))
    mean, log_std = gaussian(obs)
    assert np.allclose(gaussian.act(obs.numpy()), torch.tanh(mean).detach().numpy(), atol=1e-6)
    with torch.no_grad():
        gaussian.flat.data.mul_(0.5)
    mean, log_std = gaussian(obs)
    assert np.allclose(gaussian.act(obs.numpy()), torch.tanh(mean).detach().numpy(), atol=1e-6)
    rng = np.random.default_rng(3)
    noise = np.random.default_rng(3).standard_normal(mean.shape, dtype=np.float32)
    expected = torch.tanh(mean + log_std.exp() * torch.from_numpy(noise)).detach().numpy()
    assert np.allclose(gaussian.act(obs.numpy(), rng), expected, atol=1e-5)
    shared = obs[:1].numpy()  # one input for all members broadcasts
    assert gaussian.act(shared).shape == (members, 9, 2)


def test_log_std_is_clamped():
    actor = SquashedGaussianActor(1, 3, 1, (8,))
    with torch.no_grad():
        actor.net.layers[-1][1].fill_(1e3)  # huge positive log-std bias
    _, log_std = actor(torch.zeros(1, 5, 3))
    assert torch.all(log_std == LOG_STD_MAX)
    with torch.no_grad():
        actor.net.layers[-1][1].fill_(-1e3)
    _, log_std = actor(torch.zeros(1, 5, 3))
    assert torch.all(log_std == LOG_STD_MIN)


def test_ensemble_members_are_independent_mlps_with_relu():
    net = EnsembleMLP(3, (5, 7, 4, 2), generator=torch.Generator().manual_seed(0))
    x = torch.randn(3, 6, 5)
    out = net(x)
    for k in range(3):
        h = x[k]
        for i, (w, b) in enumerate(net.layers):
            h = h @ w[k] + b[k]
            if i < len(net.layers) - 1:
                h = torch.relu(h)
        assert torch.allclose(out[k], h, atol=1e-6)
    # a leading axis of 1 is shared by every member
    shared = torch.randn(1, 6, 5)
    assert torch.allclose(net(shared), net(shared.expand(3, -1, -1)))


def test_default_init_bounds_and_seed():
    a = EnsembleMLP(2, (10, 64, 32, 1), generator=torch.Generator().manual_seed(5))
    b = EnsembleMLP(2, (10, 64, 32, 1), generator=torch.Generator().manual_seed(5))
    assert torch.equal(a.flat.data, b.flat.data)
    for (w, bias), fan_in in zip(a.layers, (10, 64, 32)):
        bound = 1 / math.sqrt(fan_in)
        assert w.abs().max() <= bound and bias.abs().max() <= bound
        assert w.abs().max() > 0.8 * bound


def test_gradients_accumulate_in_the_flat_buffer():
    net = EnsembleMLP(2, (3, 8, 1), generator=torch.Generator().manual_seed(0))
    x = torch.randn(2, 10, 3)
    net(x).square().sum().backward()
    reference = torch.autograd.grad(net(x).square().sum(), net.flat.params)
    flat_reference = torch.cat([g.reshape(-1) for g in reference])
    assert torch.allclose(net.flat.grad, flat_reference)
    assert all(p.grad.data_ptr() >= net.flat.grad.data_ptr() for p in net.flat.params)
    net.flat.zero_grad()
    assert net.flat.grad.abs().sum() == 0


def test_detached_critic_passes_gradient_to_input_only():
    critic = QEnsemble(2, 1, 4, (8, 8))
    x = torch.randn(1, 5, 4, requires_grad=True)
    critic(x, detach_params=True).sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0
    assert critic.flat.grad.abs().sum() == 0


def test_deterministic_actor_is_bounded():
    actor = DeterministicActor(1, 3, 2, (16,))
    with torch.no_grad():
        actor.net.layers[-1][1].fill_(50.0)
    a = actor(torch.randn(1, 100, 3) * 100)
    assert a.abs().max() <= 1.0


def test_flat_adam_matches_torch_adam_bit_for_bit():
    torch.manual_seed(0)
    net = EnsembleMLP(2, (4, 16, 1), generator=torch.Generator().manual_seed(1))
    reference = [p.detach().clone().requires_grad_(True) for p in net.flat.params]
    ours = FlatAdam(net.flat, lr=1e-3)
    theirs = torch.optim.Adam(reference, lr=1e-3, foreach=False)
    for step in range(20):
        x = torch.randn(2, 8, 4)
        ours.zero_grad()
        net(x).square().mean().backward()
        ours.step()
        theirs.zero_grad()
        h = x
        for i in range(0, len(reference), 2):
            h = torch.baddbmm(reference[i + 1], h, reference[i])
            if i + 2 < len(reference):
                h = torch.relu(h)
        h.square().mean().backward()
        theirs.step()
        for p, q in zip(net.flat.params, reference):
            assert torch.equal(p.detach(), q.detach()), f"differs at step {step}"


def test_flat_adam_gradient_clipping_scales_to_max_norm():
    net = EnsembleMLP(1, (3, 4, 1))
    opt = FlatAdam(net.flat, lr=0.0, max_grad_norm=0.5)
    net.flat.grad.fill_(10.0)
    opt.step()
    assert net.flat.grad.norm().item() == pytest.approx(0.5, rel=1e-5)


def test_soft_update_arithmetic():
    source = EnsembleMLP(2, (3, 5, 1), generator=torch.Generator().manual_seed(0))
    target = EnsembleMLP(2, (3, 5, 1), generator=torch.Generator().manual_seed(1), requires_grad=False)
    before = target.flat.data.clone()
    soft_update(target, source, 0.01)
    assert torch.allclose(target.flat.data, 0.99 * before + 0.01 * source.flat.data, rtol=0, atol=1e-7)
    assert not torch.equal(target.flat.data, before)
    soft_update(target, source, 1.0)
    assert torch.equal(target.flat.data, source.flat.data)


def test_frozen_copy_is_equal_and_gradient_free():
    critic = QEnsemble(2, 1, 4, (8, 8), generator=torch.Generator().manual_seed(0))
    target = critic.frozen_copy()
    assert torch.equal(target.flat.data, critic.flat.data)
    assert target.flat.data.data_ptr() != critic.flat.data.data_ptr()
    assert not any(p.requires_grad for p in target.flat.params)
    x = torch.randn(1, 7, 4)
    assert torch.equal(target(x), critic(x).detach())
    assert target(x).shape == (2, 1, 7)


def test_building_networks_leaves_the_global_rng_alone():
    """Building networks must not consume torch's global generator (seeding is per learner)."""
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    SquashedGaussianActor(1, 4, 1, (8,), generator=torch.Generator().manual_seed(0)).frozen_copy()
    assert torch.equal(torch.rand(3), expected)
