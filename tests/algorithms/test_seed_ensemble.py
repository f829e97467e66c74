"""Seeds as an ensemble axis (algorithms.seeds): each member trains as it would alone, independently
of the other members, and its run folder, checkpoints and resume behave as a lone run's."""

import json
import math

import numpy as np
import pytest
import torch

from algorithms import DDPG, SAC, TD3, DDPGConfig, NonFiniteLossError, SACConfig, TD3Config
from algorithms.seeds import SeedEnsemble, seed_positions
from algorithms.networks import QEnsemble

from checkpoint_helpers import assert_tree_equal

# a short tracking env (40-step episodes), random start of 8 episodes, a round every 4 episodes
SMALL = {
    "env_id": "tracking",
    "env_kwargs": {"max_cycles": 40},
    "num_envs": 4,
    "buffer_size": 5000,
    "batch_size": 32,
    "random_episodes": 8,
    "update_every_episodes": 4,
    "updates_per_round": 5,
    "log_every_episodes": 8,
}
EPISODES = 40
# DDPG's and TD3's actors (and DDPG's critic) are one-member networks with a 1-wide output layer,
# which a lone learner computes with MKL's matrix-vector product and the ensemble with a batched
# matrix product: the last bits differ. Measured after 5 rounds: at most ~1.3e-7 of the largest
# parameter; the bound leaves room for BLAS builds.
RELATIVE_TOLERANCE = 1e-5

LEARNERS = {
    "sac(c)": (SAC, SACConfig, {}),
    "sac(a), clipped": (SAC, SACConfig, {"autotune_alpha": True, "alpha": 0.05, "max_grad_norm": 0.5}),
    "sac(c), deepsets": (SAC, SACConfig, {"network": "deepsets"}),
    "td3": (TD3, TD3Config, {}),
    "ddpg, public code": (DDPG, DDPGConfig.public_code, {}),
}


def make(name: str, seed: int, **changes):
    cls, config, extra = LEARNERS[name]
    return cls(config(**{**SMALL, **extra, **changes, "seed": seed}))


def parameters(learner) -> dict[str, torch.Tensor]:
    return {name: data.clone() for name, data in learner._parameters().items()}


def assert_close(a: dict, b: dict, rtol: float) -> None:
    for name in a:
        scale = float(b[name].abs().max())
        assert float((a[name] - b[name]).abs().max()) <= rtol * scale, name


@pytest.mark.parametrize("name", list(LEARNERS))
def test_a_member_trains_as_it_would_alone(name):
    """Seed 5 in an ensemble with seeds 3 and 9 ends with the parameters, optimiser moments,
    counters and episode statistics of seed 5 trained alone: bit for bit for SAC (with and without
    clipping and the automatic temperature, MLP and DeepSets), within RELATIVE_TOLERANCE for DDPG
    and TD3."""
    members = [make(name, seed) for seed in (3, 5, 9)]
    assert SeedEnsemble(members).learn(EPISODES) == [None, None, None]
    alone = make(name, 5).learn(EPISODES)
    member = members[1]
    assert member.num_gradient_steps == alone.num_gradient_steps > 0
    assert member.num_episodes == alone.num_episodes
    if name.startswith("sac"):
        assert_tree_equal(parameters(member), parameters(alone))
        assert_tree_equal(member._optimizers()["critic"].state_dict(), alone._optimizers()["critic"].state_dict())
        assert_tree_equal(member.stats.state_dict(), alone.stats.state_dict())
    else:
        assert_close(parameters(member), parameters(alone), RELATIVE_TOLERANCE)


@pytest.mark.parametrize("name", ["sac(a), clipped", "ddpg, public code"])
def test_members_are_independent(name):
    """Seed 1's numbers do not depend on who else is in the ensemble: with seed 2 or with seed 7
    (other envs, other data, other gradients and norms) they are the same bits."""
    with_2 = [make(name, 1), make(name, 2)]
    with_7 = [make(name, 1), make(name, 7)]
    SeedEnsemble(with_2).learn(EPISODES)
    SeedEnsemble(with_7).learn(EPISODES)
    assert_tree_equal(parameters(with_2[0]), parameters(with_7[0]))
    assert not torch.equal(with_2[1].actor.flat.data, with_7[1].actor.flat.data)


