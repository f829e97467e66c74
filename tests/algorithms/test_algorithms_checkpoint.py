"""Determinism, save/load, kill-and-resume, NaN handling (algorithms.base, algorithms.state, algorithms.checkpoint)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from checkpoint_helpers import TINY_LEARNER, assert_tree_equal
import torch

import algorithms
from algorithms import DDPG, SAC, TD3, DDPGConfig, NonFiniteLossError, SACConfig, TargetMatchVectorEnv, TD3Config
from algorithms import checkpoint as ckpt

REPO = Path(__file__).resolve().parents[2]
ALGOS = [(DDPG, DDPGConfig), (TD3, TD3Config), (SAC, SACConfig.paper_auto)]
SMALL = {**TINY_LEARNER, "checkpoint_every_episodes": 80}


class Stateless:
    """The toy env without get_state/set_state: checkpoints of runs on it are sync points."""

    def __init__(self, env):
        self._env = env

    def __getattr__(self, name):
        if name in ("get_state", "set_state"):
            raise AttributeError(name)
        return getattr(self._env, name)


class Interrupt(Exception):
    pass


def _env(kind="stateful", num_agents=1):
    env = TargetMatchVectorEnv(8, num_agents)
    return Stateless(env) if kind == "stateless" else env


def _episodes(path):
    return int(path.stem.split("_")[1])


def _full_state(learner):
    """Everything a checkpoint holds but the wall time (the one thing a rerun does not repeat)."""
    state = ckpt.from_saveable(learner._state_dict())
    assert state["counters"].pop("elapsed_s") > 0
    return state


@pytest.mark.parametrize(("cls", "make_config"), ALGOS, ids=["ddpg", "td3", "sac"])
def test_same_seed_same_parameters_after_updates(cls, make_config):
    a = cls(make_config(**SMALL), _env()).learn(200)
    b = cls(make_config(**SMALL), _env()).learn(200)
    assert a.num_gradient_steps == b.num_gradient_steps > 40
    assert_tree_equal(_full_state(a), _full_state(b))
    c = cls(make_config(**{**SMALL, "seed": 4}), _env()).learn(200)
    assert not torch.equal(a.actor.flat.data, c.actor.flat.data)


@pytest.mark.parametrize(("cls", "make_config"), ALGOS, ids=["ddpg", "td3", "sac"])
@pytest.mark.parametrize("multi_agent", ["shared", "centralised"])
def test_save_load_gives_identical_deterministic_actions(tmp_path, cls, make_config, multi_agent):
    learner = cls(make_config(**SMALL, multi_agent=multi_agent), _env(num_agents=2)).learn(120)
    path = learner.save(tmp_path / "model.pt")
    loaded = cls.load(path)
    obs = np.random.default_rng(0).normal(size=(16, 2, 2)).astype(np.float32)
    assert np.array_equal(learner.predict(obs), loaded.predict(obs))
    assert np.array_equal(learner.predict(obs[0]), loaded.predict(obs[0]))
    assert not np.array_equal(learner.predict(obs), cls(make_config(**SMALL, multi_agent=multi_agent), _env(num_agents=2)).predict(obs))
    assert type(algorithms.load_learner(path)) is cls
    with pytest.raises(ValueError, match=f"holds a '{cls.name}' learner"):
        (SAC if cls is not SAC else TD3).load(path)


@pytest.mark.parametrize(("cls", "make_config"), ALGOS, ids=["ddpg", "td3", "sac"])
@pytest.mark.parametrize("env_kind", ["stateful", "stateless"])
def test_kill_and_resume_equals_an_uninterrupted_run(tmp_path, cls, make_config, env_kind):
    config = make_config(**SMALL)
    reference = cls(config, _env(env_kind)).learn(240, log_dir=tmp_path / "ref")

    def kill(learner, row):
        if row["episodes"] >= 120:
            raise Interrupt

    with pytest.raises(Interrupt):
        cls(config, _env(env_kind)).learn(240, kill, log_dir=tmp_path / "run", checkpoint_dir=tmp_path / "ckpt")
    saved = ckpt.list_checkpoints(tmp_path / "ckpt")
    assert len(saved) == 1 and 80 <= _episodes(saved[0]) < 88  # episodes finish in steps of up to 8

    resumed = cls(config, _env(env_kind)).learn(240, log_dir=tmp_path / "run", checkpoint_dir=tmp_path / "ckpt", resume=True)
    assert resumed.num_gradient_steps == reference.num_gradient_steps
    assert_tree_equal(_full_state(resumed), _full_state(reference))

    # the logged curve continues too (rows after the checkpoint were dropped and re-logged)
    def rows(directory):
        lines = (directory / "metrics.jsonl").read_text().splitlines()
        return [{k: v for k, v in json.loads(line).items() if k not in ("time/sps", "time/gradient_steps_per_s", "time/elapsed_s")} for line in lines]

    assert rows(tmp_path / "run") == rows(tmp_path / "ref")
    assert len(rows(tmp_path / "ref")) == 6


def test_load_then_learn_continues_like_resume(tmp_path):
    config = SACConfig(**SMALL)
    reference = SAC(config, _env()).learn(160)
    first = SAC(config, _env()).learn(80, checkpoint_dir=tmp_path)
    continued = SAC.load(tmp_path, env=_env()).learn(160)
    assert_tree_equal(_full_state(continued), _full_state(reference))
    assert 80 <= first.num_episodes < 88


def test_sigkill_at_an_arbitrary_moment_resumes_from_the_last_checkpoint(tmp_path):
    """A child process trains with checkpoints every 40 episodes and is SIGKILLed mid-run; the
    newest checkpoint on disk loads, and training from it matches an uninterrupted run."""
    config = {**SMALL, "checkpoint_every_episodes": 40, "keep_checkpoints": 3}
    script = (
        "import sys; from algorithms import SAC, SACConfig, TargetMatchVectorEnv\n"
        f"SAC(SACConfig(**{config!r}), TargetMatchVectorEnv(8, 1)).learn(10**7, checkpoint_dir=sys.argv[1])\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    child = subprocess.Popen([sys.executable, "-c", script, str(tmp_path)], env=env, cwd=REPO)
    try:
        deadline = time.monotonic() + 120
        while len(ckpt.list_checkpoints(tmp_path)) < 3 and time.monotonic() < deadline and child.poll() is None:
            time.sleep(0.01)
        time.sleep(np.random.default_rng().uniform(0.0, 0.2))
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.wait()
    assert child.returncode == -signal.SIGKILL
    latest = ckpt.latest_checkpoint(tmp_path)
    assert latest is not None
    resumed = SAC.load(latest, env=_env())
    total = resumed.num_episodes + 80
    resumed.learn(total)
    reference = SAC(SACConfig(**config), _env()).learn(total)
    assert_tree_equal(_full_state(resumed), _full_state(reference))


def test_resume_rejects_a_different_config(tmp_path):
    SAC(SACConfig(**SMALL), _env()).learn(80, checkpoint_dir=tmp_path)
    with pytest.raises(ValueError, match=r"config differs in \['actor_lr'\]"):
        SAC(SACConfig(**SMALL, actor_lr=3e-4), _env()).learn(160, checkpoint_dir=tmp_path, resume=True)
    with pytest.raises(ValueError, match="holds a 'sac' learner"):
        TD3(TD3Config(**SMALL), _env()).learn(160, checkpoint_dir=tmp_path, resume=True)


def test_fresh_run_refuses_a_folder_with_a_longer_runs_checkpoints(tmp_path):
    first = SAC(SACConfig(**SMALL), _env()).learn(80, checkpoint_dir=tmp_path)
    before = ckpt.list_checkpoints(tmp_path)
    with pytest.raises(ValueError, match=rf"another run's checkpoints \(up to episode {first.num_episodes}\).*resume=True"):
        SAC(SACConfig(**SMALL), _env()).learn(40, checkpoint_dir=tmp_path)
    assert ckpt.list_checkpoints(tmp_path) == before
    first.learn(160, checkpoint_dir=tmp_path)  # the same learner continuing in process is fine
    assert _episodes(ckpt.latest_checkpoint(tmp_path)) == first.num_episodes >= 160
    assert algorithms.load_learner(tmp_path).num_episodes == first.num_episodes


def test_resume_needs_a_checkpoint_dir():
    with pytest.raises(ValueError, match="resume=True needs a checkpoint_dir"):
        SAC(SACConfig(**SMALL), _env()).learn(40, resume=True)


def test_resume_without_checkpoint_starts_fresh(tmp_path):
    a = SAC(SACConfig(**SMALL), _env()).learn(80, checkpoint_dir=tmp_path / "empty", resume=True)
    b = SAC(SACConfig(**SMALL), _env()).learn(80)
    assert torch.equal(a.actor.flat.data, b.actor.flat.data)


class NaNRewardsAfter:
    """Rewards become NaN after ``steps`` vector steps."""

    def __init__(self, env, steps):
        self._env, self._left = env, steps

    def __getattr__(self, name):
        return getattr(self._env, name)

    def step(self, actions):
        obs, rewards, terminated, truncated, infos = self._env.step(actions)
        self._left -= 1
        if self._left < 0:
            rewards = np.full_like(rewards, np.nan)
        return obs, rewards, terminated, truncated, infos


def test_nan_loss_stops_training_and_leaves_the_last_checkpoint_intact(tmp_path):
    learner = SAC(SACConfig(**SMALL), NaNRewardsAfter(TargetMatchVectorEnv(8, 1), steps=60))  # ~96 episodes
    with pytest.raises(NonFiniteLossError) as info:
        learner.learn(400, checkpoint_dir=tmp_path)
    err = info.value
    assert err.loss_name == "critic_loss" and err.step > 0
    assert f"critic_loss is nan at gradient step {err.step}" in str(err)
    saved = ckpt.list_checkpoints(tmp_path)
    assert len(saved) == 1 and 80 <= _episodes(saved[0]) < 88
    state = ckpt.load(saved[0])
    assert all(torch.isfinite(t).all() for t in state["networks"].values())
    assert state["counters"]["num_gradient_steps"] < err.step
    SAC.load(saved[0]).predict(np.zeros(2, np.float32))


def test_non_finite_parameters_with_finite_losses_stop_training():
    """An inf gradient on a round's last step makes the actor NaN while every loss was finite."""
    learner = SAC(SACConfig(**SMALL), _env()).learn(40)
    learner.actor.flat.params[0].register_hook(lambda grad: torch.full_like(grad, float("inf")))
    with pytest.raises(NonFiniteLossError, match="a parameter of actor is nan") as info:
        learner.train(1, 32)
    assert (info.value.network, info.value.loss_name, info.value.step) == ("actor", None, learner.num_gradient_steps)


