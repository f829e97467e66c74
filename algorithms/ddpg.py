"""DDPG (Lillicrap et al. 2016, "Continuous control with deep reinforcement learning").

A deterministic actor mu(o) in [-1, 1] (tanh output) and a critic Q(o, a), each with a slowly
tracking target copy. One gradient step:

    a'     = mu_target(o')
    y      = r + gamma (1 - terminated) Q_target(o', a')
    L_Q    = mean (Q(o, a) - y)^2
    L_mu   = -mean Q(o, mu(o))            (+ actor_action_l2 * mean mu(o)^2, public code: 1e-3)
    theta' <- (1 - tau) theta' + tau theta   for both targets

``DDPG._gradient_step`` is that step in that order; the actor step and the target updates follow
``policy_delay`` / ``delay_unit`` (``algorithms.updates.actor_due``, ``targets_due``).

Exploration: a = clip(mu(o) + scale * noise, -1, 1), ``noise`` Ornstein-Uhlenbeck (default, as
Lillicrap et al. and the public code) or Gaussian, drawn independently per env row and tracker;
``scale`` = 0.5 * 0.9999^episodes (paper Table I: "actor exploration noise 0.5, noise reduction per
episode 0.9999"; the public code decays once per 8 episodes, ``noise_decay_every_episodes=8``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from algorithms.base import OffPolicyConfig, OffPolicyLearner
from algorithms.entities import EntityLearnerMixin, entity_sizes
from algorithms.multiagent import TorchBatch
from algorithms.networks import DeepSetsDeterministicActor, DeepSetsQEnsemble, DeterministicActor, QEnsemble, soft_update
from algorithms.noise import make_noise
from algorithms.optim import FlatAdam
from algorithms.schedules import ExponentialDecay
from algorithms.updates import actor_due, fit_critic, seed_sum, targets_due, td_target
from algorithms.validation import check_choice, check_float, check_int

NOISE_TYPES = ("ou", "gaussian")

# The public code's departures from the papers that DDPG, TD3 and SAC all share (reference
# sections 4.1, 4.3): gradient-norm clipping at 0.5, target updates once per round of 20 updates.
PUBLIC_CODE_COMMON: dict[str, Any] = {"max_grad_norm": 0.5, "delay_unit": "update_round"}


@dataclass(frozen=True)
class DDPGConfig(OffPolicyConfig):
    """DDPG hyperparameters; the shared ones are documented on ``OffPolicyConfig``."""

    noise_type: str = "ou"  # "ou" or "gaussian"
    exploration_noise: float = 0.5  # initial noise scale (Table I)
    noise_decay: float = 0.9999  # per noise_decay_every_episodes finished episodes (Table I)
    noise_decay_every_episodes: int = 1
    ou_theta: float = 0.15
    ou_sigma: float = 0.2  # Lillicrap et al.; the public code uses 0.02
    actor_action_l2: float = 0.0  # weight of mean mu(o)^2 in the actor loss; public code: 1e-3

    def __post_init__(self) -> None:
        super().__post_init__()
        check_choice(self, "noise_type", NOISE_TYPES)
        check_float(self, "exploration_noise", 0.0, math.inf)
        check_float(self, "noise_decay", 0.0, 1.0, low_open=True)
        check_int(self, "noise_decay_every_episodes", 1)
        check_float(self, "ou_theta", 0.0, math.inf, low_open=True)
        check_float(self, "ou_sigma", 0.0, math.inf)
        check_float(self, "actor_action_l2", 0.0, math.inf)

    @classmethod
    def public_code(cls, **overrides: Any):
        """As the authors' code trains (reference sections 3-4): OU sigma 0.02 with one process per
        tracker (here still per env row), noise decay per 8 episodes, action L2 1e-3, gradient
        clipping 0.5, targets updated once per update round."""
        values = {
            **PUBLIC_CODE_COMMON,
            "noise_type": "ou",
            "ou_sigma": 0.02,
            "noise_decay_every_episodes": 8,
            "actor_action_l2": 1e-3,
        }
        return cls(**{**values, **overrides})


class DDPG(EntityLearnerMixin, OffPolicyLearner):
    """Deep deterministic policy gradient over the vector tracking env."""

    name = "ddpg"
    config_class = DDPGConfig
    num_q = 1  # critic heads; TD3 uses 2

    def _build(self, generator: torch.Generator, noise_seed: np.random.SeedSequence) -> None:
        cfg, spec, k = self.config, self.spec, self.layout.num_policies
        if cfg.network == "deepsets":  # algorithms.entities: one policy for any N x M
            layout = self._init_entity_layout()
            self.actor = DeepSetsDeterministicActor(
                k, layout, spec.action_dim, cfg.actor_hidden_sizes, entity_sizes(cfg.actor_hidden_sizes), generator, self.device
            )
            self.critic = DeepSetsQEnsemble(
                self.num_q, k, layout, spec.action_dim, cfg.critic_hidden_sizes, entity_sizes(cfg.critic_hidden_sizes),
                generator, self.device,
            )  # fmt: skip
        else:
            self.actor = DeterministicActor(k, spec.obs_dim, spec.action_dim, cfg.actor_hidden_sizes, generator, self.device)
            self.critic = QEnsemble(self.num_q, k, self.layout.critic_in_dim, cfg.critic_hidden_sizes, generator, self.device)
        self.actor_target = self.actor.frozen_copy()
        self.critic_target = self.critic.frozen_copy()
        self.actor_optim = FlatAdam(self.actor.flat, cfg.actor_lr, max_grad_norm=cfg.max_grad_norm)
        self.critic_optim = FlatAdam(self.critic.flat, cfg.critic_lr, max_grad_norm=cfg.max_grad_norm)
        shape = (cfg.num_envs, spec.num_agents, spec.action_dim)
        self.noise = make_noise(cfg.noise_type, shape, noise_seed, theta=cfg.ou_theta, sigma=cfg.ou_sigma)
        self.noise_scale = ExponentialDecay(cfg.exploration_noise, cfg.noise_decay, cfg.noise_decay_every_episodes)

    def _networks(self):
        return {"actor": self.actor, "actor_target": self.actor_target, "critic": self.critic, "critic_target": self.critic_target}

    def _optimizers(self):
        return {"actor": self.actor_optim, "critic": self.critic_optim}

    def _gradient_step(self, batch: TorchBatch, last_of_round: bool) -> dict[str, torch.Tensor]:
        cfg, layout = self.config, self.layout
        with torch.no_grad():
            next_actions = self.actor_target(batch.actor_next_obs)
            next_q = self.critic_target(layout.critic_input(batch.critic_next_obs, next_actions)).amin(0)  # the one head
            target = td_target(batch.rewards, batch.terminated, next_q, cfg.gamma)
        losses = {"critic_loss": fit_critic(self.critic, self.critic_optim, batch.critic_input, target, self.num_seeds)}
        update_actor = actor_due(cfg, self.num_gradient_steps, self.num_rounds)
        if update_actor:
            losses["actor_loss"] = self.deterministic_policy_step(batch)
        if targets_due(cfg, update_actor, last_of_round):
            soft_update(self.actor_target, self.actor, cfg.tau)
            soft_update(self.critic_target, self.critic, cfg.tau)
        return losses

    def deterministic_policy_step(self, batch: TorchBatch) -> torch.Tensor:
        """One actor step on L_mu = -mean Q_1(o, mu(o)) (+ the action L2 term); the detached loss.
        TD3's update calls it too: its actor climbs the first of its twin critics."""
        cfg = self.config
        actions = self.actor(batch.actor_obs)
        q_pi = self.critic(self.layout.actor_critic_input(batch.critic_obs, actions), detach_params=True)[0]
        actor_loss = -seed_sum(q_pi.mean(-1), self.num_seeds)
        if cfg.actor_action_l2:
            actor_loss = actor_loss + cfg.actor_action_l2 * seed_sum(actions.square().mean((-2, -1)), self.num_seeds)
        self.actor_optim.zero_grad()
        actor_loss.sum().backward()
        self.actor_optim.step()
        return actor_loss.detach()

    def _policy(self, obs: np.ndarray, mode: str) -> np.ndarray:
        return self.actor.act(obs)

    def _act(self, obs: np.ndarray, mode: str) -> np.ndarray:
        mu = super()._act(obs, mode)
        if mode == "deterministic":
            return mu
        noise = self.noise() if mode == "explore" else self.predict_rng.standard_normal(mu.shape, dtype=np.float32)
        return np.clip(mu + np.float32(self.noise_scale(self.num_episodes)) * noise, -1.0, 1.0)

    def _on_episodes_end(self, rows: np.ndarray) -> None:
        self.noise.reset(rows)

    def _on_env_reset(self) -> None:
        self.noise.reset()

    def _extra_state(self) -> dict:
        return {"noise": self.noise.state_dict()}

    def _load_extra_state(self, state: dict) -> None:
        self.noise.load_state_dict(state["noise"])

    def _extra_scalars(self) -> dict[str, float]:
        return {"rollout/exploration_noise": self.noise_scale(self.num_episodes)}
