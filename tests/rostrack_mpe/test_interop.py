"""The env with the tools people use: pickling and copies, SuperSuit + SB3, Gymnasium wrappers,
Tianshou, one action contract on every face, and the spaces (issue 13, items 1-6).

The snippets of docs/interop.md run here as they stand (``test_doc_snippet``). Tests that need
SB3, SuperSuit or Tianshou skip without them (CI installs only the ``test`` extra); the pickling,
action and space tests need nothing beyond the package.
"""

import copy
import logging
import math
import pickle
import re
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest

import rostrack_mpe
from rostrack_mpe import tracking_v0
from rostrack_mpe.env import TrackingAECEnv, TrackingRawAECEnv, check_agent_action
from rostrack_mpe.gym_env import TrackingGymEnv
from rostrack_mpe.rendering import TrackingRenderer

DOC = Path(__file__).resolve().parents[2] / "docs" / "interop.md"
_SNIPPET = re.compile(r"<!-- snippet: (?P<name>[\w-]+); needs: (?P<needs>[\w, ]+) -->\s*```python\n(?P<code>.*?)```", re.S)


def _snippets() -> dict[str, tuple[list[str], str]]:
    found = {m["name"]: ([n.strip() for n in m["needs"].split(",")], m["code"]) for m in _SNIPPET.finditer(DOC.read_text())}
    assert found, f"no snippets found in {DOC}"
    return found


SNIPPETS = _snippets()


def test_the_doc_has_a_snippet_per_library():
    assert {"gymnasium-wrappers", "sb3-sac", "supersuit-ppo", "supersuit-seed", "tianshou-collect", "copies", "actions", "spaces"} <= set(SNIPPETS)
    # Every python block of the page is a tested snippet.
    assert DOC.read_text().count("```python") == len(SNIPPETS)


@pytest.mark.parametrize("name", SNIPPETS)
def test_doc_snippet(name, capsys):
    needs, code = SNIPPETS[name]
    for module in needs:
        pytest.importorskip(module)
    exec(compile(code, f"docs/interop.md:{name}", "exec"), {"__name__": f"snippet_{name.replace('-', '_')}"})
    if name == "gymnasium-wrappers":
        assert capsys.readouterr().out.split() == ["50", "True", "50.0"]
    if name == "actions":
        assert "action of tracker_1 contains NaN or inf" in capsys.readouterr().out


# --------------------------------------------------------------------------- 1. copies play their own episodes
FACES = {
    "parallel": lambda **kw: tracking_v0.parallel_env(**kw),
    "aec": lambda **kw: tracking_v0.env(**kw),
    "raw_aec": lambda **kw: tracking_v0.raw_env(**kw),
    "gym": lambda **kw: TrackingGymEnv(**kw),
    "gym_make": lambda **kw: gymnasium.make(rostrack_mpe.GYM_ENV_ID, **kw),
}


def _first_obs(env) -> np.ndarray:
    """The first observation of tracker_0 after a reset without a seed, on any face."""
    out = env.reset()
    if isinstance(env, (TrackingAECEnv, TrackingRawAECEnv)):
        return env.observe("tracker_0")
    obs = out[0]
    return obs["tracker_0"] if isinstance(obs, dict) else obs


def _copies(env):
    """Deep copy, pickle, and (for our own classes, not Gymnasium's wrappers) a shallow copy."""
    out = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    if type(env).__module__.startswith("rostrack_mpe"):
        out.append(copy.copy(env))
    return out


@pytest.mark.parametrize("face", FACES)
@pytest.mark.parametrize("render_mode", [None, "rgb_array"])
def test_copies_of_an_unseeded_env_are_rebuilt_with_fresh_randomness(face, render_mode):
    env = FACES[face](render_mode=render_mode, depth_m=40.0)
    env.reset()  # after a reset, so a rendering env holds its pygame renderer
    if render_mode:
        env.render()
    copies = _copies(env)
    for c in copies:
        assert type(c) is type(env)
        assert c.unwrapped.config == env.unwrapped.config
    firsts = [_first_obs(c) for c in [env, *copies]]
    assert len({f.tobytes() for f in firsts}) == len(firsts)
    if render_mode:
        for c in copies:
            frame = c.render()
            assert frame.shape == (512, 512, 3) and frame.dtype == np.uint8


@pytest.mark.parametrize("face", FACES)
def test_a_seeded_env_hands_its_generator_to_its_copies(face):
    env = FACES[face]()
    env.reset(seed=11)
    copies = _copies(env)
    firsts = [_first_obs(c) for c in copies]
    reference = _first_obs(env)  # the original's next episode
    for f in firsts:
        np.testing.assert_array_equal(f, reference)


