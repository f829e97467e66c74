"""Seeds as an ensemble axis: S learners of one config trained in one process, one batched update.

Each member is an ordinary learner (DDPG, TD3 or SAC, ``multi_agent="shared"``) with its own seed:
its own env batch, replay buffer, generators, networks, optimisers, statistics, logs and
checkpoints. ``SeedEnsemble.learn`` runs every member's training loop (``OffPolicyLearner.learning``,
which yields when an update round is due) and trains the members' due rounds together: an *engine*,
a learner of the same class whose networks hold S members (``num_seeds=S``: one ``baddbmm`` per
layer for all seeds, ``algorithms.networks``), takes the members' parameters and optimiser moments,
runs the round, and gives them back. What would couple seeds is kept per seed:

- replay sampling: each gradient step samples every member's own buffer with its own generator
  (``multiagent.SeedStackedLayout``);
- torch-side noise (SAC's action samples, TD3's target smoothing): each seed's slice of the noise
  comes from that member's own generator (``networks.standard_normal``);
- losses are summed per seed (``updates.mse_per_head``, ``updates.seed_sum``), so a seed's
  gradient is its own loss's; SAC's log alpha is one entry per seed;
- gradient-norm clipping takes each seed's own norm (``FlatAdam.seed_positions``);
- schedules: the batch size follows each member's own episode count, and so do DDPG's and TD3's
  exploration-noise decay (acting is the member's own); the learning rates are constants of the
  config; members in one engine round share Adam's step count, the policy-delay phase and the
  batch size because rounds are grouped by them (with the gradient-step and round counters);
- NaN checks: each member checks its own losses and parameters after the round, and a member that
  fails stops alone (its error is returned, the others go on).

A member's loop collects env steps until its next round is due, then waits for the others; its own
sequence of acting, storing and training is that of the same learner alone, so the numbers are the
same where the arithmetic is: a batched matrix product computes each member as the unbatched one
does, and the tests check that a SAC member (MLP or DeepSets, with or without clipping and the
automatic temperature) ends bit for bit as the lone learner on CPU. DDPG's and TD3's actors (and
DDPG's critic) are one-member networks with a 1-wide last layer, which alone MKL computes as a
matrix-vector product that rounds differently: those members agree with the lone learner to about
1e-7 relative after the tests' 25 gradient steps (tested within 1e-5). No member's numbers depend
on the others' (tested bit for bit). A round with one member left is that member's own ``train``.

The env steps are batched too where the members' envs are tracking vector envs: one env of S x B
rows, member i's env a view of rows ``[i B, (i + 1) B)`` (``TrackingVectorEnv.rows``) for its
resets and checkpoints, and each step of the members that are not waiting at a round is one
``step(actions, rows=...)`` of their rows (``learning(step_env=False)`` hands the actions out and
takes the result back). A row steps as it would in an env of its own (tested bit for bit), so
this changes no number; after ``learn`` each member holds a plain env with its rows' state again.
Other envs (Gymnasium tasks, residual wrappers) step per member. Acting stays per member (its own
actor, noise and generators). The wall time against one seed: ``rostrack bench seeds``,
``docs/performance.md``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from collections.abc import Mapping, Sequence

import numpy as np
import torch

from algorithms.base import EnvStepRequest, OffPolicyLearner
from algorithms.networks import FlatParameters


# glibc's mallopt parameters, and how much freed memory the process keeps
_M_TRIM_THRESHOLD, _M_TOP_PAD, _M_MMAP_THRESHOLD = -1, -2, -3
_RETAINED_BYTES = 256 * 2**20


def retain_freed_memory() -> None:
    """Keep freed heap memory in the process (glibc only; elsewhere nothing happens). An engine's
    activations are megabytes (8 seeds x batch 512 x 64 units x 2 heads = 2 MB a layer); by
    default glibc serves such blocks with mmap and returns them on free, so every gradient step
    page-faults its buffers back in (measured: 8 seeds of SAC at batch 512, ~40 -> ~33 ms a step).
    Process-wide, as ``MALLOC_MMAP_THRESHOLD_`` etc. would be; called when the first engine is built."""
    name = ctypes.util.find_library("c")
    if name is None:
        return
    try:
        mallopt = ctypes.CDLL(name).mallopt
    except (OSError, AttributeError):  # not glibc
        return
    mallopt(_M_MMAP_THRESHOLD, _RETAINED_BYTES)
    mallopt(_M_TRIM_THRESHOLD, _RETAINED_BYTES)
    mallopt(_M_TOP_PAD, _RETAINED_BYTES // 4)


def seed_positions(flat: FlatParameters, groups: int, num_seeds: int) -> torch.Tensor:
    """``[num_seeds, P]``: where seed s's P parameters lie in ``flat`` (a network of ``groups`` head
    groups of ``num_seeds`` members each, head-major as ``QEnsemble``), in the order of that seed's
    own, unstacked buffer."""
    base = flat.data.storage_offset()
    columns = []
    for param in flat.params:
        start = param.storage_offset() - base
        positions = torch.arange(start, start + param.numel(), device=flat.data.device).view(groups, num_seeds, -1)
        columns.append(positions.transpose(0, 1).reshape(num_seeds, -1))
    return torch.cat(columns, 1)


class _Engine:
    """A learner with a seed axis of ``size`` members and the maps between its buffers and the
    members' (parameters, target networks, Adam moments)."""

    def __init__(self, template: OffPolicyLearner, size: int):
        self.learner = type(template)(template.config, spec=template.spec, num_seeds=size)
        self.positions: dict[str, torch.Tensor] = {}
        for name, (flat, groups) in self.learner._flat_parameters().items():
            self.positions[name] = seed_positions(flat, groups, size)
        by_flat = {id(flat): name for name, (flat, _) in self.learner._flat_parameters().items()}
        self.optimizers = {name: by_flat[id(opt.params)] for name, opt in self.learner._optimizers().items()}
        for name, opt in self.learner._optimizers().items():
            opt.seed_positions = self.positions[self.optimizers[name]]

    def _pairs(self, members: Sequence[OffPolicyLearner]):
        """(engine buffer, members' buffers, positions) for every packed tensor."""
        flats = self.learner._flat_parameters()
        member_flats = [m._flat_parameters() for m in members]
        for name, (flat, _) in flats.items():
            yield flat.data, [f[name][0].data for f in member_flats], self.positions[name]
        member_opts = [m._optimizers() for m in members]
        for name, opt in self.learner._optimizers().items():
            where = self.positions[self.optimizers[name]]
            yield opt.exp_avg, [o[name].exp_avg for o in member_opts], where
            yield opt.exp_avg_sq, [o[name].exp_avg_sq for o in member_opts], where

    def load(self, members: Sequence[OffPolicyLearner]) -> None:
        """Copy the members' state in (parameters, moments, step and round counters)."""
        with torch.no_grad():
            for mine, theirs, where in self._pairs(members):
                mine.index_copy_(0, where.view(-1), torch.stack(theirs).view(-1))
        first = members[0]
        for name, opt in self.learner._optimizers().items():
            opt.step_count = first._optimizers()[name].step_count
        self.learner.num_gradient_steps, self.learner.num_rounds = first.num_gradient_steps, first.num_rounds

    def bind(self, members: Sequence[OffPolicyLearner]) -> None:
        """Point sampling and torch-side noise at the members' own buffers and generators."""
        self.learner.layout.buffers = [m.replay_buffer for m in members]
        self.learner.torch_generator = [m.torch_generator for m in members]

    def store(self, members: Sequence[OffPolicyLearner]) -> None:
        """Copy the engine's state back out to the members."""
        with torch.no_grad():
            for mine, theirs, where in self._pairs(members):
                for member_tensor, row in zip(theirs, mine[where]):
                    member_tensor.copy_(row)
        for member in members:
            for name, opt in member._optimizers().items():
                opt.step_count = self.learner._optimizers()[name].step_count
            member.num_gradient_steps, member.num_rounds = self.learner.num_gradient_steps, self.learner.num_rounds