def test_refuses_to_checkpoint_non_finite_parameters_and_keeps_the_old_file(tmp_path):
    learner = SAC(SACConfig(**SMALL), _env()).learn(40)
    path = learner.save(tmp_path / "model.pt")
    before = path.read_bytes()
    with torch.no_grad():
        learner.critic.flat.data[0] = float("nan")
    with pytest.raises(RuntimeError, match="non-finite parameters of critic"):
        learner.save(path)
    assert path.read_bytes() == before


def test_atomic_save_never_leaves_a_torn_file(tmp_path, monkeypatch):
    path = ckpt.atomic_save({"x": torch.arange(3)}, tmp_path / "c.pt")
    real_save = torch.save

    def crash(obj, f):
        real_save(obj, f)
        f.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", crash)
    with pytest.raises(OSError, match="disk full"):
        ckpt.atomic_save({"x": torch.arange(5)}, path)
    monkeypatch.setattr(torch, "save", real_save)
    assert torch.equal(ckpt.load(path)["x"], torch.arange(3))
    assert [p.name for p in tmp_path.iterdir()] == ["c.pt"]


def test_checkpoints_are_pruned_and_can_skip_the_replay_buffer(tmp_path):
    SAC(SACConfig(**{**SMALL, "checkpoint_every_episodes": 40, "keep_checkpoints": 2}), _env()).learn(200, checkpoint_dir=tmp_path / "a")
    kept = [_episodes(p) for p in ckpt.list_checkpoints(tmp_path / "a")]
    assert len(kept) == 2 and 160 <= kept[0] < 168 and 200 <= kept[1] < 208
    light = SAC(SACConfig(**{**SMALL, "checkpoint_replay_buffer": False}), _env()).learn(80, checkpoint_dir=tmp_path / "b")
    path = ckpt.latest_checkpoint(tmp_path / "b")
    assert ckpt.load(path)["replay_buffer"] is None
    restored = SAC.load(path, env=_env())
    assert len(restored.replay_buffer) == 0 and np.array_equal(restored.predict(np.zeros(2)), light.predict(np.zeros(2)))
    restored.learn(120)
    assert restored.num_episodes >= 120


