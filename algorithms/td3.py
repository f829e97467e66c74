"""TD3 (Fujimoto et al. 2018, "Addressing function approximation error in actor-critic methods").

DDPG with its three fixes, done as the paper does them:

1. twin critics Q1, Q2 (one ensemble, one optimiser) and the clipped double-Q target
       y = r + gamma (1 - terminated) min(Q1_target, Q2_target)(o', a');
2. target policy smoothing: a' = clip(mu_target(o') + clip(N(0, 0.2), -0.5, 0.5), -1, 1);
3. delayed updates: the actor (on Q1) and both targets update every 2nd gradient step
   (paper Table I: policy update delay 2).

The public code differs (reference section 4.3): no target smoothing, and the delay counts rounds
of 20 updates (the actor trains in every other round; targets move once per round). That variant
is ``TD3Config.public_code()``: ``target_policy_noise=0`` and ``delay_unit="update_round"``.
Exploration is Gaussian by default (Fujimoto et al.) with the paper's 0.5 scale decaying by 0.9999
per episode. ``TD3._gradient_step`` is the whole update in order, each fix marked; the
actor step is DDPG's ``deterministic_policy_step``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch

from algorithms.ddpg import DDPG, DDPGConfig
from algorithms.multiagent import TorchBatch
from algorithms.networks import soft_update, standard_normal
from algorithms.updates import actor_due, fit_critic, targets_due, td_target
from algorithms.validation import check_float


@dataclass(frozen=True)
class TD3Config(DDPGConfig):
    """TD3 hyperparameters: DDPG's plus target smoothing; policy delay 2 (Table I)."""

    noise_type: str = "gaussian"
    policy_delay: int = 2
    target_policy_noise: float = 0.2  # SD of the smoothing noise on target actions; 0 disables it
    target_noise_clip: float = 0.5

    def __post_init__(self) -> None:
        super().__post_init__()
        check_float(self, "target_policy_noise", 0.0, math.inf)
        check_float(self, "target_noise_clip", 0.0, math.inf)

    @classmethod
    def public_code(cls, **overrides: Any):
        """The authors' TD3 (reference section 4.3): no target smoothing, delay in rounds of updates,
        OU sigma 0.02, noise decay per 8 episodes, action L2 1e-3, gradient clipping 0.5 (DDPG's
        ``public_code`` plus ``target_policy_noise=0``)."""
        return super().public_code(**{"target_policy_noise": 0.0, **overrides})


class TD3(DDPG):
    """Twin delayed DDPG: DDPG's networks (with two critic heads), exploration and state, and its
    own gradient step below."""

    name = "td3"
    config_class = TD3Config
    num_q = 2

    def _gradient_step(self, batch: TorchBatch, last_of_round: bool) -> dict[str, torch.Tensor]:
        cfg, layout = self.config, self.layout
        with torch.no_grad():
            next_actions = self.smoothed_target_actions(batch.actor_next_obs)  # fix 2: target policy smoothing
            # fix 1: clipped double Q, the minimum of the twin target critics
            next_q = self.critic_target(layout.critic_input(batch.critic_next_obs, next_actions)).amin(0)
            target = td_target(batch.rewards, batch.terminated, next_q, cfg.gamma)
        losses = {"critic_loss": fit_critic(self.critic, self.critic_optim, batch.critic_input, target, self.num_seeds)}
        # fix 3: delayed updates, the actor (on Q1) and both targets every policy_delay-th step
        update_actor = actor_due(cfg, self.num_gradient_steps, self.num_rounds)
        if update_actor:
            losses["actor_loss"] = self.deterministic_policy_step(batch)
        if targets_due(cfg, update_actor, last_of_round):
            soft_update(self.actor_target, self.actor, cfg.tau)
            soft_update(self.critic_target, self.critic, cfg.tau)
        return losses

    def smoothed_target_actions(self, next_obs: torch.Tensor) -> torch.Tensor:
        """a' = clip(mu_target(o') + target_policy_noise, -1, 1); mu_target(o') when smoothing is off."""
        actions = self.actor_target(next_obs)
        if self.config.target_policy_noise > 0:
            actions = (actions + self.target_policy_noise(actions.shape)).clamp(-1.0, 1.0)
        return actions

    def target_policy_noise(self, shape: torch.Size) -> torch.Tensor:
        """clip(N(0, target_policy_noise^2), -target_noise_clip, target_noise_clip)."""
        cfg = self.config
        noise = standard_normal(shape, self.torch_generator, self.device) * cfg.target_policy_noise
        return noise.clamp(-cfg.target_noise_clip, cfg.target_noise_clip)