def test_members_step_one_env_batch_and_get_their_own_env_back():
    """The members' tracking envs are row ranges of one batch while they train, and plain envs
    holding their rows' state afterwards: a member then goes on as the lone learner does."""
    members = [make("sac(c)", seed) for seed in (3, 5)]
    kinds = set()
    SeedEnsemble(members).learn(EPISODES, [{"callback": lambda learner, row: kinds.add(type(learner.env).__name__)}] * 2)
    assert kinds == {"TrackingVectorEnvRows"}
    alone = make("sac(c)", 5).learn(EPISODES)
    member = members[1]
    assert type(member.env) is type(alone.env)
    assert_tree_equal(member.env.get_state(), alone.env.get_state())
    member.learn(EPISODES + 8)
    alone.learn(EPISODES + 8)
    assert_tree_equal(parameters(member), parameters(alone))


def test_envs_that_cannot_share_a_batch_step_on_their_own():
    members = [make("sac(c)", seed, env_id="target-match", env_kwargs={"episode_length": 40}) for seed in (3, 5)]
    assert SeedEnsemble(members).learn(EPISODES) == [None, None]
    alone = make("sac(c)", 5, env_id="target-match", env_kwargs={"episode_length": 40}).learn(EPISODES)
    assert_tree_equal(parameters(members[1]), parameters(alone))


def test_a_member_that_turns_non_finite_stops_alone():
    members = [make("sac(c)", seed) for seed in (1, 2, 3)]
    alone = make("sac(c)", 3).learn(EPISODES)
    with torch.no_grad():
        members[1].critic.flat.data[0] = math.nan
    errors = SeedEnsemble(members).learn(EPISODES)
    assert errors[0] is None and errors[2] is None
    assert isinstance(errors[1], NonFiniteLossError)
    assert members[0].num_episodes >= EPISODES and members[2].num_episodes >= EPISODES
    assert_tree_equal(parameters(members[2]), parameters(alone))


def test_kill_and_resume_of_an_ensemble(tmp_path):
    """Members checkpoint into their own folders; new learners (as in a new process) resuming from
    the checkpoints at episode 24, the newest on disk as after a kill, end as the uninterrupted
    ensemble did, logs included."""
    seeds = (4, 6)
    whole = [make("sac(a), clipped", s, checkpoint_every_episodes=24) for s in seeds]
    SeedEnsemble(whole).learn(EPISODES, [{"checkpoint_dir": tmp_path / f"whole{s}", "log_dir": tmp_path / f"whole{s}"} for s in seeds])
    first = [make("sac(a), clipped", s, checkpoint_every_episodes=24) for s in seeds]
    runs = [{"checkpoint_dir": tmp_path / f"cut{s}", "log_dir": tmp_path / f"cut{s}"} for s in seeds]
    SeedEnsemble(first).learn(24, runs)
    for s in seeds:  # as after a kill: the scheduled checkpoint at episode 24 is the newest
        assert len(list((tmp_path / f"cut{s}").glob("checkpoint_*.pt"))) == 1
    resumed = [make("sac(a), clipped", s, checkpoint_every_episodes=24) for s in seeds]
    assert SeedEnsemble(resumed).learn(EPISODES, [{**run, "resume": True} for run in runs]) == [None, None]
    for a, b, s in zip(whole, resumed, seeds):
        assert_tree_equal(parameters(a), parameters(b))
        assert b.num_episodes == a.num_episodes
        assert logged(tmp_path / f"whole{s}") == logged(tmp_path / f"cut{s}")


def test_a_members_checkpoint_resumes_alone(tmp_path):
    """A checkpoint a member wrote while its env was rows of the ensemble's batch resumes in a lone
    learner, which ends as the lone learner trained without a break."""
    members = [make("sac(c)", s, checkpoint_every_episodes=24) for s in (4, 6)]
    SeedEnsemble(members).learn(24, [{"checkpoint_dir": tmp_path / f"s{s}"} for s in (4, 6)])
    resumed = make("sac(c)", 6, checkpoint_every_episodes=24).learn(EPISODES, checkpoint_dir=tmp_path / "s6", resume=True)
    whole = make("sac(c)", 6, checkpoint_every_episodes=24).learn(EPISODES)
    assert resumed.num_episodes == whole.num_episodes
    assert_tree_equal(parameters(resumed), parameters(whole))
    assert_tree_equal(resumed.env.get_state(), whole.env.get_state())