class SeedEnsemble:
    """Train ``members`` (learners of one class and one config but for the seed, ``multi_agent=
    "shared"``) in one process with one batched update per round; see the module docstring."""

    def __init__(self, members: Sequence[OffPolicyLearner]):
        members = list(members)
        if not members:
            raise ValueError("members=[] is invalid; allowed: one or more learners")
        first = members[0]
        for i, member in enumerate(members):
            if type(member) is not type(first):
                raise ValueError(f"members[{i}] is a {type(member).__name__}; allowed: {type(first).__name__}, as members[0]")
            if member.config.replace(seed=first.config.seed) != first.config or member.spec != first.spec:
                raise ValueError(f"members[{i}] differs from members[0] in more than its seed; allowed: one config, any seeds")
            if member.num_seeds != 1:
                raise ValueError(f"members[{i}] is an update engine; allowed: ordinary learners")
        if first.config.multi_agent != "shared":
            raise ValueError(f"multi_agent={first.config.multi_agent!r} cannot be trained as a seed ensemble; allowed: 'shared'")
        self.members = members
        self._engines: dict[int, _Engine] = {}
        self._resident: tuple[int, ...] | None = None  # the members whose state the engine holds now
        self._own_envs: dict[int, object] = {}  # member i's own env while it trains on rows of a shared one

    def learn(self, total_episodes: int, runs: Sequence[Mapping] | None = None) -> list[BaseException | None]:
        """Train every member to ``total_episodes`` episodes; ``runs[i]`` are member i's keyword
        arguments of ``OffPolicyLearner.learn`` (log and checkpoint folders, resume, callbacks, ...).
        Returns, per member, None or the exception that stopped it (a ``NonFiniteLossError``, a
        refused resume, ...), which stops that member only. ``KeyboardInterrupt`` stops all."""
        runs = [{}] * len(self.members) if runs is None else list(runs)
        if len(runs) != len(self.members):
            raise ValueError(f"runs has {len(runs)} entries; allowed: one per member ({len(self.members)})")
        shared = self._share_env()
        loops = [member.learning(total_episodes, **kwargs, step_env=shared is None) for member, kwargs in zip(self.members, runs)]
        errors: list[BaseException | None] = [None] * len(self.members)
        requests: dict[int, tuple[int, int] | EnvStepRequest] = {}

        def advance(i: int, value=None, error: BaseException | None = None) -> None:
            try:
                requests[i] = loops[i].throw(error) if error is not None else loops[i].send(value)
            except StopIteration:
                self._release_env(i)
            except Exception as exc:
                errors[i] = exc
                self._release_env(i)

        try:
            for i in range(len(self.members)):
                advance(i)
            while requests:
                stepping = {i: request for i, request in requests.items() if isinstance(request, EnvStepRequest)}
                if stepping:  # the members not waiting at an update round step their rows, as one batch
                    for i, result in self._step_shared(shared, stepping).items():
                        del requests[i]
                        advance(i, result)
                    continue
                for group, (gradient_steps, batch_size) in self._groups(requests).items():
                    failures = self._train(group, gradient_steps, batch_size)
                    for i in group:
                        del requests[i]
                        advance(i, error=failures.get(i))
        finally:
            for loop in loops:
                loop.close()
            for i in range(len(self.members)):
                self._release_env(i)
        return errors

    def _share_env(self):
        """One env batch for all members' rows (member i's are rows ``[i B, (i + 1) B)``, a
        ``TrackingVectorEnv.rows`` view is its env), where every member's env is a plain tracking
        vector env (one with ``rows``); a member that has stepped already brings its env's state.
        None where some member's env cannot share (another env type, a residual wrapper): then each
        steps its own."""
        try:
            envs = [member._require_env() for member in self.members]
        except Exception:  # each member's loop raises its own error, which stops that member alone
            return None
        first = envs[0]
        if not all(callable(getattr(env, "rows", None)) and type(env) is type(first) for env in envs):
            return None
        if any(env.config != first.config or env.autoreset != first.autoreset or env.num_envs != first.num_envs for env in envs):
            return None
        rows = first.num_envs
        shared = type(first)(rows * len(envs), first.config, autoreset=first.autoreset)
        for i, (member, env) in enumerate(zip(self.members, envs)):
            view = shared.rows(i * rows, (i + 1) * rows)
            if member._obs is not None:
                view.set_state(env.get_state())
            self._own_envs[i] = env
            member.env = view
        return shared

    def _release_env(self, i: int) -> None:
        """Give member i back an env of its own holding its rows' state (once its loop has ended)."""
        own = self._own_envs.pop(i, None)
        if own is not None:
            member = self.members[i]
            if member._obs is not None:
                own.set_state(member.env.get_state())
            member.env = own

    def _step_shared(self, shared, requests: Mapping[int, EnvStepRequest]) -> dict[int, tuple]:
        """One ``step`` of the requesting members' rows of the shared batch (the others' rows keep
        their state: those members wait at an update round or have finished); each requesting
        member's part of the result, as its own env would have returned it."""
        parts = {i: self.members[i].env.slice for i in sorted(requests)}  # the rows of each member's view
        actions = np.zeros((shared.num_envs, shared.num_agents, shared.single_action_space.shape[0]), dtype=np.float32)
        for i, part in parts.items():
            actions[part] = requests[i].actions
        stepped = np.concatenate([np.arange(part.start, part.stop) for part in parts.values()])
        obs, rewards, terminated, truncated, infos = shared.step(actions, rows=stepped)
        return {
            i: (obs[part], rewards[part], terminated[part], truncated[part], {k: v[part] for k, v in infos.items()})
            for i, part in parts.items()
        }

    def _groups(self, due: Mapping[int, tuple[int, int]]) -> dict[tuple[int, ...], tuple[int, int]]:
        """The due members grouped by what one engine round must share: the round's size and batch
        size, the gradient-step and round counters and the optimisers' step counts."""
        groups: dict[tuple, list[int]] = {}
        for i in sorted(due):
            member = self.members[i]
            steps = tuple(opt.step_count for opt in member._optimizers().values())
            groups.setdefault((due[i], member.num_gradient_steps, member.num_rounds, steps), []).append(i)
        return {tuple(indices): key[0] for key, indices in groups.items()}

    def _train(self, group: tuple[int, ...], gradient_steps: int, batch_size: int) -> dict[int, BaseException]:
        """One round for the members ``group``; the errors of members that failed it."""
        members = [self.members[i] for i in group]
        if len(group) == 1:
            self._resident = None
            try:
                members[0].train(gradient_steps, batch_size)
            except Exception as exc:
                return {group[0]: exc}
            return {}
        engine = self._engines.get(len(group))
        if engine is None:
            if not self._engines:
                retain_freed_memory()
            engine = self._engines[len(group)] = _Engine(members[0], len(group))
        if self._resident != group:  # the engine holds these members' state already after their last round
            engine.load(members)
        engine.bind(members)
        self._resident = None
        losses = engine.learner._train_round(gradient_steps, batch_size)
        engine.store(members)
        self._resident = group
        failures: dict[int, BaseException] = {}
        for s, (i, member) in enumerate(zip(group, members)):
            mine = {name: [(step, value[s]) for step, value in items] for name, items in losses.items()}
            try:
                member._accumulate_losses(mine)
            except Exception as exc:
                failures[i] = exc
        if failures:
            self._resident = None
        return failures
