"""Rendering: PettingZoo's render test, what a frame shows, headlessness, and bad modes."""

import json
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pygame  # on SDL's dummy drivers (tests/conftest.py): human mode opens its window headless
import pytest
from pettingzoo.test import render_test

from rostrack_mpe import rendering, tracking_v0
from rostrack_mpe.config import TrackingConfig
from rostrack_mpe.rendering import TrackingRenderer

CONFIGS = {
    "1x1": {},
    "3trackers_2targets": {"num_trackers": 3, "num_targets": 2},
}


def _colour_near(frame: np.ndarray, xy: np.ndarray, colour, radius: int = 3) -> bool:
    """Whether ``colour`` is exactly one of the pixels within ``radius`` of pixel (col, row) ``xy``."""
    col, row = int(round(xy[0])), int(round(xy[1]))
    h, w = frame.shape[:2]
    patch = frame[max(0, row - radius) : min(h, row + radius + 1), max(0, col - radius) : min(w, col + radius + 1)]
    return bool(np.all(patch == np.array(colour, dtype=np.uint8), axis=-1).any())


def _colour_count(frame: np.ndarray, colour) -> int:
    return int(np.all(frame == np.array(colour, dtype=np.uint8), axis=-1).sum())


def _circle_actions(env, value=0.5):
    return {a: np.array([value], np.float32) for a in env.agents}


@pytest.mark.parametrize("name", CONFIGS)
def test_pettingzoo_render_test(name):
    cfg = CONFIGS[name]
    render_test(lambda render_mode=None: tracking_v0.env(render_mode=render_mode, **cfg))
    pygame.display.quit()


@pytest.mark.parametrize("name", CONFIGS)
def test_rgb_array_frame_shows_the_world(name):
    env = tracking_v0.parallel_env(render_mode="rgb_array", **CONFIGS[name])
    env.reset(seed=1)
    size = env.config.render_size_px
    probe = TrackingRenderer(env.config, "rgb_array")  # same config, so the same camera
    frame0 = env.render()
    assert isinstance(frame0, np.ndarray) and frame0.dtype == np.uint8 and frame0.shape == (size, size, 3)
    assert frame0.flags.c_contiguous and frame0.flags.writeable
    assert len(np.unique(frame0.reshape(-1, 3), axis=0)) > 10  # not constant

    world = env.world
    n, m = env.config.num_trackers, env.config.num_targets
    for j in range(m):
        assert _colour_near(frame0, probe.to_pixels(world.state.target_pos[0, j]), rendering.target_colour(j))
    for i in range(n):
        # The triangle's body sits a little ahead of the tracker's position, along its heading.
        h = world.state.heading[0, i]
        ahead = world.state.tracker_pos[0, i] + 0.02 * np.array([np.cos(h), np.sin(h)])
        assert _colour_near(frame0, probe.to_pixels(ahead), rendering.tracker_colour(i), radius=4)
    # Scale bar: text-coloured ink (bar, ticks, "500 m") in the bottom-left corner.
    corner = frame0[-size // 10 :, : size // 4]
    assert _colour_count(corner, rendering.TEXT) > 20
    assert probe.scale_bar_m == 500  # a 4 km view gets a 500 m bar

    frames = [frame0]
    lengths = []
    for _ in range(30):
        env.step(_circle_actions(env))
        frames.append(env.render())
        lengths.append(env._renderer.trail_length)
        if not env.agents:
            break
    assert lengths == list(range(2, 2 + len(lengths)))  # one recorded position per step
    assert len(frames) > 10
    assert all(not np.array_equal(a, b) for a, b in zip(frames, frames[1:]))
    # The trail grows: more pixels differ from the background as steps go by.
    off_background = [int(np.any(f != np.array(rendering.BACKGROUND, np.uint8), axis=-1).sum()) for f in frames]
    assert off_background[-1] > off_background[0]
    # Reset clears the trail.
    env.reset(seed=1)
    assert env._renderer.trail_length == 1
    assert np.array_equal(env.render(), frame0)
    env.close()


def test_estimate_marker_only_with_an_estimate():
    env = tracking_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=3)
    probe = TrackingRenderer(env.config, "rgb_array")
    est = env.world.estimator
    colour = rendering.estimate_colour(0)
    assert not est.has_estimate[0, 0]
    assert _colour_count(env.render(), colour) == 0
    for _ in range(40):
        env.step(_circle_actions(env, 1.0))
        if est.has_estimate[0, 0]:
            break
    assert est.has_estimate[0, 0], "the LS never produced an estimate while circling"
    frame = env.render()
    assert _colour_near(frame, probe.to_pixels(est.position[0, 0]), colour, radius=2)
    env.close()