def logged(folder) -> list[dict]:
    """metrics.jsonl's rows without the wall-time columns."""
    rows = [json.loads(line) for line in (folder / "metrics.jsonl").read_text().splitlines()]
    return [{k: v for k, v in row.items() if not k.startswith("time/") or k in ("time/episodes", "time/env_steps")} for row in rows]


def test_seed_positions_follow_a_seeds_own_layout():
    """The engine's twin critic of 3 seeds holds seed s's lone critic at seed_positions[s]."""
    generator = torch.Generator().manual_seed(0)
    lone = [QEnsemble(2, 1, 5, (4, 3), generator) for _ in range(3)]
    stacked = QEnsemble(2, 3, 5, (4, 3), generator)
    where = seed_positions(stacked.flat, 2, 3)
    stacked.flat.data.index_copy_(0, where.view(-1), torch.stack([net.flat.data for net in lone]).view(-1))
    x = torch.randn(3, 7, 5, generator=generator)
    q = stacked(x)  # [2, 3, 7]
    for s, net in enumerate(lone):
        assert torch.equal(q[:, s], net(x[s : s + 1])[:, 0])


def test_bad_ensembles_are_refused():
    with pytest.raises(ValueError, match="members=\\[\\]"):
        SeedEnsemble([])
    with pytest.raises(ValueError, match="more than its seed"):
        SeedEnsemble([make("sac(c)", 1), make("sac(c)", 2, critic_lr=3e-4)])
    with pytest.raises(ValueError, match="is a TD3"):
        SeedEnsemble([make("sac(c)", 1), make("td3", 2)])
    with pytest.raises(ValueError, match="multi_agent='centralised'"):
        SeedEnsemble([make("sac(c)", s, multi_agent="centralised") for s in (1, 2)])
    with pytest.raises(ValueError, match="runs has 1 entries"):
        SeedEnsemble([make("sac(c)", 1), make("sac(c)", 2)]).learn(8, [{}])
    with pytest.raises(ValueError, match="num_seeds"):
        SAC(SACConfig(**SMALL), num_seeds=2)


def test_sweep_runs_are_normal_run_folders(tmp_path):
    """`training.train_seed_ensemble` (what `rostrack sweep` runs per grid point) writes run folders
    that `ship`'s check accepts and whose final.pt loads with its env; a second call with resume
    finds them finished."""
    from experiments import learners, training
    from experiments.config import load_config

    sets = [
        "run.episodes=16", "algo.log_every_episodes=8", "algo.checkpoint_every_episodes=8", "algo.random_episodes=8",
        "algo.buffer_size=5000", "algo.batch_size=32", "algo.updates_per_round=2", "eval.episodes=4",
        "eval.bootstrap_reps=50", "env.max_cycles=40", f"run.out_dir={tmp_path}",
    ]  # fmt: skip
    cfgs = [load_config("quick", sets + [f"algo.seed={s}", f"run.name=quick-s{s}"]) for s in (1, 2)]
    results = training.train_seed_ensemble(cfgs)
    assert [r["ok"] for r in results] == [True, True], results
    for cfg in cfgs:
        run_dir = tmp_path / cfg.run.name
        provenance = training.check_finished_run(run_dir)
        assert provenance["seed"] == cfg.seed and provenance["episodes"] >= 16
        learner = learners.load_learner(run_dir / "checkpoints" / "final.pt", cfg)
        assert learner.predict(np.zeros(learner.spec.obs_dim, np.float32)).shape == (1,)
        assert (run_dir / "metrics.jsonl").read_text().count("\n") >= 2
    again = training.train_seed_ensemble(cfgs, resume=True)
    assert [r["ok"] for r in again] == [True, True], again