def test_a_copy_is_a_new_env_that_must_be_reset():
    env = tracking_v0.parallel_env()
    env.reset(seed=0)
    env.step({"tracker_0": 0.5})
    twin = copy.deepcopy(env)
    assert twin.agents == []
    with pytest.raises(RuntimeError, match="call reset"):
        twin.step({"tracker_0": 0.5})
    aec = copy.deepcopy(tracking_v0.env())
    with pytest.raises(Exception, match="reset"):
        aec.step(0.5)


def test_a_copy_steps_like_the_original_from_the_same_seed():
    env = tracking_v0.parallel_env(num_trackers=2, render_mode="rgb_array")
    twin = pickle.loads(pickle.dumps(env))
    a, _ = env.reset(seed=3)
    b, _ = twin.reset(seed=3)
    for _ in range(20):
        actions = {"tracker_0": 0.4, "tracker_1": -0.7}
        a, b = env.step(actions)[0], twin.step(actions)[0]
        for agent in a:
            np.testing.assert_array_equal(a[agent], b[agent])
    np.testing.assert_array_equal(env.render(), twin.render())


def test_the_gym_face_keeps_its_spec_through_a_pickle():
    env = gymnasium.make(rostrack_mpe.GYM_ENV_ID, max_cycles=50)
    twin = pickle.loads(pickle.dumps(env))
    assert twin.spec.max_episode_steps == 50 and twin.unwrapped.spec.kwargs == {"max_cycles": 50}


def test_vector_env_copies():
    venv = tracking_v0.vector_env(3, num_trackers=2)
    venv.reset()
    twin = copy.deepcopy(venv)
    assert not np.array_equal(venv.reset()[0], twin.reset()[0])
    venv.reset(seed=[4, None, 6])
    twin = pickle.loads(pickle.dumps(venv))
    assert twin.autoreset and twin.num_envs == 3 and twin.config == venv.config
    a, b = venv.reset()[0], twin.reset()[0]
    np.testing.assert_array_equal(a[[0, 2]], b[[0, 2]])  # seeded rows continue their streams
    assert not np.array_equal(a[1], b[1])  # the unseeded row draws fresh entropy


def test_renderer_pickles_without_its_pygame_objects():
    env = tracking_v0.parallel_env(render_mode="rgb_array", render_size_px=128)
    env.reset(seed=2)
    for _ in range(5):
        env.step({"tracker_0": 0.6})
    renderer = env._renderer
    twin = pickle.loads(pickle.dumps(renderer))
    assert isinstance(twin, TrackingRenderer) and twin.trail_length == renderer.trail_length == 6
    np.testing.assert_array_equal(twin.render(), renderer.render())


def test_human_mode_pickles_after_a_reset(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("SDL_AUDIODRIVER", "dummy")
    import pygame

    env = tracking_v0.parallel_env(render_mode="human", render_size_px=128)
    try:
        env.reset(seed=1)  # opens the window
        assert pygame.display.get_init()
        for twin in (copy.deepcopy(env), pickle.loads(pickle.dumps(env))):
            assert twin._renderer is None  # rebuilt lazily
            twin.reset(seed=1)
            twin.step({"tracker_0": 0.5})
            twin.close()
    finally:
        env.close()
        pygame.display.quit()


def test_supersuit_concat_copies_play_different_episodes_under_sb3_ppo():
    ss = pytest.importorskip("supersuit")
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.callbacks import BaseCallback

    copies, trackers, n_steps = 3, 2, 16
    env = tracking_v0.parallel_env(num_trackers=trackers, max_cycles=50)
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = ss.concat_vec_envs_v1(venv, copies, num_cpus=0, base_class="stable_baselines3")
    assert venv.num_envs == copies * trackers

    class Keep(BaseCallback):
        def _on_step(self) -> bool:
            return True

        def _on_rollout_end(self) -> None:
            self.observations = self.model.rollout_buffer.observations.copy()  # [steps, envs, obs]

    keep = Keep()
    model = sb3.PPO("MlpPolicy", venv, n_steps=n_steps, batch_size=32, n_epochs=1, device="cpu")
    model.learn(total_timesteps=copies * trackers * n_steps, callback=keep)
    obs = keep.observations.reshape(n_steps, copies, trackers, -1)
    for i in range(copies):
        for j in range(i + 1, copies):
            assert not np.array_equal(obs[:, i], obs[:, j]), f"copies {i} and {j} played the same episode"
    # Range noise differs too (the last obs entry of the paper layout, 1 target, is the range).
    assert len({obs[0, i, 0, -1].item() for i in range(copies)}) == copies


# --------------------------------------------------------------------------- 3. episode length
@pytest.mark.parametrize("max_cycles", [None, 50, 300])
def test_make_reports_the_envs_own_episode_length_with_one_truncation(max_cycles):
    kwargs = {} if max_cycles is None else {"max_cycles": max_cycles}
    length = max_cycles or 200
    env = gymnasium.make(rostrack_mpe.GYM_ENV_ID, max_distance_km=1000.0, min_distance_km=0.0, **kwargs)
    assert env.spec.max_episode_steps == length
    env = gymnasium.wrappers.TimeAwareObservation(env)
    env.reset(seed=0)
    for step in range(1, length + 1):
        obs, _, terminated, truncated, _ = env.step(np.array([0.3], np.float32))
        assert not terminated
        assert truncated == (step == length), step
        assert obs[-1] == step
    # No TimeLimit of another length hides in the stack.
    wrapper = env
    while hasattr(wrapper, "env"):
        assert not isinstance(wrapper, gymnasium.wrappers.TimeLimit)
        wrapper = wrapper.env


def test_time_aware_observation_normalised():
    env = gymnasium.wrappers.TimeAwareObservation(
        gymnasium.make(rostrack_mpe.GYM_ENV_ID, max_cycles=50), normalize_time=True
    )
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)


