"""SAC (Haarnoja et al. 2018, "Soft actor-critic algorithms and applications").

A squashed Gaussian actor a = tanh(u), u ~ N(mean(o), std(o)), twin critics with a target copy
(no target actor), and an entropy coefficient alpha. One gradient step:

    a', log pi(a'|o')  sampled from the current actor at o'
    y     = r + gamma (1 - terminated) (min(Q1_target, Q2_target)(o', a') - alpha log pi(a'|o'))
    L_Q   = sum_i mean (Q_i(o, a) - y)^2
    a~, log pi(a~|o)  reparameterised sample at o
    L_pi  = mean (alpha log pi(a~|o) - min(Q1, Q2)(o, a~))
    L_a   = -mean log_alpha (log pi(a~|o) + target_entropy)      (SAC(a) only)
    critic target <- (1 - tau) target + tau critic

SAC(c) keeps alpha = 0.005 fixed (paper Table I). SAC(a) tunes log alpha with Adam, from an
initial alpha of 0.05 (the public code's ALPHA for SAC(a)) towards target entropy -dim(A) = -1
(the public code reads an uninitialised tensor there, reference section 4.4). The critic target is
the standard sampled one (the paper-era code; HEAD's clamp(mean)/log-std target is a bug).
Evaluation acts with tanh(mean) (the public code uses clamp(mean, -1, 1)). ``SAC._gradient_step``
is that step in that order; the actor, alpha and target updates follow ``policy_delay`` /
``delay_unit`` (``algorithms.updates.actor_due``, ``targets_due``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from algorithms.base import OffPolicyConfig, OffPolicyLearner
from algorithms.ddpg import PUBLIC_CODE_COMMON
from algorithms.entities import EntityLearnerMixin, entity_sizes
from algorithms.multiagent import TorchBatch
from algorithms.networks import (
    DeepSetsGaussianActor,
    DeepSetsQEnsemble,
    FlatParameters,
    QEnsemble,
    SquashedGaussianActor,
    soft_update,
)
from algorithms.optim import FlatAdam
from algorithms.updates import actor_due, fit_critic, seed_sum, targets_due, td_target
from algorithms.validation import check_bool, check_float


@dataclass(frozen=True)
class SACConfig(OffPolicyConfig):
    """SAC hyperparameters; the defaults are the paper's SAC(c)."""

    alpha: float = 0.005  # the constant alpha of SAC(c) (Table I), or the initial alpha with autotune_alpha
    autotune_alpha: bool = False  # SAC(a): Adam on log alpha
    alpha_lr: float = 1e-3  # public code: the actor's learning rate
    target_entropy: float | None = None  # None: -action_dim

    def __post_init__(self) -> None:
        super().__post_init__()
        check_float(self, "alpha", 0.0, math.inf, low_open=True)
        check_bool(self, "autotune_alpha")
        check_float(self, "alpha_lr", 0.0, math.inf, low_open=True)
        if self.target_entropy is not None:
            check_float(self, "target_entropy", -math.inf, math.inf, low_open=True, high_open=True)

    @classmethod
    def paper_constant(cls, **overrides: Any) -> SACConfig:
        """SAC(c): alpha fixed at 0.005 (Table I)."""
        return cls(**{"alpha": 0.005, "autotune_alpha": False, **overrides})

    @classmethod
    def paper_auto(cls, **overrides: Any) -> SACConfig:
        """SAC(a): automatic entropy tuning by Adam from alpha = 0.05 (Table I footnote, public code)."""
        return cls(**{"alpha": 0.05, "autotune_alpha": True, **overrides})

    @classmethod
    def public_code(cls, autotune_alpha: bool = True, **overrides: Any) -> SACConfig:
        """The authors' SAC (reference section 4.4): actor and alpha trained in every other round of
        updates, targets once per round, gradient clipping 0.5."""
        base = cls.paper_auto() if autotune_alpha else cls.paper_constant()
        values = {**PUBLIC_CODE_COMMON, "policy_delay": 2}
        return base.replace(**{**values, **overrides})


