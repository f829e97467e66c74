"""The pieces of a gradient step that DDPG, TD3 and SAC share, each written once and called by name
from the algorithms' ``_gradient_step``: the TD target, the critic fit, per-seed loss sums, and
when the actor and the target networks are due (``policy_delay``, ``delay_unit``)."""

from __future__ import annotations

import torch

from algorithms.optim import FlatAdam


def td_target(rewards: torch.Tensor, terminated: torch.Tensor, next_value: torch.Tensor, gamma: float) -> torch.Tensor:
    """y = r + gamma (1 - terminated) V(s'). A truncated (time-limit) transition is not terminated,
    so it bootstraps from V(s') of its real last observation."""
    return torch.addcmul(rewards, 1.0 - terminated, next_value, value=gamma)


def mse_per_head(q: torch.Tensor, target: torch.Tensor, num_seeds: int = 1) -> torch.Tensor:
    """Critic loss: the MSE of each head ``q [heads, K, B]`` to ``target [K, B]``, summed over heads
    and trackers (each head's gradient is that of its own MSE), in one fused kernel. With a seed axis
    (``K = num_seeds x policies``, ``algorithms.seeds``) one loss per seed, ``[num_seeds]``, each
    summed over that seed's heads and rows only: the same elementwise gradient, and no seed's loss
    sees another's."""
    if num_seeds == 1:
        return torch.nn.functional.mse_loss(q, target.expand_as(q), reduction="sum") / q.shape[-1]
    squared = torch.nn.functional.mse_loss(q, target.expand_as(q), reduction="none")
    return squared.view(q.shape[0], num_seeds, -1).sum((0, 2)) / q.shape[-1]


def fit_critic(critic: torch.nn.Module, optim: FlatAdam, critic_input: torch.Tensor, target: torch.Tensor, num_seeds: int) -> torch.Tensor:
    """One critic step on the TD ``target`` (every critic head regressed to it); the detached loss."""
    loss = mse_per_head(critic(critic_input), target, num_seeds)
    optim.zero_grad()
    loss.sum().backward()
    optim.step()
    return loss.detach()


def seed_sum(per_member: torch.Tensor, num_seeds: int) -> torch.Tensor:
    """A loss term per ensemble member ``[K]`` summed into the loss: a scalar, or with a seed axis
    one loss per seed ``[num_seeds]`` (each seed's gradient is its own loss's)."""
    if num_seeds == 1:
        return per_member.sum()
    return per_member.view(num_seeds, -1).sum(1)


def actor_due(config, gradient_step: int, round_index: int) -> bool:
    """Whether gradient step ``gradient_step`` (counted from 1) of update round ``round_index``
    (counted from 0) trains the actor: every ``policy_delay``-th step, or with
    ``delay_unit="update_round"`` every step of every ``policy_delay``-th round (the public code)."""
    if config.delay_unit == "update_round":
        return round_index % config.policy_delay == 0
    return gradient_step % config.policy_delay == 0


def targets_due(config, actor_trained: bool, last_of_round: bool) -> bool:
    """Whether the target networks move after this gradient step: with the actor, or with
    ``delay_unit="update_round"`` once at the end of every round (the public code)."""
    if config.delay_unit == "update_round":
        return last_of_round
    return actor_trained
