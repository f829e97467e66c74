"""How N trackers map onto networks, replay rows and batches.

Two layouts, chosen by ``multi_agent`` in the config:

``"shared"`` (default): parameter sharing. One actor and one critic (pair) serve every tracker; the
critic sees one tracker's (observation, action). Each tracker's transition is stored as its own
replay row, so a batch of 32 is 32 tracker-transitions. With one tracker this is plain DDPG/TD3/SAC.

``"centralised"``: MADDPG-style (Lowe et al. 2017), as the public code does. One actor per tracker,
acting on its own observation, and one critic (pair) per tracker that sees all N observations and
all N actions, ``[o_1, ..., o_N, a_1, ..., a_N]`` (the public code's order). A replay row is the
joint transition of one env. In the actor update tracker i's critic gets tracker i's fresh action
with gradient and the other trackers' fresh actions detached (public code, section 4.2).

The learners see ``K`` = number of policies (1 shared, N centralised) as the leading ensemble axis:
actor tensors are ``[K, batch, ...]``, rewards and flags ``[K, batch]``, critic inputs
``[1 or K, batch, features]`` (1 when all K critics see the same input).

Both layouts put a row's observations before its actions in the critic's input, the order of the
replay table's columns, so the critic input on stored actions is a view of the sampled rows.

``SeedStackedLayout`` is the seed axis (``algorithms.seeds``): S learners of the shared layout side
by side, seed s's policy being ensemble member s, so ``K = S`` and a batch is S independent
batches, one from each seed's own replay buffer, stacked.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch

from algorithms.buffer import ReplayBuffer

MULTI_AGENT_MODES = ("shared", "centralised")


class TorchBatch(NamedTuple):
    """A replay batch arranged for the networks (see the module docstring for the shapes)."""

    actor_obs: torch.Tensor  # [K, B, obs_dim]
    actor_next_obs: torch.Tensor  # [K, B, obs_dim]
    critic_obs: torch.Tensor  # [B, critic obs features]
    critic_next_obs: torch.Tensor  # [B, critic obs features]
    critic_input: torch.Tensor  # [1, B, critic_in_dim]: observations and stored actions
    rewards: torch.Tensor  # [K, B]
    terminated: torch.Tensor  # [K, B] float 0/1


class SharedLayout:
    """Parameter sharing: K = 1, one replay row per tracker."""

    def __init__(self, num_agents: int, obs_dim: int, action_dim: int):
        self.num_agents, self.obs_dim, self.action_dim = num_agents, obs_dim, action_dim
        self.num_policies = 1
        self.critic_in_dim = obs_dim + action_dim

    def make_buffer(self, capacity: int, seed) -> ReplayBuffer:
        return ReplayBuffer(capacity, (self.obs_dim,), (self.action_dim,), (), seed=seed)

    def store(self, buffer: ReplayBuffer, obs, actions, rewards, next_obs, terminated, truncated) -> None:
        """Env arrays ``[B, N, ...]`` become ``B * N`` rows."""
        rows = obs.shape[0] * self.num_agents
        buffer.add(
            obs.reshape(rows, self.obs_dim),
            actions.reshape(rows, self.action_dim),
            rewards.reshape(rows),
            next_obs.reshape(rows, self.obs_dim),
            terminated.reshape(rows),
            truncated.reshape(rows),
        )

    def sample(self, buffer: ReplayBuffer, batch_size: int, device: torch.device) -> TorchBatch:
        """A batch of ``batch_size`` tracker-transitions on ``device``."""
        rows, (obs, _, rewards, next_obs, terminated, _) = _sample(buffer, batch_size, device)
        return TorchBatch(
            obs.unsqueeze(0), next_obs.unsqueeze(0), obs, next_obs,
            rows[:, : self.critic_in_dim].unsqueeze(0), rewards.unsqueeze(0), terminated.unsqueeze(0),
        )

    def critic_input(self, critic_obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``[B, obs], [1, B, act] -> [1, B, obs + act]``."""
        return torch.cat((critic_obs, actions[0]), dim=-1).unsqueeze(0)

    def actor_critic_input(self, critic_obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Critic input for the actor loss; with sharing it is the plain critic input."""
        return self.critic_input(critic_obs, actions)

    def policy_obs(self, obs):
        """Env observations ``[B, N, obs]`` -> actor input ``[1, B * N, obs]`` (numpy or torch)."""
        return obs.reshape(1, -1, self.obs_dim)

    def env_actions(self, actions, obs_shape: tuple[int, ...]):
        """Actor output ``[1, B * N, act]`` -> env actions ``[B, N, act]`` (``obs_shape`` = ``[B, N, obs]``)."""
        return actions.reshape(obs_shape[0], obs_shape[1], self.action_dim)


class CentralisedLayout:
    """MADDPG: K = N actors on own observations, N critics on the joint observation and action."""

    def __init__(self, num_agents: int, obs_dim: int, action_dim: int, device: torch.device):
        self.num_agents, self.obs_dim, self.action_dim = num_agents, obs_dim, action_dim
        self.num_policies = num_agents
        self.critic_in_dim = num_agents * (obs_dim + action_dim)
        # own[i, j] = 1 where tracker j's action in critic i's input carries gradient (j == i)
        self._own = torch.eye(num_agents, device=device).view(num_agents, 1, num_agents, 1)
        self._others = 1.0 - self._own

    def make_buffer(self, capacity: int, seed) -> ReplayBuffer:
        n = self.num_agents
        return ReplayBuffer(capacity, (n, self.obs_dim), (n, self.action_dim), (n,), seed=seed)

    def store(self, buffer: ReplayBuffer, obs, actions, rewards, next_obs, terminated, truncated) -> None:
        buffer.add(obs, actions, rewards, next_obs, terminated, truncated)

    def sample(self, buffer: ReplayBuffer, batch_size: int, device: torch.device) -> TorchBatch:
        """A batch of ``batch_size`` joint transitions on ``device``."""
        rows, (obs, _, rewards, next_obs, terminated, _) = _sample(buffer, batch_size, device)
        return TorchBatch(
            obs.transpose(0, 1), next_obs.transpose(0, 1), obs.reshape(batch_size, -1), next_obs.reshape(batch_size, -1),
            rows[:, : self.critic_in_dim].unsqueeze(0), rewards.T, terminated.T,
        )

    def critic_input(self, critic_obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``[B, N*obs], [N, B, act] -> [1, B, N*obs + N*act]``: one input shared by all N critics."""
        joint_actions = actions.transpose(0, 1).reshape(critic_obs.shape[0], -1)
        return torch.cat((critic_obs, joint_actions), dim=-1).unsqueeze(0)

    def actor_critic_input(self, critic_obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``[N, B, N*obs + N*act]``: critic i sees every tracker's fresh action, only its own with gradient."""
        n, size = self.num_agents, critic_obs.shape[0]
        fresh = actions.transpose(0, 1).unsqueeze(0)  # [1, B, N, act]
        mixed = self._own * fresh + self._others * fresh.detach()  # [N, B, N, act]
        return torch.cat((critic_obs.expand(n, -1, -1), mixed.reshape(n, size, -1)), dim=-1)

    def policy_obs(self, obs):
        """``[B, N, obs] -> [N, B, obs]``: tracker i's rows go to actor i."""
        return obs.swapaxes(0, 1)

    def env_actions(self, actions, obs_shape: tuple[int, ...]):
        """``[N, B, act] -> [B, N, act]``."""
        return actions.swapaxes(0, 1)


class SeedStackedLayout:
    """The shared layout of ``num_seeds`` learners stacked on the ensemble axis (K = num_seeds):
    ``buffers`` (set by the seed ensemble before each round) are the seeds' own replay buffers, and
    each gradient step samples every one of them with its own generator, as that seed alone would."""

    def __init__(self, layout: SharedLayout, num_seeds: int):
        self.layout, self.num_seeds = layout, num_seeds
        self.num_agents, self.obs_dim, self.action_dim = layout.num_agents, layout.obs_dim, layout.action_dim
        self.num_policies = num_seeds * layout.num_policies
        self.critic_in_dim = layout.critic_in_dim
        self.buffers: list[ReplayBuffer] = []

    def make_buffer(self, capacity: int, seed) -> None:
        """None: the stacked layout reads the seeds' buffers."""
        return None

    def sample(self, buffer: None, batch_size: int, device: torch.device) -> TorchBatch:
        """One batch of ``batch_size`` rows from each seed's buffer, fields ``[S, batch, ...]`` on ``device``."""
        rows = torch.from_numpy(np.stack([b.sample_rows(batch_size) for b in self.buffers]))
        if device.type != "cpu":
            rows = rows.to(device)
        flat = rows.view(self.num_seeds * batch_size, -1)
        obs, _, rewards, next_obs, terminated, _ = (
            field.reshape(self.num_seeds, batch_size, *field.shape[1:]) for field in self.buffers[0].views(flat)
        )
        return TorchBatch(obs, next_obs, obs, next_obs, rows[..., : self.critic_in_dim], rewards, terminated)

    def critic_input(self, critic_obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``[S, B, obs], [S, B, act] -> [S, B, obs + act]``: seed s's critics see seed s's rows."""
        return torch.cat((critic_obs, actions), dim=-1)

    def actor_critic_input(self, critic_obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.critic_input(critic_obs, actions)


def _sample(buffer: ReplayBuffer, batch_size: int, device: torch.device) -> tuple[torch.Tensor, list[torch.Tensor]]:
    """Sampled rows as one tensor on ``device`` (a single transfer) and the buffer's fields as views of it."""
    rows = torch.from_numpy(buffer.sample_rows(batch_size))
    if device.type != "cpu":
        rows = rows.to(device)
    return rows, buffer.views(rows)


def make_layout(
    mode: str, num_agents: int, obs_dim: int, action_dim: int, device: torch.device | str = "cpu", num_seeds: int = 1,
):  # fmt: skip
    """The layout of ``mode``; with ``num_seeds > 1`` that many shared-layout learners stacked."""
    if num_seeds > 1 and mode != "shared":
        raise ValueError(f"multi_agent={mode!r} cannot be trained as a seed ensemble; allowed: 'shared'")
    if mode == "shared":
        layout = SharedLayout(num_agents, obs_dim, action_dim)
        return layout if num_seeds == 1 else SeedStackedLayout(layout, num_seeds)
    if mode == "centralised":
        return CentralisedLayout(num_agents, obs_dim, action_dim, torch.device(device))
    raise ValueError(f"unknown multi_agent mode {mode!r}; allowed: {', '.join(MULTI_AGENT_MODES)}")