class SAC(EntityLearnerMixin, OffPolicyLearner):
    """Soft actor-critic with twin critics over the vector tracking env (``network="deepsets"``:
    DeepSets actor and critics over the entities, for any N x M; ``algorithms.entities``)."""

    name = "sac"
    config_class = SACConfig

    def _build(self, generator: torch.Generator, noise_seed: np.random.SeedSequence) -> None:
        cfg, spec, k = self.config, self.spec, self.layout.num_policies
        if cfg.network == "deepsets":
            layout = self._init_entity_layout()
            self.actor = DeepSetsGaussianActor(
                k, layout, spec.action_dim, cfg.actor_hidden_sizes, entity_sizes(cfg.actor_hidden_sizes), generator, self.device
            )
            self.critic = DeepSetsQEnsemble(
                2, k, layout, spec.action_dim, cfg.critic_hidden_sizes, entity_sizes(cfg.critic_hidden_sizes), generator, self.device
            )
        else:
            self.actor = SquashedGaussianActor(k, spec.obs_dim, spec.action_dim, cfg.actor_hidden_sizes, generator, self.device)
            self.critic = QEnsemble(2, k, self.layout.critic_in_dim, cfg.critic_hidden_sizes, generator, self.device)
        self.critic_target = self.critic.frozen_copy()
        self.actor_optim = FlatAdam(self.actor.flat, cfg.actor_lr, max_grad_norm=cfg.max_grad_norm)
        self.critic_optim = FlatAdam(self.critic.flat, cfg.critic_lr, max_grad_norm=cfg.max_grad_norm)
        # one log alpha per policy (per tracker with centralised critics)
        self.log_alpha = FlatParameters([(k, 1)], device=self.device, requires_grad=cfg.autotune_alpha)
        self.log_alpha.data.fill_(math.log(cfg.alpha))
        self.alpha_optim = FlatAdam(self.log_alpha, cfg.alpha_lr) if cfg.autotune_alpha else None
        self.target_entropy = -float(spec.action_dim) if cfg.target_entropy is None else float(cfg.target_entropy)

    def _networks(self):
        return {"actor": self.actor, "critic": self.critic, "critic_target": self.critic_target}

    def _flat_parameters(self):
        return {**super()._flat_parameters(), "log_alpha": (self.log_alpha, 1)}

    def _optimizers(self):
        optimizers = {"actor": self.actor_optim, "critic": self.critic_optim}
        if self.alpha_optim is not None:
            optimizers["alpha"] = self.alpha_optim
        return optimizers

    @property
    def alpha(self) -> torch.Tensor:
        """Current alpha per policy, ``[K, 1]`` (a constant for the losses)."""
        return self.log_alpha.params[0].detach().exp()

    def _gradient_step(self, batch: TorchBatch, last_of_round: bool) -> dict[str, torch.Tensor]:
        cfg, layout = self.config, self.layout
        alpha = self.alpha
        update_actor = actor_due(cfg, self.num_gradient_steps, self.num_rounds)  # actor and alpha (policy_delay)
        if update_actor:
            # one actor pass samples a' at o' (for the target, detached) and a~ at o (for the actor
            # loss); the actor's parameters do not change in between, so this equals two passes
            size = batch.actor_obs.shape[1]
            both_actions, both_log_prob = self.actor.sample(torch.cat((batch.actor_next_obs, batch.actor_obs), 1), self.torch_generator)
            next_actions, next_log_prob = both_actions[:, :size].detach(), both_log_prob[:, :size].detach()
            actions, log_prob = both_actions[:, size:], both_log_prob[:, size:]
        else:
            with torch.no_grad():
                next_actions, next_log_prob = self.actor.sample(batch.actor_next_obs, self.torch_generator)
        with torch.no_grad():
            next_q = self.critic_target(layout.critic_input(batch.critic_next_obs, next_actions)).amin(0)
            soft_value = torch.addcmul(next_q, alpha, next_log_prob, value=-1.0)  # Q' - alpha log pi'
            target = td_target(batch.rewards, batch.terminated, soft_value, cfg.gamma)
        losses = {"critic_loss": fit_critic(self.critic, self.critic_optim, batch.critic_input, target, self.num_seeds)}

        if update_actor:
            q_pi = self.critic(layout.actor_critic_input(batch.critic_obs, actions), detach_params=True).amin(0)
            actor_loss = seed_sum((alpha * log_prob - q_pi).mean(-1), self.num_seeds)
            self.actor_optim.zero_grad()
            actor_loss.sum().backward()
            self.actor_optim.step()
            losses["actor_loss"] = actor_loss.detach()
            if self.alpha_optim is not None:
                # L_a = -mean(log_alpha (log pi + target_entropy)) is linear in log_alpha, so its
                # gradient -mean(log pi + target_entropy) is written directly (no autograd graph)
                gap = (log_prob.detach() + self.target_entropy).mean(-1)
                self.log_alpha.grad.copy_(-gap)
                losses["alpha_loss"] = -seed_sum(self.log_alpha.data * gap, self.num_seeds)
                self.alpha_optim.step()
        if targets_due(cfg, update_actor, last_of_round):
            soft_update(self.critic_target, self.critic, cfg.tau)
        return losses

    def _policy(self, obs: np.ndarray, mode: str) -> np.ndarray:
        if mode == "deterministic":
            return self.actor.act(obs)
        return self.actor.act(obs, self.explore_rng if mode == "explore" else self.predict_rng)

    def _extra_state(self) -> dict:
        return {"log_alpha": self.log_alpha.data.detach().cpu().clone()}

    def _load_extra_state(self, state: dict) -> None:
        self.log_alpha.data.copy_(state["log_alpha"])

    def _extra_scalars(self) -> dict[str, float]:
        return {"train/alpha": float(self.alpha.mean())}