# --------------------------------------------------------------------------- 4. one action contract on every face
BAD_ACTIONS = {
    "nan": np.array([math.nan]),
    "inf_float": math.inf,
    "minus_inf32": np.array([-math.inf], np.float32),
    "complex": np.array([0.5 + 1j]),
    "string": "0.5",
    "shape": np.zeros(2),
    "object": object(),
}


def _aec_error(factory, bad) -> str:
    env = factory(num_trackers=2)
    env.reset(seed=0)
    env.step(0.1)  # tracker_0
    with pytest.raises(ValueError) as caught:
        env.step(bad)  # tracker_1: refused at its own step
    assert env.agent_selection == "tracker_1"  # the episode is as it was
    env.step(0.2)
    return str(caught.value)


@pytest.mark.parametrize("bad", BAD_ACTIONS)
def test_every_face_refuses_a_bad_action_with_the_same_one_line_error(bad):
    action = BAD_ACTIONS[bad]
    parallel = tracking_v0.parallel_env(num_trackers=2)
    parallel.reset(seed=0)
    with pytest.raises(ValueError) as caught:
        parallel.step({"tracker_0": 0.1, "tracker_1": action})
    message = str(caught.value)
    assert "\n" not in message and "tracker_1" in message
    assert _aec_error(tracking_v0.env, action) == message
    assert _aec_error(tracking_v0.raw_env, action) == message
    with pytest.raises(ValueError) as direct:
        check_agent_action("tracker_1", action)
    assert str(direct.value) == message
    gym_env = TrackingGymEnv()
    gym_env.reset(seed=0)
    with pytest.raises(ValueError) as single:
        gym_env.step(action)
    assert str(single.value) == message.replace("tracker_1", "tracker_0")


def test_aec_clips_out_of_range_actions_silently(caplog):
    env, twin = tracking_v0.env(num_trackers=2), tracking_v0.env(num_trackers=2)
    env.reset(seed=0)
    twin.reset(seed=0)
    with warnings.catch_warnings(), caplog.at_level(logging.DEBUG):
        warnings.simplefilter("error")
        for step in range(40):
            sign = 1.0 if step % 10 < 6 else -1.0
            for agent, value in zip(env.possible_agents, (7.0 * sign, np.array([-3.0 * sign], np.float32))):
                env.step(value)  # a Python float and a float32 array, out of range
            for agent in twin.possible_agents:
                twin.step(np.array([sign if agent == "tracker_0" else -sign]))
    assert caplog.records == []
    for agent in env.possible_agents:
        np.testing.assert_array_equal(env.observe(agent), twin.observe(agent))


def test_aec_accepts_python_and_numpy_scalars():
    env = tracking_v0.env()
    env.reset(seed=0)
    for action in (0.5, 1, np.float64(-0.2), np.int8(-1), np.array(0.3), np.array([[0.1]])):
        env.step(action)
        assert env.agent_selection == "tracker_0"


def test_api_test_still_passes_on_the_aec_face():
    from pettingzoo.test import api_test

    api_test(tracking_v0.env(num_trackers=2), num_cycles=30)