@pytest.mark.slow
def test_rostrack_sweep_trains_the_seeds_as_one_ensemble_and_resumes(tmp_path):
    """The CLI's default backend: two grid points of two seeds each, one process per grid point;
    `--resume` afterwards finds every run finished and rewrites the table."""
    import subprocess
    import sys

    tiny = [
        "--set", "run.episodes=16", "--set", "algo.log_every_episodes=8", "--set", "algo.checkpoint_every_episodes=8",
        "--set", "algo.random_episodes=8", "--set", "algo.buffer_size=5000", "--set", "algo.batch_size=32",
        "--set", "algo.updates_per_round=2", "--set", "eval.episodes=4", "--set", "eval.bootstrap_reps=50",
        "--set", "env.max_cycles=40",
    ]  # fmt: skip
    command = [sys.executable, "-m", "experiments.cli", "sweep", "quick", "--seeds", "1..2", "--grid", "algo.alpha=0.05,0.1", *tiny]
    for extra in ([], ["--resume"]):
        proc = subprocess.run(command + extra, cwd=tmp_path, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        assert "with its 2 seeds" in proc.stderr + proc.stdout
    for name in ("quick-alpha0.05-s1", "quick-alpha0.05-s2", "quick-alpha0.1-s1", "quick-alpha0.1-s2"):
        assert (tmp_path / "runs" / name / "checkpoints" / "final.pt").is_file()
    assert "4 runs, backend ensemble" in (tmp_path / "runs" / "quick-sweep" / "sweep.md").read_text()


def test_bench_seeds_reports_both_timings():
    from experiments import seed_bench
    from experiments.config import load_config

    cfg = load_config("quick", ["algo.num_envs=2", "env.max_cycles=20", "algo.random_episodes=2", "algo.updates_per_round=2", "algo.batch_size=16"])
    table, numbers = seed_bench.run(cfg, 3, 4, repeats=1, workers=2, process_backend=True)
    assert "seed 0 alone" in table and "seeds 0-2, one ensemble" in table
    assert "seeds 0-2, 2 ensembles in 2 processes" in table and "one at a time in 2 processes" in table
    assert numbers["gradient_steps_per_seed"] == [numbers["gradient_steps_one"]] * 3
    assert numbers["gradient_steps_workers"] == [numbers["gradient_steps_one"]] * 3
    assert numbers["gradient_steps_process_backend"] == [numbers["gradient_steps_one"]] * 3
    assert numbers["ratio"] > 0 and numbers["workers_ratio"] > 0 and numbers["process_backend_ratio"] > 0
    with pytest.raises(ValueError, match="num_seeds=1"):
        seed_bench.run(cfg, 1, 4)
    with pytest.raises(ValueError, match="workers=0"):
        seed_bench.run(cfg, 2, 4, workers=0)
    with pytest.raises(ValueError, match="process_backend"):
        seed_bench.run(cfg, 2, 4, process_backend=True)


def test_sweep_deals_seeds_out_to_the_workers():
    from experiments.sweep import ensembles, plan

    eight = plan("quick", range(1, 9), [], [])
    assert ensembles(eight, 1) == [list(range(8))]
    assert ensembles(eight, 2) == [[0, 2, 4, 6], [1, 3, 5, 7]]
    grid = plan("quick", [1, 2], ["algo.alpha=0.05,0.1"], [])
    assert ensembles(grid, 2) == [[0, 1], [2, 3]]
    assert ensembles(plan("quick", [1], [], []), 4) == [[0]]


def test_sweep_workers_share_the_cores(monkeypatch):
    import numba

    from experiments import sweep

    monkeypatch.setattr(sweep.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    assert [sweep.threads_per_worker(w) for w in (1, 2, 3, 4, 8)] == [4, 2, 1, 1, 1]
    before = numba.get_num_threads()
    try:
        sweep.limit_kernel_threads(1)
        assert numba.get_num_threads() == 1
        sweep.limit_kernel_threads(10**6)  # never more than numba's pool
        assert numba.get_num_threads() == numba.config.NUMBA_NUM_THREADS
    finally:
        numba.set_num_threads(before)


def test_neighbouring_seeds_play_different_episodes():
    # The vector env seeds row i with seed + i; the learner must not pass its seed straight through,
    # or seeds 1 and 2 would share three of their four rows' episodes.
    first, second = make("sac(c)", 1), make("sac(c)", 2)
    first._reset_env()
    second._reset_env()
    rows = {row.tobytes() for row in first._obs.reshape(len(first._obs), -1)}
    assert not rows & {row.tobytes() for row in second._obs.reshape(len(second._obs), -1)}
