"""Whole-episode determinism (PettingZoo's own seed test checks a single step).

Same seed and actions => the same episode, rendered frames included; reset(seed) forgets the
previous episode; the global RNGs are never touched; the vector env and B parallel envs agree;
a vector-env snapshot replays exactly.
"""

import copy
import hashlib
import random

import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence

from rostrack_mpe import tracking_v0

CONFIGS = {
    "1x1": {},
    "3trackers_2targets": {"num_trackers": 3, "num_targets": 2},
    "levy_dropouts_max_range": {
        "target_motion": "levy",
        "max_target_speed_mps": 0.3,
        "num_targets": 2,
        "range_dropout": 0.2,
        "max_range_km": 0.9,
    },
    "yaw_noise_current_depths": {"yaw_noise_std_rad": 0.05, "max_current_mps": 0.3, "max_depth_m": 300.0},
    "reference": {"reward_form": "reference", "observation_layout": "reference", "max_range_km": 0.9},
    "ekf_medium": {"estimator": "ekf", "target_preset": "medium"},
    "pf_2x2_hard_dropouts": {
        "estimator": "pf", "pf_particles": 64, "num_trackers": 2, "num_targets": 2, "target_preset": "hard",
        "range_dropout": 0.2,
    },  # fmt: skip
}
MAX_STEPS = 200
RENDER_SIZE = 128  # small frames keep the suite fast; drawing is the same code at any size


def _actions(rng: np.random.Generator, agents) -> dict:
    """Mostly left turns of random rate: trackers loiter near their start, so many episodes run to
    truncation, while some drift off (current, targets walking away) and terminate."""
    return {a: np.clip(rng.normal(0.6, 0.6, (1,)), -1.0, 1.0).astype(np.float32) for a in agents}


def _frame_hash(frame: np.ndarray) -> str:
    assert frame.dtype == np.uint8 and frame.ndim == 3
    return hashlib.sha256(frame.tobytes()).hexdigest()


def run_episode(env, seed: int | None, action_seed: int, max_steps: int = MAX_STEPS) -> dict:
    """One episode with actions from ``default_rng(action_seed)``: everything returned, frames hashed.

    Every returned object is also deep-copied when received; at the end the originals must still
    equal the copies, so the env never hands out buffers it later overwrites.
    """
    rng = np.random.default_rng(action_seed)
    obs, infos = env.reset(seed=seed)
    episode = {"obs": [obs], "infos": [infos], "rewards": [], "terms": [], "truncs": [], "actions": []}
    received = [copy.deepcopy((obs, infos))]
    frames = [_frame_hash(env.render())]
    for _ in range(max_steps):
        actions = _actions(rng, env.agents)
        out = env.step(actions)
        received.append(copy.deepcopy(out))
        obs, rewards, terms, truncs, infos = out
        for key, value in zip(("obs", "rewards", "terms", "truncs", "infos", "actions"), (*out, actions)):
            episode[key].append(value)
        frames.append(_frame_hash(env.render()))
        if not env.agents:
            break
    # obs and infos hold the reset's at index 0, so step t's are at t + 1.
    originals = [(episode["obs"][0], episode["infos"][0])] + [
        (
            episode["obs"][t + 1],
            episode["rewards"][t],
            episode["terms"][t],
            episode["truncs"][t],
            episode["infos"][t + 1],
        )
        for t in range(len(episode["rewards"]))
    ]
    assert data_equivalence(originals, received, exact=True), "the env overwrote data it had returned"
    episode["frames"] = frames
    return episode


def assert_same_episode(a: dict, b: dict) -> None:
    assert len(a["rewards"]) == len(b["rewards"]), "episodes of different length"
    for key in ("obs", "rewards", "terms", "truncs", "infos", "frames"):
        for t, (x, y) in enumerate(zip(a[key], b[key], strict=True)):
            assert data_equivalence(x, y, exact=True), f"{key} differ at step {t}"


def _env(name: str, **kw):
    return tracking_v0.parallel_env(render_mode="rgb_array", render_size_px=RENDER_SIZE, **CONFIGS[name], **kw)


@pytest.mark.parametrize("name", CONFIGS)
def test_same_seed_same_episode_and_frames(name):
    first = run_episode(_env(name), seed=123, action_seed=9)
    second = run_episode(_env(name), seed=123, action_seed=9)
    assert_same_episode(first, second)
    assert len(set(first["frames"])) > 1