# --------------------------------------------------------------------------- 5. spaces
def test_one_action_space_per_agent():
    env = tracking_v0.parallel_env(num_trackers=3)
    spaces = [env.action_space(a) for a in env.possible_agents]
    assert len({id(s) for s in spaces}) == 3 and all(s == spaces[0] for s in spaces)
    assert all(env.action_space(a) is env.action_space(a) for a in env.possible_agents)  # stable per agent
    obs_spaces = [env.observation_space(a) for a in env.possible_agents]
    assert len({id(s) for s in obs_spaces}) == 3 and all(s == obs_spaces[0] for s in obs_spaces)

    fresh = tracking_v0.parallel_env(num_trackers=3)
    env.action_space("tracker_0").seed(5)
    fresh.action_space("tracker_0").seed(5)
    env.action_space("tracker_1").seed(99)  # must not reseed tracker_0's space
    for _ in range(5):
        env.action_space("tracker_2").sample()
        np.testing.assert_array_equal(env.action_space("tracker_0").sample(), fresh.action_space("tracker_0").sample())
    aec = tracking_v0.env(num_trackers=2)
    assert aec.action_space("tracker_0") is not aec.action_space("tracker_1")


BOUND_CONFIGS = {
    "paper": {},
    "3x2_uniform": {"num_trackers": 3, "num_targets": 2, "range_noise": "uniform"},
    "reference_max_range": {"observation_layout": "reference", "reward_form": "reference", "max_range_km": 0.9, "max_depth_m": 300.0},
    "levy_uniform": {"target_motion": "levy", "max_target_speed_mps": 0.5, "range_noise": "uniform", "max_current_mps": 0.3},
    "ekf_medium": {"estimator": "ekf", "target_preset": "medium", "num_trackers": 2},
    "pf_reference": {"estimator": "pf", "pf_particles": 64, "target_preset": "hard", "observation_layout": "reference", "num_targets": 2},
    # Straight flight with a strong current, nothing terminating: the position bound is nearly reached.
    "far": {"max_distance_km": 1000.0, "max_current_mps": 2.0, "speed_mps": 3.0, "range_noise": "uniform", "range_noise_m": 50.0},
}


@pytest.mark.parametrize("name", BOUND_CONFIGS)
def test_observations_stay_within_their_bounds(name):
    cfg = BOUND_CONFIGS[name]
    venv = tracking_v0.vector_env(32, **cfg)
    space, state_space = tracking_v0.parallel_env(**cfg).observation_space("tracker_0"), venv.state_space
    assert space == venv.single_observation_space
    assert np.isfinite(space.low[:4]).all() and np.isfinite(space.high[:4]).all()  # position, velocity
    rng = np.random.default_rng(0)
    obs, _ = venv.reset(seed=0)
    largest = 0.0
    for _ in range(venv.config.max_cycles + 20):
        if name == "far":
            actions = np.zeros((32, venv.num_agents, 1))
        else:
            actions = rng.uniform(-1.5, 1.5, (32, venv.num_agents, 1))
        obs, _, _, _, info = venv.step(actions)
        for o in (obs, info["final_observation"]):
            flat = o.reshape(-1, o.shape[-1])
            inside = [space.contains(x) for x in flat]
            assert all(inside), flat[~np.array(inside)][0]
            largest = max(largest, float(np.abs(flat[:, :2]).max()))
        assert all(state_space.contains(s) for s in venv.state())
    if name == "far":
        assert largest > 0.75 * space.high[0]  # the bound is not loose by orders of magnitude


def test_infinite_bounds_are_where_nothing_bounds_the_entry():
    space = tracking_v0.parallel_env(num_trackers=2).observation_space("tracker_0")
    # [p (2), v (2), p - q_hat (2), p_1 - p (2), z (1)]
    assert np.isinf(space.low[4:6]).all() and np.isinf(space.high[4:6]).all()  # estimate offset
    assert np.isfinite(space.high[6:8]).all()  # the other tracker
    assert space.low[8] == -1.0 and np.isinf(space.high[8])  # Gaussian range noise has no bound
    uniform = tracking_v0.parallel_env(range_noise="uniform").observation_space("tracker_0")
    assert np.isfinite(uniform.high[-1])
    np.testing.assert_array_equal(space.high[2:4], [1.0, 1.0])  # speed_mps


def test_gymnasium_checker_warns_only_about_the_documented_infinite_bounds():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*infinity.*")  # the documented unbounded entries
        check_env(TrackingGymEnv(), skip_render_check=True)


def test_sb3_checker_passes():
    sb3_checker = pytest.importorskip("stable_baselines3.common.env_checker")
    sb3_checker.check_env(TrackingGymEnv(), warn=True)