@pytest.mark.parametrize("base", ["", "predefined", "assignment"], ids=["plain", "residual", "residual-assignment"])
def test_resume_on_the_tracking_env(tmp_path, base):
    """rostrack_mpe's vector env (and its residual-action wrapper, with a stateless base and with
    the assignment's per-episode state) has get_state/set_state: a resumed run continues bit for
    bit."""
    tracking_v0 = pytest.importorskip("rostrack_mpe.tracking_v0")
    from rostrack_mpe.residual import ResidualVectorEnv

    team = {"num_trackers": 2, "num_targets": 2, "estimator": "ekf"} if base == "assignment" else {}
    env_kwargs = {"max_cycles": 10, **team, **({"residual_base": base} if base else {})}
    config = SACConfig(**{**SMALL, "env_id": "tracking", "env_kwargs": env_kwargs})
    assert isinstance(SAC(config).env, ResidualVectorEnv) is bool(base)  # built from the config

    def env():
        plain = tracking_v0.vector_env(num_envs=8, max_cycles=10, **team)
        return ResidualVectorEnv(plain, base) if base else plain

    def kill(learner, row):
        if row["episodes"] >= 120:
            raise Interrupt

    reference = SAC(config, env()).learn(240)
    with pytest.raises(Interrupt):
        SAC(config, env()).learn(240, kill, checkpoint_dir=tmp_path)
    resumed = SAC(config, env()).learn(240, checkpoint_dir=tmp_path, resume=True)
    assert_tree_equal(_full_state(resumed), _full_state(reference))
    assert np.isfinite(resumed.stats.error_window.mean())
