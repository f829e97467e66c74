"""What DDPG, TD3 and SAC share: the config fields, the training loop, acting, logging, NaN checks.

The loop (``OffPolicyLearner.learn``) follows the paper (Table I) and the public code (reference
section 3), with per-env auto-reset instead of the public code's "any env done stops all 8":

1. act: uniform random actions in [-1, 1] while fewer than ``random_episodes`` (10,000) episodes
   have finished, then the policy with exploration;
2. step the vector env (``num_envs`` = 8 rows); rows whose episode ended are reset inside ``step``,
   ``infos["final_observation"]`` gives their last observation, which is stored as ``next_obs``;
3. store every tracker's transition (``algorithms.multiagent``), count finished episodes
   (env-episodes summed over the rows, as the paper counts them);
4. each time the count passes a multiple of ``update_every_episodes`` (30), run one update round of
   ``updates_per_round`` (20) gradient steps on batches sized by the batch schedule (32, doubling
   every 200,000 episodes up to 2048); updates start as soon as the buffer holds one batch, during
   the random phase too (as the public code does);
5. every ``log_every_episodes`` write a row of scalars (``algorithms.logger``) and call the callback;
6. every ``checkpoint_every_episodes`` write a checkpoint (``algorithms.state``; for an env without
   ``get_state`` also a sync point).

``learn`` drives ``learning``, a generator that runs steps 1-6 but yields each due update round for
its caller to train: ``learn`` trains it at once, ``algorithms.seeds.SeedEnsemble`` trains the due
rounds of several seeds' loops as one batched update. With ``step_env=False`` it also yields step 2
(an ``EnvStepRequest`` with the actions) and takes the env's result back, so the ensemble steps
several seeds' env rows as one batch. Each algorithm's gradient step (its file)
decides when its actor and targets move (``algorithms.updates.actor_due`` / ``targets_due``);
saving, loading and resuming are ``algorithms.state``'s.

A loss or a network's parameters that turn NaN or infinite stop training with
``NonFiniteLossError`` (naming the gradient step and the loss or network); both are checked once per
update round, before anything can be checkpointed, so the last checkpoint on disk is the last good
one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import time
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch

from algorithms import checkpoint as ckpt
from algorithms.envs import EnvSpec, make_vector_env, residual_composer
from algorithms.logger import EpisodeStats, Progress, TrainLogger
from algorithms.multiagent import MULTI_AGENT_MODES, TorchBatch, make_layout
from algorithms.networks import FlatParameters
from algorithms.schedules import BatchSizeSchedule
from algorithms.state import Checkpointing
from algorithms.validation import check_bool, check_choice, check_float, check_int, is_int_at_least

DELAY_UNITS = ("gradient_step", "update_round")

Callback = Callable[["OffPolicyLearner", dict], Any]


@dataclass(frozen=True)
class EnvStepRequest:
    """What ``learning(..., step_env=False)`` yields when its env must step: the actions
    ``[B, N, act]``; the caller sends back what ``env.step(actions)`` returns."""

    actions: np.ndarray


class NonFiniteLossError(RuntimeError):
    """A loss (``loss_name``) or the parameters of a network (``network``, then ``loss_name`` is None)
    became NaN or infinite; training stopped before anything else was written."""

    def __init__(self, step: int, loss_name: str | None, value: float, network: str | None = None):
        self.step, self.loss_name, self.value, self.network = step, loss_name, value, network
        what = f"{loss_name} is {value}" if network is None else f"a parameter of {network} is {value}"
        super().__init__(
            f"{what} at gradient step {step}; training stopped "
            "(the last checkpoint on disk, if any, predates this step and is intact)"
        )


@dataclass(frozen=True)
class OffPolicyConfig:
    """Fields every off-policy learner has. Defaults are the paper's (Table I) unless noted."""

    # --- run
    seed: int = 0
    env_id: str = "tracking"  # used when no env is passed: "tracking", "target-match" or a Gymnasium id
    env_kwargs: dict = field(default_factory=dict)  # keyword arguments of that env (plain values)
    num_envs: int = 8  # parallel envs (Table I)
    device: str = "cpu"
    # torch.set_num_threads at construction (None: leave it). One thread: the [64, 32] networks gain
    # nothing from two on this 2-core CPU, and on a busy machine two OpenMP threads made updates up
    # to 40x slower (spin-waiting; docs/performance.md)
    torch_threads: int | None = 1

    # --- networks (Table I: [64, 32] for actor and critic)
    actor_hidden_sizes: tuple[int, ...] = (64, 32)
    critic_hidden_sizes: tuple[int, ...] = (64, 32)
    multi_agent: str = "shared"  # "shared" (parameter sharing) or "centralised" (MADDPG critics)
    # "mlp" (the paper's), or "deepsets": per-entity encoders pooled over targets and other trackers,
    # one policy for any N x M (algorithms.entities; tracking env, paper layout, "shared" only)
    network: str = "mlp"

    # --- optimisation (Table I)
    gamma: float = 0.99
    tau: float = 0.01  # soft target update rate
    actor_lr: float = 1e-3
    critic_lr: float = 1e-4
    max_grad_norm: float | None = None  # global-norm clipping per network; the public code uses 0.5
    buffer_size: int = 500_000
    batch_size: BatchSizeSchedule = field(default_factory=BatchSizeSchedule)  # 32 x2 / 200k episodes, <= 2048

    # --- loop schedule (Table I), in finished env-episodes
    random_episodes: int = 10_000  # uniform random actions before this many episodes
    update_every_episodes: int = 30
    updates_per_round: int = 20
    policy_delay: int = 1  # actor (and target) updates every policy_delay units
    delay_unit: str = "gradient_step"  # "gradient_step", or "update_round" (public code: rounds of 20 updates)

    # --- bookkeeping
    log_every_episodes: int = 1000  # public code: ~1000
    reward_window: int = 100_000  # rolling window of returns (paper Fig. 5: 100,000 episodes)
    error_window: int = 10_000  # rolling window of estimate errors (paper Fig. 6: 10,000 episodes)
    error_tail_steps: int = 100  # an episode's error = mean over its last 100 steps (public code)
    checkpoint_every_episodes: int = 100_000  # public code's save_interval
    keep_checkpoints: int = 2
    checkpoint_replay_buffer: bool = True  # needed for a bit-identical resume

    def __post_init__(self) -> None:
        object.__setattr__(self, "batch_size", BatchSizeSchedule.coerce(self.batch_size))
        check_int(self, "seed", 0)
        if not isinstance(self.env_id, str) or not self.env_id:
            raise ValueError(f"env_id={self.env_id!r} is invalid; allowed: a non-empty string")
        if not isinstance(self.env_kwargs, Mapping) or not all(isinstance(k, str) for k in self.env_kwargs):
            raise ValueError(f"env_kwargs={self.env_kwargs!r} is invalid; allowed: a dict with string keys")
        object.__setattr__(self, "env_kwargs", dict(self.env_kwargs))
        check_int(self, "num_envs", 1)
        if not isinstance(self.device, str):
            raise ValueError(f"device={self.device!r} is invalid; allowed: a torch device string such as 'cpu'")
        if self.torch_threads is not None:
            check_int(self, "torch_threads", 1)
        for name in ("actor_hidden_sizes", "critic_hidden_sizes"):
            sizes = getattr(self, name)
            if (
                not isinstance(sizes, (list, tuple))
                or not sizes
                or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in sizes)
            ):
                raise ValueError(f"{name}={sizes!r} is invalid; allowed: a non-empty sequence of integers >= 1")
            object.__setattr__(self, name, tuple(sizes))
        check_choice(self, "multi_agent", MULTI_AGENT_MODES)
        check_choice(self, "network", ("mlp", "deepsets"))
        if self.network == "deepsets" and self.multi_agent != "shared":
            raise ValueError(f"network='deepsets' needs multi_agent='shared'; got multi_agent={self.multi_agent!r}")
        check_float(self, "gamma", 0.0, 1.0)
        check_float(self, "tau", 0.0, 1.0, low_open=True)
        check_float(self, "actor_lr", 0.0, math.inf, low_open=True)
        check_float(self, "critic_lr", 0.0, math.inf, low_open=True)
        if self.max_grad_norm is not None:
            check_float(self, "max_grad_norm", 0.0, math.inf, low_open=True)
        check_int(self, "buffer_size", 1)
        if self.batch_size.maximum > self.buffer_size:
            raise ValueError(
                f"batch_size reaches {self.batch_size.maximum} but buffer_size={self.buffer_size}; "
                "allowed: a batch schedule whose maximum is <= buffer_size"
            )
        check_int(self, "random_episodes", 0)
        check_int(self, "update_every_episodes", 1)
        check_int(self, "updates_per_round", 1)
        check_int(self, "policy_delay", 1)
        check_choice(self, "delay_unit", DELAY_UNITS)
        check_int(self, "log_every_episodes", 1)
        check_int(self, "reward_window", 1)
        check_int(self, "error_window", 1)
        check_int(self, "error_tail_steps", 1)
        check_int(self, "checkpoint_every_episodes", 1)
        check_int(self, "keep_checkpoints", 1)
        check_bool(self, "checkpoint_replay_buffer")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]):
        """Build from a mapping (a checkpoint's or a TOML table), rejecting unknown keys."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown {cls.__name__} field(s) {unknown}; allowed: {sorted(known)}")
        return cls(**values)

    def replace(self, **changes: Any):
        return dataclasses.replace(self, **changes)


def _derived_seed(seed: int, *keys: int) -> int:
    return int(np.random.SeedSequence([seed, *keys]).generate_state(1)[0])


class OffPolicyLearner(Checkpointing):
    """Base of DDPG, TD3 and SAC: builds the learner for an env, runs the loop, acts, saves, loads.

    ``env`` is a vector env with the ``rostrack_mpe.tracking_v0.vector_env`` interface, or a
    zero-argument callable returning one, or None: then ``make_vector_env(config.env_id, ...)`` builds
    it, except when ``spec`` is given (an inference-only learner, as ``load`` makes; an env is then
    built from the config only if ``learn`` is called).
    """

    name: ClassVar[str]
    config_class: ClassVar[type[OffPolicyConfig]]

    def __init__(self, config: OffPolicyConfig | None = None, env=None, *, spec: EnvSpec | None = None, num_seeds: int = 1):
        config = self.config_class() if config is None else config
        if type(config) is not self.config_class:
            raise TypeError(f"{type(self).__name__} needs a {self.config_class.__name__}, got {type(config).__name__}")
        if not is_int_at_least(num_seeds, 1) or (num_seeds > 1 and (spec is None or env is not None)):
            raise ValueError(f"num_seeds={num_seeds!r} is invalid; allowed: 1, or an integer >= 2 with spec= and no env (an update engine)")
        self.config = config
        # the seed axis: > 1 only for the update engine of a seed ensemble (algorithms.seeds), which
        # holds num_seeds learners' networks as ensemble members and never acts or steps an env
        self.num_seeds = num_seeds
        if config.torch_threads is not None:
            torch.set_num_threads(config.torch_threads)
        self.device = torch.device(config.device)
        self.env = None
        if env is not None:
            self.env = env() if callable(env) and not hasattr(env, "step") else env
        elif spec is None:
            self.env = self._make_env()
        if self.env is not None:
            env_spec = EnvSpec.from_env(self.env)
            if spec is not None and spec != env_spec:
                raise ValueError(f"env has {env_spec}, but the learner was built for {spec}")
            spec = env_spec
            self._check_env_rows(self.env)
        self.spec = spec
        # predict's actor output -> the env's action (a residual env's base path plus the correction)
        self.to_env_action = residual_composer(config.env_id, config.env_kwargs)
        self.layout = make_layout(config.multi_agent, spec.num_agents, spec.obs_dim, spec.action_dim, self.device, num_seeds)

        # independent streams from the one seed: replay sampling, random-phase actions, exploration
        # noise (DDPG/TD3) or action samples (SAC), predict(deterministic=False), network
        # initialisation, and torch-side sampling in updates (SAC's actions, TD3's target noise)
        buffer_seed, action_seed, noise_seed, explore_seed, predict_seed, init_seed, torch_seed = (
            np.random.SeedSequence(config.seed).spawn(7)
        )
        self.replay_buffer = self.layout.make_buffer(config.buffer_size, buffer_seed)
        self.action_rng = np.random.Generator(np.random.PCG64(action_seed))
        self.explore_rng = np.random.Generator(np.random.PCG64(explore_seed))
        self.predict_rng = np.random.Generator(np.random.PCG64(predict_seed))
        self.torch_generator = torch.Generator(device=self.device).manual_seed(int(torch_seed.generate_state(1)[0]))
        self._build(torch.Generator(device=self.device).manual_seed(int(init_seed.generate_state(1)[0])), noise_seed)
        self.stats = EpisodeStats(config.num_envs, config.reward_window, config.error_window, config.error_tail_steps)

        self.num_episodes = 0  # finished env-episodes
        self.num_env_steps = 0  # env steps (rows x vector steps)
        self.num_gradient_steps = 0
        self.num_rounds = 0  # update rounds trained
        self._rounds_accounted = 0  # multiples of update_every_episodes already handled
        self._log_index = 0
        self._checkpoint_index = 0
        self._sync_index = 0  # env resets at sync points so far (envs without get_state)
        self._obs: np.ndarray | None = None  # observations of the running episodes
        self._pending_env_state = None
        self._loss_sums: dict[str, torch.Tensor] = {}
        self._loss_counts: dict[str, int] = {}
        self._elapsed_s = 0.0  # wall seconds in learn() before the running call, over all sessions
        self._learn_started: float | None = None  # perf_counter() at the start of the running learn()
        self._unknown_env: str | None = None  # why learn and save must refuse (a format-1 checkpoint without its env)

    # --- hooks of the algorithms

    def _build(self, generator: torch.Generator, noise_seed: np.random.SeedSequence) -> None:
        """Create networks, target networks, optimisers (and exploration noise)."""
        raise NotImplementedError

    def _networks(self) -> dict[str, torch.nn.Module]:
        """Every network with a ``.flat`` buffer, by name (checkpointed)."""
        raise NotImplementedError

    def _optimizers(self) -> dict:
        raise NotImplementedError

    def _flat_parameters(self) -> dict[str, tuple[FlatParameters, int]]:
        """Every parameter buffer by name (networks, targets, SAC's log alpha) with its number of
        head groups (a critic's ``num_q``, else 1): what a seed ensemble packs per seed."""
        return {name: (net.flat, getattr(net, "num_q", 1)) for name, net in self._networks().items()}

    def _parameters(self) -> dict[str, torch.Tensor]:
        """Every parameter buffer's data by name: checked after each round."""
        return {name: flat.data for name, (flat, _) in self._flat_parameters().items()}

    def _gradient_step(self, batch: TorchBatch, last_of_round: bool) -> dict[str, torch.Tensor]:
        """One gradient step, the algorithm's whole update: the critic, the actor when it is due
        (``updates.actor_due``), the targets when they are (``updates.targets_due``, which needs
        ``last_of_round``); returns the detached losses by name."""
        raise NotImplementedError

    def _policy(self, obs: np.ndarray, mode: str) -> np.ndarray:
        """Actions ``[K, B, act]`` for actor inputs ``[K or 1, B, obs]`` (numpy); mode is
        "deterministic", "explore" (training exploration) or "sample" (predict, deterministic=False)."""
        raise NotImplementedError

    def _extra_state(self) -> dict:
        return {}

    def _load_extra_state(self, state: dict) -> None:
        """Restore what ``_extra_state`` saved."""

    def _extra_scalars(self) -> dict[str, float]:
        return {}

    def _on_episodes_end(self, rows: np.ndarray) -> None:
        """Env rows whose episode just ended (exploration noise processes restart there)."""

    def _on_env_reset(self) -> None:
        """All env rows were reset."""

    # --- env handling

    def _make_env(self):
        return make_vector_env(self.config.env_id, self.config.num_envs, **self.config.env_kwargs)

    def _check_env_rows(self, env) -> None:
        if env.num_envs != self.config.num_envs:
            raise ValueError(f"env has num_envs={env.num_envs} but config.num_envs={self.config.num_envs}")

    def _require_env(self):
        if self.env is None:
            if self._unknown_env is not None:
                raise ValueError(self._unknown_env)
            env = self._make_env()
            if EnvSpec.from_env(env) != self.spec:
                raise ValueError(f"config.env_id builds an env with {EnvSpec.from_env(env)}, the learner has {self.spec}")
            self._check_env_rows(env)
            self.env = env
        return self.env

    @property
    def elapsed_s(self) -> float:
        """Wall seconds spent in ``learn``, summed over sessions (restored from a checkpoint)."""
        running = 0.0 if self._learn_started is None else time.perf_counter() - self._learn_started
        return self._elapsed_s + running

    @property
    def env_is_stateful(self) -> bool:
        return self.env is not None and hasattr(self.env, "get_state") and hasattr(self.env, "set_state")

    def _reset_env(self) -> None:
        """Reset every row from a seed derived from ``(config.seed, sync point k)``, k = 0 at the start.

        Derived, not ``config.seed`` itself: the vector env seeds row i with ``seed + i``
        (Gymnasium's convention), so runs of seeds s and s + 1 seeded directly would share all but
        one of their rows' episodes, and a comparison over seeds would count them twice."""
        seed = _derived_seed(self.config.seed, 1000, self._sync_index)
        self._obs, _ = self.env.reset(seed=seed)
        self.stats.reset_rows()
        self._on_env_reset()

    # --- the loop

    def learn(
        self,
        total_episodes: int,
        callback: Callback | None = None,
        *,
        log_dir: str | os.PathLike | None = None,
        checkpoint_dir: str | os.PathLike | None = None,
        resume: bool = False,
        progress_bar: bool | Progress = False,
        on_message: Callable[[str], Any] | None = None,
        should_stop: Callable[[OffPolicyLearner], bool] | None = None,
        on_checkpoint: Callable[[OffPolicyLearner, Path], Any] | None = None,
    ) -> OffPolicyLearner:
        """Train until ``total_episodes`` env-episodes have finished in all (counting any before a resume).

        ``progress_bar``: True shows ``algorithms.logger.Progress`` (a bar on a terminal, else a
        line every few seconds on stderr); pass a ``Progress`` to set its budget or stream.
        ``callback(learner, row)`` runs after every logged row (``row``: the scalars by name plus
        ``"episodes"``); returning ``False`` stops training. ``should_stop(learner)`` is asked
        before every vector step, so at a safe point (between env steps, after an update round,
        never inside one); True stops training there. It runs once per step: keep it cheap
        (``experiments.training`` checks its wall-time budget and a signal flag). With
        ``resume=True`` and a checkpoint in ``checkpoint_dir``, training continues from the newest
        intact one (config and env must be equal); damaged newer ones are renamed ``*.damaged`` and
        reported to ``on_message`` (default: ``warnings.warn``), and ``log_dir/metrics.jsonl`` is
        rolled back to that checkpoint's episode (to no rows when there is none).
        Scheduled checkpoints and a final one (also when stopped, unless nothing changed since the
        last) go to ``checkpoint_dir`` when given, each followed by ``on_checkpoint(learner, path)``;
        without ``resume`` it must not hold checkpoints from beyond this learner's episode count
        (another run's, which pruning would keep in place of this run's).
        """
        rounds = self.learning(
            total_episodes, callback, log_dir=log_dir, checkpoint_dir=checkpoint_dir, resume=resume,
            progress_bar=progress_bar, on_message=on_message, should_stop=should_stop, on_checkpoint=on_checkpoint,
        )  # fmt: skip
        with contextlib.closing(rounds):  # an error in train() still closes the loop's logger
            for gradient_steps, batch_size in rounds:
                self.train(gradient_steps, batch_size)
        return self

    def learning(
        self,
        total_episodes: int,
        callback: Callback | None = None,
        *,
        log_dir: str | os.PathLike | None = None,
        checkpoint_dir: str | os.PathLike | None = None,
        resume: bool = False,
        progress_bar: bool | Progress = False,
        on_message: Callable[[str], Any] | None = None,
        should_stop: Callable[[OffPolicyLearner], bool] | None = None,
        on_checkpoint: Callable[[OffPolicyLearner, Path], Any] | None = None,
        step_env: bool = True,
    ) -> Iterator[tuple[int, int] | EnvStepRequest]:
        """``learn`` as a generator: it does everything ``learn`` does except the gradient steps, and
        yields ``(gradient_steps, batch_size)`` whenever an update round is due, expecting the caller
        to have trained that round (``train``) when it asks for the next item. ``learn`` trains
        each round itself; ``algorithms.seeds.SeedEnsemble`` drives several learners' loops and
        trains their rounds together. With ``step_env=False`` the loop does not step its env
        either: it yields an ``EnvStepRequest`` and expects ``env.step``'s result to be sent back
        (the env is still its own for resets and checkpoints: the ensemble gives each seed a
        ``rows`` view of one shared batch)."""
        if not is_int_at_least(total_episodes, 1):
            raise ValueError(f"total_episodes={total_episodes!r} is invalid; allowed: an integer >= 1")
        if resume and checkpoint_dir is None:
            raise ValueError("resume=True needs a checkpoint_dir to resume from; allowed: a directory path")
        latest = None if checkpoint_dir is None else ckpt.latest_checkpoint(checkpoint_dir)
        resumed_at = None
        if resume and latest is not None:
            path, state, damaged = self._resume_point(checkpoint_dir)
            for exc in damaged:
                exc.path.rename(exc.path.with_name(exc.path.name + ".damaged"))
                message = f"{exc}; renamed it to {exc.path.name}.damaged and resumed from {path.name}"
                if on_message is None:
                    warnings.warn(message, stacklevel=2)
                else:
                    on_message(message)
            self._restore(state, path)
            resumed_at = self.num_episodes
        elif latest is not None and (other := ckpt.checkpoint_episodes(latest)) > self.num_episodes:
            raise ValueError(
                f"checkpoint_dir {checkpoint_dir} holds another run's checkpoints (up to episode {other}); "
                "pass resume=True to continue that run, or use an empty folder"
            )
        env = self._require_env()
        if self._pending_env_state is not None:
            if not self.env_is_stateful:
                raise ValueError("the checkpoint holds an env state, but this env has no set_state()")
            env.set_state(self._pending_env_state)
            self._pending_env_state = None
        elif self._obs is None:
            self._reset_env()

        cfg = self.config
        rollback = resumed_at if resumed_at is not None else (0 if resume else None)  # metrics.jsonl keeps rows <= this
        progress = Progress(total_episodes) if progress_bar is True else (progress_bar or None)
        logger = TrainLogger(log_dir, total_episodes, self.num_episodes, progress, rollback, on_message, self.elapsed_s)
        clock = {"time": time.perf_counter(), "env_steps": self.num_env_steps, "gradient_steps": self.num_gradient_steps}
        last_saved = self.num_env_steps if resumed_at is not None else None  # the env step of the newest checkpoint

        def save() -> None:
            nonlocal last_saved
            path = self._checkpoint(checkpoint_dir)
            last_saved = self.num_env_steps
            if path is not None and on_checkpoint is not None:
                on_checkpoint(self, path)

        self._learn_started = time.perf_counter()
        try:
            while self.num_episodes < total_episodes:
                if should_stop is not None and should_stop(self):
                    break
                if step_env:
                    finished = self._collect_step(env)
                else:
                    actions = self._training_actions(self._obs)
                    finished = self._record_step(actions, (yield EnvStepRequest(actions)))
                logger.progress(finished, self.num_episodes, self.elapsed_s)
                if not finished:
                    continue
                yield from self._due_rounds()
                stop = False
                if self.num_episodes // cfg.log_every_episodes > self._log_index:
                    self._log_index = self.num_episodes // cfg.log_every_episodes
                    row = self._log_row(clock)
                    logger.log(self.num_episodes, row)
                    stop = callback is not None and callback(self, {"episodes": self.num_episodes, **row}) is False
                if self.num_episodes // cfg.checkpoint_every_episodes > self._checkpoint_index:
                    self._checkpoint_index = self.num_episodes // cfg.checkpoint_every_episodes
                    save()
                if stop:
                    break
            if checkpoint_dir is not None and last_saved != self.num_env_steps:
                save()
        finally:
            self._elapsed_s, self._learn_started = self.elapsed_s, None
            logger.close()

    def _collect_step(self, env) -> int:
        """Act, step the env, store the transitions; returns the number of episodes that finished."""
        actions = self._training_actions(self._obs)
        return self._record_step(actions, env.step(actions))

    def _record_step(self, actions: np.ndarray, result: tuple) -> int:
        """Store the transitions of one env step (``result``: what ``env.step(actions)`` returned)
        and count the episodes that finished."""
        obs = self._obs
        next_obs, rewards, terminated, truncated, infos = result
        final_obs = infos.get("final_observation", next_obs)
        self.layout.store(self.replay_buffer, obs, actions, rewards, final_obs, terminated, truncated)
        done = np.logical_or(terminated, truncated).any(axis=1)
        finished = self.stats.step(rewards, done, infos.get("error_m"))
        self._obs = next_obs
        self.num_env_steps += obs.shape[0]
        if finished:
            self.num_episodes += finished
            self._on_episodes_end(done)
        return finished

    def _training_actions(self, obs: np.ndarray) -> np.ndarray:
        """Uniform random actions during the random-start phase, then the policy with exploration."""
        if self.num_episodes < self.config.random_episodes:
            return self.action_rng.uniform(-1.0, 1.0, (obs.shape[0], obs.shape[1], self.spec.action_dim)).astype(np.float32)
        return self._act(obs, "explore")

    def _due_rounds(self) -> Iterator[tuple[int, int]]:
        """One round of ``updates_per_round`` steps per multiple of ``update_every_episodes`` passed,
        as ``(gradient_steps, batch_size)`` for the caller to train."""
        cfg = self.config
        due = self.num_episodes // cfg.update_every_episodes
        while self._rounds_accounted < due:
            self._rounds_accounted += 1
            batch_size = cfg.batch_size(self.num_episodes)
            if len(self.replay_buffer) >= batch_size:
                yield cfg.updates_per_round, batch_size

    def train(self, gradient_steps: int, batch_size: int | None = None) -> None:
        """One update round: ``gradient_steps`` gradient steps on fresh batches from the replay buffer.

        Actor (and target) updates follow ``policy_delay`` counted in gradient steps, or, with
        ``delay_unit="update_round"``, in rounds (the actor trains in every ``policy_delay``-th round
        and the targets are soft-updated once at the end of every round, as the public code does);
        each algorithm's ``_gradient_step`` asks ``algorithms.updates.actor_due`` and ``targets_due``.
        """
        if not is_int_at_least(gradient_steps, 1):
            raise ValueError(f"gradient_steps={gradient_steps!r} is invalid; allowed: an integer >= 1")
        if batch_size is not None and not is_int_at_least(batch_size, 1):
            raise ValueError(f"batch_size={batch_size!r} is invalid; allowed: an integer >= 1 or None (the schedule's)")
        batch_size = self.config.batch_size(self.num_episodes) if batch_size is None else batch_size
        self._accumulate_losses(self._train_round(gradient_steps, batch_size))

    def _train_round(self, gradient_steps: int, batch_size: int) -> dict[str, list[tuple[int, torch.Tensor]]]:
        """``train`` without the checks and the loss bookkeeping: the round's losses by name, each a
        list of ``(gradient step, loss)`` (a loss is ``[num_seeds]`` with a seed axis)."""
        losses: dict[str, list[tuple[int, torch.Tensor]]] = {}
        for step in range(1, gradient_steps + 1):
            self.num_gradient_steps += 1
            batch = self.layout.sample(self.replay_buffer, batch_size, self.device)
            for name, value in self._gradient_step(batch, last_of_round=step == gradient_steps).items():
                losses.setdefault(name, []).append((self.num_gradient_steps, value))
        self.num_rounds += 1
        return losses

    def _accumulate_losses(self, losses: dict[str, list[tuple[int, torch.Tensor]]]) -> None:
        """Check the round's losses and the networks' parameters (one host sync per round) and add
        the losses to the running sums."""
        stacked = {name: torch.stack([value for _, value in items]) for name, items in losses.items()}
        parameters = self._parameters()
        checks = [torch.isfinite(values) for values in stacked.values()]
        checks += [torch.isfinite(data).all().view(1) for data in parameters.values()]
        if not bool(torch.cat(checks).all()):
            self._raise_non_finite(losses, stacked, parameters)
        for name, values in stacked.items():
            self._loss_sums[name] = self._loss_sums.get(name, 0.0) + values.sum()
            self._loss_counts[name] = self._loss_counts.get(name, 0) + len(values)

    def _raise_non_finite(self, losses: dict, stacked: dict[str, torch.Tensor], parameters: dict[str, torch.Tensor]) -> None:
        """Raise ``NonFiniteLossError`` for the earliest non-finite loss, else the first non-finite network."""
        first_bad = None
        for name, values in stacked.items():
            bad = torch.nonzero(~torch.isfinite(values))
            if len(bad):
                i = int(bad[0, 0])
                if first_bad is None or losses[name][i][0] < first_bad[0]:
                    first_bad = (losses[name][i][0], name, float(values[i]))
        if first_bad is not None:
            raise NonFiniteLossError(*first_bad)
        for name, data in parameters.items():
            bad = torch.nonzero(~torch.isfinite(data))
            if len(bad):
                raise NonFiniteLossError(self.num_gradient_steps, None, float(data[int(bad[0, 0])]), network=name)

    def _log_row(self, clock: dict) -> dict[str, float]:
        now = time.perf_counter()
        elapsed = max(now - clock["time"], 1e-9)
        row = dict(self.stats.scalars())
        row.update(self._extra_scalars())
        for name, total in self._loss_sums.items():
            row[f"train/{name}"] = float(total) / self._loss_counts[name]
        self._loss_sums.clear()
        self._loss_counts.clear()
        row["train/batch_size"] = float(self.config.batch_size(self.num_episodes))
        row["train/gradient_steps"] = float(self.num_gradient_steps)
        row["time/episodes"] = float(self.num_episodes)
        row["time/env_steps"] = float(self.num_env_steps)
        row["time/sps"] = (self.num_env_steps - clock["env_steps"]) / elapsed
        row["time/gradient_steps_per_s"] = (self.num_gradient_steps - clock["gradient_steps"]) / elapsed
        row["time/elapsed_s"] = self.elapsed_s
        clock.update(time=now, env_steps=self.num_env_steps, gradient_steps=self.num_gradient_steps)
        return row

    # --- acting

    def _act(self, obs: np.ndarray, mode: str) -> np.ndarray:
        """Env-shaped actions ``[B, N', act]`` for observations ``[B, N', obs]`` (float32 numpy)."""
        actions = self._policy(self.layout.policy_obs(obs), mode)
        return np.ascontiguousarray(self.layout.env_actions(actions, obs.shape), dtype=np.float32)

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Actions for observations ``[obs_dim]``, ``[N, obs_dim]`` or ``[B, N, obs_dim]``; the result has
        the same leading shape and last axis ``action_dim``. Evaluation uses ``deterministic=True``:
        mu(o) for DDPG/TD3, tanh(mean) for SAC. ``deterministic=False`` samples the SAC policy, or
        adds Gaussian noise of the current exploration scale for DDPG/TD3, from generators separate
        from training's. For a residual env (``env_kwargs["residual_base"]``) the result is the env's
        action, ``rostrack_mpe.residual.compose(base(obs), output, scale)``, not the correction."""
        array = np.asarray(obs, dtype=np.float32)
        entity_layout = getattr(self, "entity_layout", None)  # network="deepsets": any N x M (set_entity_layout)
        obs_dim = self.spec.obs_dim if entity_layout is None else entity_layout.obs_dim
        if array.ndim not in (1, 2, 3) or array.shape[-1] != obs_dim:
            raise ValueError(
                f"obs has shape {array.shape}; expected [obs_dim], [N, obs_dim] or [B, N, obs_dim] with obs_dim={obs_dim}"
            )
        batched = array.reshape((1,) * (3 - array.ndim) + array.shape)
        if self.config.multi_agent == "centralised" and batched.shape[1] != self.spec.num_agents:
            raise ValueError(
                f"with per-tracker actors the tracker axis must have {self.spec.num_agents} entries; got shape {array.shape}"
            )
        batched = np.ascontiguousarray(batched)
        actions = self._act(batched, "deterministic" if deterministic else "sample")
        if self.to_env_action is not None:
            actions = self.to_env_action(batched, actions)
        return actions.reshape(array.shape[:-1] + (self.spec.action_dim,))