@pytest.mark.parametrize("name", CONFIGS)
def test_other_seed_other_episode(name):
    first = run_episode(_env(name), seed=123, action_seed=9, max_steps=5)
    other = run_episode(_env(name), seed=124, action_seed=9, max_steps=5)
    assert not data_equivalence(first["obs"][0], other["obs"][0], exact=True)
    assert first["frames"][0] != other["frames"][0]


@pytest.mark.parametrize("name", CONFIGS)
def test_reset_with_the_seed_again_reproduces_the_first_episode(name):
    env = _env(name)
    first = run_episode(env, seed=77, action_seed=1)
    run_episode(env, seed=78, action_seed=2)  # something else in between
    run_episode(env, seed=None, action_seed=3)  # and an unseeded episode
    again = run_episode(env, seed=77, action_seed=1)
    assert_same_episode(first, again)
    # A fresh env agrees with the reused one too.
    assert_same_episode(first, run_episode(_env(name), seed=77, action_seed=1))


def test_unseeded_reset_continues_the_seeded_stream():
    """reset() without a seed draws the next episode from the same generator: reproducible too."""
    runs = []
    for _ in range(2):
        env = _env("levy_dropouts_max_range")
        run_episode(env, seed=5, action_seed=0)
        runs.append(run_episode(env, seed=None, action_seed=1))
    assert_same_episode(*runs)


def _rng_states():
    return np.random.get_state(), random.getstate()


def _assert_rng_states_equal(before, after):
    (np_before, py_before), (np_after, py_after) = before, after
    assert np_before[0] == np_after[0]
    assert np.array_equal(np_before[1], np_after[1]), "numpy's global RNG was used"
    assert np_before[2:] == np_after[2:], "numpy's global RNG was used"
    assert py_before == py_after, "Python's random module was used"


@pytest.mark.parametrize("name", CONFIGS)
def test_global_rngs_untouched(name):
    np.random.seed(2024)
    random.seed(2024)
    before = _rng_states()
    env = _env(name)
    run_episode(env, seed=3, action_seed=4, max_steps=60)
    run_episode(env, seed=None, action_seed=5, max_steps=20)
    env.close()
    aec = tracking_v0.env(render_mode="rgb_array", render_size_px=RENDER_SIZE, **CONFIGS[name])
    aec.reset(seed=3)
    for agent in aec.agent_iter(10 * aec.num_agents):
        _, _, term, trunc, _ = aec.last()
        aec.step(None if term or trunc else np.full(1, 0.4, np.float32))
        aec.render()
    aec.close()
    venv = tracking_v0.vector_env(num_envs=3, **CONFIGS[name])
    venv.reset(seed=3)
    for _ in range(30):
        venv.step(np.full((3, venv.num_agents, 1), 0.4))
    venv.set_state(venv.get_state())
    venv.reset()
    _assert_rng_states_equal(before, _rng_states())


# --- the vector env against B parallel envs
VECTOR_SEEDS = [11, 12, 13, 14]


def _vector_actions(rng: np.random.Generator, b: int, n: int) -> np.ndarray:
    return rng.uniform(-1.0, 1.0, (b, n, 1)).astype(np.float32)


def _compare_row(venv_out, i, par_out, n):
    obs, rewards, terms, truncs, infos = venv_out
    p_obs, p_rewards, p_terms, p_truncs, p_infos = par_out
    done = bool(terms[i, 0] or truncs[i, 0])
    final_obs = infos["final_observation"][i] if done and "final_observation" in infos else obs[i]
    for k in range(n):
        agent = f"tracker_{k}"
        assert np.array_equal(final_obs[k], p_obs[agent])
        assert float(rewards[i, k]) == p_rewards[agent]
        assert bool(terms[i, k]) == p_terms[agent]
        assert bool(truncs[i, k]) == p_truncs[agent]
        assert np.array_equal(infos["range_km"][i, k], p_infos[agent]["range_km"])
    for key in ("error_m", "estimate", "target", "num_points", "has_estimate", "degenerate"):
        assert np.array_equal(infos[key][i], p_infos["tracker_0"][key]), key
    return done


