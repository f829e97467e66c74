"""A learner's state: what a checkpoint holds, how it is written, verified, checked and restored.

``Checkpointing`` is the part of ``OffPolicyLearner`` (``algorithms.base``) that saves and loads.
A checkpoint holds the learner config (with ``env_id`` and ``env_kwargs``: the env it trains on,
so ``load`` rebuilds exactly that env), networks, optimisers, log alpha, counters (with
``elapsed_s``, the wall seconds spent in ``learn`` over all sessions), every generator state
(replay sampling, random actions, noise, torch sampling), the episode statistics and, unless
``checkpoint_replay_buffer=False``, the replay buffer. If the env offers ``get_state()`` /
``set_state()`` (``rostrack_mpe``'s vector env does), its state and the current observations go in
too, and a resumed run continues the uninterrupted one bit for bit (on CPU). An env without them
cannot be restored mid-episode, so for such envs every checkpoint is a *sync point*: right after
writing it the loop resets all env rows with a seed derived from ``(seed, checkpoint number)``, in
the uninterrupted run as in a resumed one, and the two again agree bit for bit. The episodes
running at that moment are dropped from the statistics (their transitions stay in the buffer).
Scheduled checkpoints are sync points even when no checkpoint directory is given, so the learning
curve does not depend on whether checkpoints are written. With a directory, ``learn()`` also writes
a checkpoint when it returns (for such envs one more sync point, so that continuing in the same
process and resuming from that file agree). ``save()`` outside the loop stores the same state; for
an env without ``get_state`` the learner loaded from it starts the next sync point's episodes.

Reading a checkpoint (``read_checkpoint``) verifies its digest (``algorithms.checkpoint``), its
keys and that its weights are finite; anything else is a one-line ``CorruptCheckpointError``. A
resume whose newest checkpoint is damaged sets that file aside (``.damaged``), says so, and
continues from the newest intact one; a resume whose env or config differs from the checkpoint's
is refused, naming the fields. Learner-state formats (``CHECKPOINT_FORMAT``, the payload's
``format`` key): 2 records the env and ``elapsed_s``; 1 (no file header, no ``elapsed_s``,
``env_kwargs={}``) still loads for ``predict``, with ``load(path, env_kwargs=...)`` giving the env
it was trained on, and cannot be resumed. The state holds only tensors, arrays and plain values
(``checkpoint.to_saveable``), so no class is pickled by its module path.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Self

import torch

from algorithms import checkpoint as ckpt
from algorithms.envs import EnvSpec, env_differences

CHECKPOINT_FORMAT = 2
READABLE_FORMATS = (1, 2)
ENV_FIELDS = ("env_id", "env_kwargs")  # the config fields that define the env (compared by algorithms.envs)
STATE_KEYS = (
    "format", "algorithm", "config", "spec", "networks", "optimizers", "extra", "counters", "rng", "stats",
    "loss_sums", "loss_counts", "obs", "env_state", "replay_buffer",
)  # fmt: skip


def read_checkpoint(path: str | os.PathLike) -> dict:
    """The learner state in checkpoint file ``path``, verified: digest (format 2), keys, a known
    format and finite weights; ``CorruptCheckpointError`` (one line, naming the file) otherwise."""
    path = Path(path)
    state = ckpt.from_saveable(ckpt.load(path))
    missing = [key for key in STATE_KEYS if key not in state] if isinstance(state, dict) else list(STATE_KEYS)
    if missing:
        raise ckpt.CorruptCheckpointError(path, f"it holds no learner state (missing {', '.join(missing)})")
    if state["format"] not in READABLE_FORMATS:
        readable = " and ".join(map(str, READABLE_FORMATS))
        raise ValueError(f"checkpoint {path} has learner-state format {state['format']!r}; this code reads {readable}")
    for name, weights in state["networks"].items():
        if not (isinstance(weights, torch.Tensor) and bool(torch.isfinite(weights).all())):
            raise ckpt.CorruptCheckpointError(path, f"non-finite weights in {name}")
    return state


def newest_intact_checkpoint(directory: str | os.PathLike) -> tuple[Path, dict, list[ckpt.CorruptCheckpointError]] | None:
    """The newest checkpoint in ``directory`` that reads intact, its state, and the errors of the
    newer ones that did not; None if there is no checkpoint. A ValueError if none is intact."""
    damaged: list[ckpt.CorruptCheckpointError] = []
    found = ckpt.list_checkpoints(directory)
    for path in reversed(found):
        try:
            return path, read_checkpoint(path), damaged
        except ckpt.CorruptCheckpointError as exc:
            damaged.append(exc)
    if damaged:
        raise ValueError(f"cannot resume: no intact checkpoint in {directory} ({'; '.join(map(str, damaged))})")
    return None


class Checkpointing:
    """Save, load and resume for ``OffPolicyLearner``: the state dict, its checks, sync points."""

    def _checkpoint(self, checkpoint_dir: str | os.PathLike | None) -> Path | None:
        """Write a checkpoint (if a directory is given) and return its path; for envs without
        get_state, also a sync point."""
        path = None
        if checkpoint_dir is not None:
            path = ckpt.atomic_save(self._state_dict(), ckpt.checkpoint_path(checkpoint_dir, self.num_episodes))
            ckpt.prune(checkpoint_dir, self.config.keep_checkpoints)
        if not self.env_is_stateful:
            self._sync_index += 1
            self._reset_env()
        return path

    def save(self, path: str | os.PathLike, include_replay_buffer: bool | None = None) -> Path:
        """Write everything needed to continue training to ``path``, atomically."""
        return ckpt.atomic_save(self._state_dict(include_replay_buffer), path)

    @classmethod
    def load(cls, path: str | os.PathLike, env=None, *, env_kwargs: dict | None = None) -> Self:
        """A learner from a checkpoint file, or from the newest checkpoint in a directory.

        Without ``env`` the learner can ``predict`` at once; ``learn`` builds the env the checkpoint
        records (``config.env_id``, ``config.env_kwargs``). ``env_kwargs`` is the env of a format-1
        checkpoint, which records none (without it such a learner refuses to ``learn``); for a
        format-2 one it must describe the recorded env (a check, e.g. against a run's config file).
        """
        path = ckpt.resolve(path)
        return cls._from_state(read_checkpoint(path), path, env, env_kwargs)

    @classmethod
    def _from_state(cls, state: dict, path: Path, env=None, env_kwargs: dict | None = None) -> Self:
        """A learner from the verified checkpoint ``state`` read from ``path``."""
        if state["algorithm"] != cls.name:
            raise ValueError(f"{path} holds a {state['algorithm']!r} learner, not {cls.name!r}")
        config = state["config"]
        if env_kwargs is not None and state["format"] == 1:
            config = {**config, "env_kwargs": env_kwargs}
        elif env_kwargs is not None:
            differing = env_differences((config["env_id"], config["env_kwargs"]), (config["env_id"], env_kwargs))
            if differing:
                raise ValueError(f"{path} records another env than the one given: it differs in {', '.join(differing)}")
        learner = cls(cls.config_class.from_dict(config), env=env, spec=EnvSpec(**state["spec"]))
        if state["format"] == 1 and env_kwargs is None and env is None:
            learner._unknown_env = (
                f"{path} is a format-1 checkpoint, which does not record its env; "
                "pass env= or env_kwargs= to load() to train or save it"
            )
        learner._restore(state, path)
        return learner

    def _restore(self, state: dict, path: Path) -> None:
        """``_load_state``, with a state that does not fit this learner reported as corrupt."""
        try:
            self._load_state(state)
        except (KeyError, TypeError, RuntimeError, ValueError, IndexError) as exc:
            detail = " ".join(str(exc).split())[:200]
            reason = f"its state does not fit a {self.name} learner ({type(exc).__name__}: {detail})"
            raise ckpt.CorruptCheckpointError(path, reason) from None

    def _check_compatible(self, state: dict, path: Path) -> None:
        """Refuse to resume from ``state`` (read from ``path``) unless algorithm, env, config and sizes are this learner's."""
        if state["algorithm"] != self.name:
            raise ValueError(f"the checkpoint holds a {state['algorithm']!r} learner, not {self.name!r}")
        saved = state["config"]
        if state["format"] == 1:
            raise ValueError(
                f"cannot resume from {path}: a format-1 checkpoint does not record its env; "
                "load it with load(path, env_kwargs=...) and call learn() on that learner"
            )
        mine = self.config.to_dict()
        differing = env_differences((saved["env_id"], saved["env_kwargs"]), (mine["env_id"], mine["env_kwargs"]))
        if differing:
            raise ValueError(f"cannot resume: the checkpoint's env differs in {', '.join(differing)}")
        keys = (set(mine) | set(saved)) - set(ENV_FIELDS)
        differing = sorted(k for k in keys if mine.get(k) != saved.get(k))
        if differing:
            raise ValueError(f"cannot resume: the checkpoint's config differs in {differing}")
        if EnvSpec(**state["spec"]) != self.spec:
            raise ValueError(f"cannot resume: the checkpoint was built for {state['spec']}, the learner for {self.spec}")

    def _state_dict(self, include_replay_buffer: bool | None = None) -> dict:
        if self._unknown_env is not None:
            raise ValueError(self._unknown_env)  # a checkpoint it wrote would claim env_kwargs={}
        for name, net in self._networks().items():
            if not bool(torch.isfinite(net.flat.data).all()):
                raise RuntimeError(f"refusing to checkpoint non-finite parameters of {name}")
        include = self.config.checkpoint_replay_buffer if include_replay_buffer is None else include_replay_buffer
        # how a loaded learner gets its env back: the saved env state, or a reset with the seed of sync
        # point ``sync_index`` (the next one, when the running episodes cannot be saved)
        if self._pending_env_state is not None:
            env_state, obs, sync_index = self._pending_env_state, self._obs, self._sync_index
        elif self._obs is None:
            env_state, obs, sync_index = None, None, self._sync_index
        elif self.env_is_stateful:
            env_state, obs, sync_index = self.env.get_state(), self._obs.copy(), self._sync_index
        else:
            env_state, obs, sync_index = None, None, self._sync_index + 1
        state = {
            "format": CHECKPOINT_FORMAT,
            "algorithm": self.name,
            "config": self.config.to_dict(),
            "spec": dataclasses.asdict(self.spec),
            "networks": {name: net.flat.data.detach().cpu().clone() for name, net in self._networks().items()},
            "optimizers": {name: opt.state_dict() for name, opt in self._optimizers().items()},
            "extra": self._extra_state(),
            "counters": {
                "num_episodes": self.num_episodes,
                "num_env_steps": self.num_env_steps,
                "num_gradient_steps": self.num_gradient_steps,
                "num_rounds": self.num_rounds,
                "rounds_accounted": self._rounds_accounted,
                "log_index": self._log_index,
                "checkpoint_index": self._checkpoint_index,
                "sync_index": sync_index,
                "elapsed_s": self.elapsed_s,
            },
            "rng": {
                "torch": self.torch_generator.get_state(),
                "actions": self.action_rng.bit_generator.state,
                "explore": self.explore_rng.bit_generator.state,
                "predict": self.predict_rng.bit_generator.state,
            },
            "stats": self.stats.state_dict(),
            "loss_sums": {k: float(v) for k, v in self._loss_sums.items()},
            "loss_counts": dict(self._loss_counts),
            "obs": obs,
            "env_state": env_state,
            "replay_buffer": self.replay_buffer.state_dict() if include else None,
        }
        return ckpt.to_saveable(state)

    def _load_state(self, state: dict) -> None:
        for name, net in self._networks().items():
            net.flat.data.copy_(state["networks"][name])
        for name, opt in self._optimizers().items():
            opt.load_state_dict(state["optimizers"][name])
        self._load_extra_state(state["extra"])
        c = state["counters"]
        self.num_episodes, self.num_env_steps = c["num_episodes"], c["num_env_steps"]
        self.num_gradient_steps, self.num_rounds = c["num_gradient_steps"], c["num_rounds"]
        self._rounds_accounted, self._log_index = c["rounds_accounted"], c["log_index"]
        self._checkpoint_index, self._sync_index = c["checkpoint_index"], c["sync_index"]
        self._elapsed_s = float(c["elapsed_s"]) if state["format"] >= 2 else 0.0  # format 1 did not record it
        self.torch_generator.set_state(state["rng"]["torch"])
        self.action_rng.bit_generator.state = state["rng"]["actions"]
        self.explore_rng.bit_generator.state = state["rng"]["explore"]
        self.predict_rng.bit_generator.state = state["rng"]["predict"]
        self.stats.load_state_dict(state["stats"])
        self._loss_sums = {k: torch.tensor(v) for k, v in state["loss_sums"].items()}
        self._loss_counts = dict(state["loss_counts"])
        if state["replay_buffer"] is not None:
            self.replay_buffer.load_state_dict(state["replay_buffer"])
        self._obs = state["obs"]
        self._pending_env_state = state["env_state"]

    def check_resume(self, checkpoint_dir: str | os.PathLike) -> Path | None:
        """The checkpoint ``learn(resume=True)`` would continue from, or None if the folder holds
        none; raises what that resume would (damaged checkpoints only if none is intact, another
        algorithm, config or env). Lets a caller refuse before it writes anything."""
        found = self._resume_point(checkpoint_dir)
        return None if found is None else found[0]

    def _resume_point(self, checkpoint_dir: str | os.PathLike):
        found = newest_intact_checkpoint(checkpoint_dir)
        if found is not None:
            self._check_compatible(found[1], found[0])
        return found