def test_render_modes_are_named_when_wrong():
    for factory in (tracking_v0.parallel_env, tracking_v0.env, tracking_v0.raw_env):
        with pytest.raises(ValueError, match="human") as error:
            factory(render_mode="rgb")
        assert "rgb_array" in str(error.value)
    with pytest.raises(ValueError, match="rgb_array") as error:
        TrackingRenderer(TrackingConfig(), "ansi")
    assert "human" in str(error.value) and "'ansi'" in str(error.value)
    with pytest.raises(ValueError, match="view_half_width_km"):
        TrackingRenderer(TrackingConfig(), "rgb_array", view_half_width_km=0.0)


def test_no_render_mode_renders_nothing():
    env = tracking_v0.parallel_env()
    env.reset(seed=0)
    assert env.render() is None
    assert env._renderer is None


HEADLESS_SCRIPT = textwrap.dedent(
    """
    import json, sys
    import numpy as np
    from rostrack_mpe import tracking_v0
    import pygame
    env = tracking_v0.parallel_env(render_mode="rgb_array", num_trackers=2, num_targets=2)
    env.reset(seed=1)
    frames = [env.render()]
    for _ in range(5):
        env.step({a: np.array([0.3], np.float32) for a in env.agents})
        frames.append(env.render())
    env.close()
    print(json.dumps({
        "display": bool(pygame.display.get_init()),
        "mixer": bool(pygame.mixer.get_init()),
        "pygame_init": bool(pygame.get_init()),
        "shape": list(frames[-1].shape),
        "distinct": len({f.tobytes() for f in frames}),
    }))
    """
)


def test_rgb_array_is_headless():
    """In a fresh interpreter with no display variables, rgb_array never starts display or audio."""
    hidden = ("DISPLAY", "WAYLAND_DISPLAY")
    environ = {k: v for k, v in os.environ.items() if not k.startswith("SDL_") and k not in hidden}
    result = subprocess.run(
        [sys.executable, "-c", HEADLESS_SCRIPT],
        capture_output=True,
        text=True,
        env=environ,
        timeout=60,
        cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))),
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["display"] is False
    assert report["mixer"] is False
    assert report["pygame_init"] is False
    assert report["shape"] == [512, 512, 3]
    assert report["distinct"] == 6


def test_human_mode_opens_a_window_and_close_releases_it():
    env = tracking_v0.parallel_env(render_mode="human", num_trackers=2, render_size_px=256)
    env.reset(seed=5)
    assert env.render() is None
    assert pygame.display.get_init()
    assert pygame.display.get_surface().get_size() == (256, 256)
    out = env.step(_circle_actions(env))  # human mode redraws on every step
    assert len(out) == 5
    env.close()
    assert not pygame.display.get_init()


def test_render_size_and_small_sizes():
    for size in (64, 200, 1024):
        env = tracking_v0.parallel_env(render_mode="rgb_array", render_size_px=size, num_targets=3)
        env.reset(seed=2)
        env.step(_circle_actions(env))
        frame = env.render()
        assert frame.shape == (size, size, 3) and frame.dtype == np.uint8
        env.close()