@pytest.mark.parametrize("name", CONFIGS)
@pytest.mark.parametrize("autoreset", [True, False])
def test_vector_env_matches_parallel_envs(name, autoreset):
    """Row i of ``vector_env`` is ``parallel_env`` reset with seed i, until the row's episode ends."""
    b = len(VECTOR_SEEDS)
    venv = tracking_v0.vector_env(num_envs=b, autoreset=autoreset, **CONFIGS[name])
    n = venv.num_agents
    envs = [tracking_v0.parallel_env(**CONFIGS[name]) for _ in range(b)]
    obs, infos = venv.reset(seed=VECTOR_SEEDS)
    assert obs.shape == (b, n, venv.config.obs_dim) and obs.dtype == np.float32
    for i, (env, seed) in enumerate(zip(envs, VECTOR_SEEDS)):
        p_obs, p_infos = env.reset(seed=seed)
        for k in range(n):
            assert np.array_equal(obs[i, k], p_obs[f"tracker_{k}"])
        assert np.array_equal(infos["error_m"][i], p_infos["tracker_0"]["error_m"])
    rng = np.random.default_rng(0)
    live = set(range(b))
    lengths = [0] * b
    for _ in range(MAX_STEPS):
        actions = _vector_actions(rng, b, n)
        out = venv.step(actions)
        assert out[1].shape == (b, n) and out[4]["error_m"].shape == (b, venv.config.num_targets)
        for i in sorted(live):
            par = envs[i].step({f"tracker_{k}": actions[i, k] for k in range(n)})
            lengths[i] += 1
            if _compare_row(out, i, par, n):
                live.discard(i)
        if not live:
            break
    assert not live  # max_cycles ends every row by step MAX_STEPS
    assert all(0 < length <= MAX_STEPS for length in lengths)


def test_vector_autoreset_continues_like_unseeded_parallel_reset():
    """After an auto-reset a row's next episode is what ``reset()`` (no seed) gives a parallel env."""
    name = "3trackers_2targets"  # many short episodes (trackers can start beyond d_max)
    b, steps = 3, 120
    venv = tracking_v0.vector_env(num_envs=b, **CONFIGS[name])
    n = venv.num_agents
    envs = [tracking_v0.parallel_env(**CONFIGS[name]) for _ in range(b)]
    venv.reset(seed=[21, 22, 23])
    for env, seed in zip(envs, [21, 22, 23]):
        env.reset(seed=seed)
    rng = np.random.default_rng(1)
    episodes = [1] * b
    for _ in range(steps):
        actions = _vector_actions(rng, b, n)
        out = venv.step(actions)
        for i, env in enumerate(envs):
            par = env.step({f"tracker_{k}": actions[i, k] for k in range(n)})
            if _compare_row(out, i, par, n):
                p_obs, _ = env.reset()
                episodes[i] += 1
                for k in range(n):
                    assert np.array_equal(out[0][i, k], p_obs[f"tracker_{k}"]), "auto-reset obs differ"
    assert sum(episodes) > b  # some row did auto-reset


def _rollout(venv, actions):
    out = []
    for a in actions:
        obs, rewards, terms, truncs, infos = venv.step(a)
        out.append(copy.deepcopy((obs, rewards, terms, truncs, infos)))
    return out


@pytest.mark.parametrize(
    "name", ["1x1", "levy_dropouts_max_range", "yaw_noise_current_depths", "ekf_medium", "pf_2x2_hard_dropouts"]
)
def test_vector_snapshot_replays_exactly(name):
    """get_state/set_state: the continuation after a restore is the one after the snapshot.

    ``max_cycles=300`` makes the noise tape hold 256 steps, so the replay crosses a refill (new
    draws from the row generators) and the short episodes of these configs cross auto-resets.
    """
    b = 4
    cfg = {**CONFIGS[name], "max_cycles": 300}
    venv = tracking_v0.vector_env(num_envs=b, **cfg)
    n = venv.num_agents
    venv.reset(seed=100)
    rng = np.random.default_rng(2)

    def circling():  # near-full turns keep the trackers near their start: rows live past step 256
        return np.clip(0.9 + 0.1 * _vector_actions(rng, b, n), -1.0, 1.0)

    _rollout(venv, [circling() for _ in range(250)])
    snapshot = venv.get_state()
    saved = copy.deepcopy(snapshot)
    actions = [circling() for _ in range(40)]
    first = _rollout(venv, actions)
    steps_before = saved["world"]["step_count"]
    assert ((steps_before < 256) & (steps_before + 40 > 256)).any(), "the replay does not cross a tape refill"
    assert data_equivalence(snapshot, saved, exact=True), "stepping changed a snapshot"
    venv.set_state(snapshot)
    again = _rollout(venv, actions)
    assert data_equivalence(first, again, exact=True)
    # Restoring into a fresh vector env of the same config gives the same continuation.
    fresh = tracking_v0.vector_env(num_envs=b, **cfg)
    fresh.set_state(saved)
    assert data_equivalence(first, _rollout(fresh, actions), exact=True)
    # And a different continuation really is different (the test can fail).
    venv.set_state(saved)
    other = _rollout(venv, [-a for a in actions])
    assert not data_equivalence(first, other, exact=True)