def test_bitmap_font_fallback(monkeypatch):
    """Without fonts the labels (scale bar in metres, step count) are drawn with built-in glyphs."""
    monkeypatch.setattr(rendering, "_load_font", lambda size: None)
    env = tracking_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=4)
    frame = env.render()
    size = env.config.render_size_px
    assert _colour_count(frame[-size // 10 :, : size // 4], rendering.TEXT) > 30  # bar + "500 m"
    assert _colour_count(frame[: size // 10, : size // 3], rendering.TEXT) > 30  # "step 0/200"
    env.close()


def test_objects_outside_the_view_are_pinned_to_its_edge():
    cfg = TrackingConfig()
    env = tracking_v0.parallel_env(config=cfg)
    env.reset(seed=0)
    world = env.world
    world.state.tracker_pos[0] = [[1.5, 0.0]]
    world.state.target_pos[0] = [[-9.0, 0.5]]
    renderer = TrackingRenderer(cfg, "rgb_array", view_half_width_km=1.0)
    renderer.record(world)
    frame = renderer.render(world)
    target_edge = frame[:, :12]
    tracker_edge = frame[:, -12:]
    assert _colour_count(target_edge, rendering.target_colour(0)) > 0
    assert _colour_count(tracker_edge, rendering.tracker_colour(0)) > 0


def test_renderer_restarts_its_trail_when_the_world_restarts():
    """A row reset without ``reset()`` (a vector env's auto-reset) starts a new trail."""
    venv = tracking_v0.vector_env(num_envs=2)
    venv.reset(seed=0)
    renderer = TrackingRenderer(venv.config, "rgb_array")
    renderer.record(venv.world)
    for _ in range(3):
        venv.step(np.zeros((2, 1, 1)))
        renderer.record(venv.world)
    assert renderer.trail_length == 4
    venv.reset(seed=0)
    renderer.record(venv.world)
    assert renderer.trail_length == 1


def test_frames_are_fast():
    env = tracking_v0.parallel_env(render_mode="rgb_array", num_trackers=3, num_targets=2)
    env.reset(seed=11)
    times = []
    for _ in range(200):
        if not env.agents:
            env.reset()
        env.step(_circle_actions(env, 0.8))
        start = time.perf_counter()
        env.render()
        times.append(time.perf_counter() - start)
    env.close()
    # Typically ~1-2 ms at 512 px; the bound is loose so a busy CI machine does not flake.
    assert np.median(times) < 0.02, f"median frame time {1000 * np.median(times):.1f} ms"


def test_covariance_ellipse_is_the_95_percent_contour():
    renderer = TrackingRenderer(TrackingConfig(), "rgb_array")
    sigma_x, sigma_y = 0.1, 0.05  # km
    outline = renderer._ellipse_px(np.array([0.0, 0.0]), np.diag([sigma_x**2, sigma_y**2]))
    centre = renderer.to_pixels(np.zeros(2))
    extent = np.abs(outline - centre).max(axis=0) / renderer.scale_px_per_km
    np.testing.assert_allclose(extent, [rendering.ELLIPSE_SIGMAS * sigma_x, rendering.ELLIPSE_SIGMAS * sigma_y], rtol=0.01)
    assert renderer._ellipse_px(np.zeros(2), np.diag([1e-9, 1e-9])) is None  # under a pixel: not drawn
    assert renderer._ellipse_px(np.zeros(2), np.full((2, 2), np.nan)) is None


def test_filter_estimate_is_drawn_with_its_ellipse():
    env = tracking_v0.parallel_env(render_mode="rgb_array", estimator="ekf", target_preset="medium")
    env.reset(seed=3)
    for _ in range(3):
        env.step(_circle_actions(env, 1.0))
    est = env.world.estimator
    assert est.has_estimate[0, 0]
    frame = env.render()
    light = rendering._blend(rendering.BACKGROUND, rendering.target_colour(0), 0.55)
    probe = TrackingRenderer(env.config, "rgb_array")
    outline = probe._ellipse_px(est.position[0, 0], est.covariance()[0, 0])
    assert outline is not None
    on_outline = sum(_colour_near(frame, point, light, radius=1) for point in outline[::6])
    assert on_outline >= len(outline[::6]) // 2
    env.close()


# --------------------------------------------------------------------------- legend, camera, labels
def _legend_box(renderer):
    """The top-right corner where the legend sits: [rows, cols] slices."""
    size = renderer.size
    return slice(0, size // 3), slice(size - size // 3, size)


@pytest.mark.parametrize("font", ["ttf", "bitmap"])
def test_legend_is_drawn_top_right(font, monkeypatch):
    if font == "bitmap":
        monkeypatch.setattr(rendering, "_load_font", lambda size: None)
    env = tracking_v0.parallel_env()
    env.reset(seed=1)
    on = TrackingRenderer(env.config, "rgb_array")
    off = TrackingRenderer(env.config, "rgb_array", show_legend=False)
    for r in (on, off):
        r.record(env.world)
    with_legend, without = on.render(), off.render()
    assert on.drawn_legend and not off.drawn_legend
    rows, cols = _legend_box(on)
    # the legend's markers are in LEGEND_INK, its panel in LEGEND_PANEL; neither is anywhere else
    assert _colour_count(with_legend[rows, cols], rendering.LEGEND_INK) > 40
    assert _colour_count(with_legend[rows, cols], rendering.LEGEND_PANEL) > 1000
    assert _colour_count(with_legend[rows, cols], rendering.TEXT) > 40  # its four labels
    assert _colour_count(without, rendering.LEGEND_INK) == 0 and _colour_count(without, rendering.LEGEND_PANEL) == 0
    changed = np.any(with_legend != without, axis=-1)
    assert changed[rows, cols].sum() == changed.sum()  # nothing else differs
    small = TrackingRenderer(env.config.replace(render_size_px=96), "rgb_array")
    small.record(env.world)
    small.render()
    assert not small.drawn_legend  # no room in a thumbnail
    env.close()


def test_error_is_printed_to_a_tenth_of_a_metre(monkeypatch):
    assert rendering.format_error_m(0.17) == "0.2 m"
    assert rendering.format_error_m(0.04) == "0.0 m"
    assert rendering.format_error_m(1234.56) == "1234.6 m"
    env = tracking_v0.parallel_env(render_mode="rgb_array", num_targets=2)
    env.reset(seed=3)
    est, state = env.world.estimator, env.world.state
    for _ in range(40):
        env.step(_circle_actions(env, 1.0))
        if est.has_estimate[0].all():
            break
    assert est.has_estimate[0].all()
    est.position[0, 0] = state.target_pos[0, 0] + np.array([0.00017, 0.0])  # 0.17 m off
    est.position[0, 1] = state.target_pos[0, 1] + np.array([0.0, 0.01234])  # 12.34 m off
    drawn = []
    renderer = env._renderer
    original = renderer._text
    monkeypatch.setattr(renderer, "_text", lambda text: drawn.append(text) or original(text))
    env.render()
    assert f"step {state.step_count[0]}/{env.config.max_cycles}" in drawn
    assert "error 0.2 m, 12.3 m" in drawn
    env.close()


def test_step_counter_counts_to_the_video_length(monkeypatch):
    from experiments import render
    from experiments.policies import baseline

    lines = []
    original = TrackingRenderer.status_lines
    monkeypatch.setattr(TrackingRenderer, "status_lines", lambda self, snap=None: lines.append(original(self, snap)) or lines[-1])
    config = TrackingConfig()
    frames, info = render.episode_frames(baseline("predefined", config), config, seed=0, steps=12)
    assert len(frames) == 13 and info["steps"] == 12
    assert lines[0][0] == "step 0/12" and lines[-1][0] == "step 12/12"
    renderer = TrackingRenderer(config, "rgb_array", total_steps=7)
    env = tracking_v0.parallel_env(config=config)
    env.reset(seed=0)
    renderer.record(env.world)
    assert renderer.status_lines()[0] == "step 0/7"
    with pytest.raises(ValueError, match="total_steps"):
        TrackingRenderer(config, "rgb_array", total_steps=0)


def _circle_episode(renderer, steps=120, seed=1):
    """The predefined path (a loop round the estimate) for ``steps``, recorded by ``renderer``."""
    from experiments.policies import baseline

    env = tracking_v0.parallel_env(config=renderer.config)
    obs, _ = env.reset(seed=seed)
    policy = baseline("predefined", env.config)
    renderer.record(env.world)
    for _ in range(steps):
        batch = np.stack([obs[a] for a in env.agents])[None]
        action = np.asarray(policy(batch)).reshape(-1, 1)
        obs, *_ = env.step({a: action[i] for i, a in enumerate(env.agents)})
        renderer.record(env.world)
    return env


def test_follow_camera_fills_the_frame_with_the_loop():
    config = TrackingConfig()
    fixed = TrackingRenderer(config, "rgb_array")
    follow = TrackingRenderer(config, "rgb_array", view="follow")
    env = _circle_episode(fixed)
    for pos in list(fixed._trail):
        follow._trail.append(pos)
    follow._target_trail.extend(fixed._target_trail)
    follow._last = fixed._last
    frames = {}
    loop_px = {}
    last_loop = np.stack(list(fixed._trail)[-20:])[:, 0]  # the last 20 positions: the steady loop, km
    for name, r in (("fixed", fixed), ("follow", follow)):
        frames[name] = r.render()
        px = r.to_pixels(last_loop)
        loop_px[name] = float(np.max(px.max(axis=0) - px.min(axis=0)))
    assert loop_px["fixed"] < 40  # the 110 m loop in the 4 km view: a few pixels
    assert loop_px["follow"] > 0.4 * follow.size  # fills most of the frame
    # the trackers and targets are inside the frame, and drawn there
    for point, colour in ((env.world.state.target_pos[0, 0], rendering.target_colour(0)),):
        xy = follow.to_pixels(point)
        assert follow._inside(*xy) and _colour_near(frames["follow"], xy, colour)
    assert follow._inside(*follow.to_pixels(env.world.state.tracker_pos[0, 0]))
    cx, cy, half = follow.camera_km
    assert rendering.FOLLOW_MIN_HALF_WIDTH_KM <= half < 0.5
    assert follow.scale_bar_m < fixed.scale_bar_m
    env.close()


def test_render_zoom_and_view_options():
    from experiments import render
    from experiments.policies import baseline

    config = TrackingConfig(render_size_px=128)
    policy = baseline("predefined", config)
    _, info = render.episode_frames(policy, config, steps=3, zoom=4.0)
    assert info["view"] == "fixed 1000 m"
    _, info = render.episode_frames(policy, config, steps=3, view="fixed")
    assert info["view"] == "fixed 4000 m"
    _, info = render.episode_frames(policy, config, steps=3)
    assert info["view"] == "follow"
    with pytest.raises(ValueError, match="view"):
        TrackingRenderer(config, "rgb_array", view="orbit")


def test_start_is_marked_with_a_ring():
    config = TrackingConfig()
    renderer = TrackingRenderer(config, "rgb_array", show_ranges=False)
    env = _circle_episode(renderer, steps=15)
    frame = renderer.render()
    start = renderer.to_pixels(renderer._trail[0][0])
    ring = max(3, int(round(0.6 * renderer._marker_px)))
    on_ring = [start + ring * np.array([np.cos(a), np.sin(a)]) for a in np.linspace(0, 2 * np.pi, 8, endpoint=False)]
    assert sum(_colour_near(frame, p, rendering.tracker_colour(0), radius=1) for p in on_ring) >= 6
    env.close()


def test_follow_renderer_pickles_with_its_options():
    import pickle

    config = TrackingConfig(render_size_px=128)
    renderer = TrackingRenderer(config, "rgb_array", view="follow", total_steps=30, show_legend=False)
    env = _circle_episode(renderer, steps=6)
    twin = pickle.loads(pickle.dumps(renderer))
    assert (twin.view, twin.total_steps, twin.show_legend) == ("follow", 30, False)
    np.testing.assert_array_equal(twin.render(), renderer.render())
    env.close()
