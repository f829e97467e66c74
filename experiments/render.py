"""Headless episode videos: frames of the env's renderer, written as GIF (or MP4).

The policy drives ``tracking_v0.parallel_env`` (a batch of one through the same
``policy(obs [1, N, obs_dim])`` call the evaluation uses); a ``rostrack_mpe.rendering.TrackingRenderer``
(the one behind ``render_mode="rgb_array"``) draws one frame after the reset and one after each
step. The PettingZoo env ends an episode at termination, so the video stops there.

The camera: ``view="follow"`` (the default) fits every frame to the trackers' recent path and the
targets with a margin; ``zoom=Z`` is a fixed camera ``Z`` times closer than the env's 4 km square,
centred on the targets' start; ``view="fixed"`` is the env's own camera. The step counter counts
to the steps the video can have (``min(steps, max_cycles)``). GIF is written with imageio's pillow
plugin; MP4 needs the optional ``imageio-ffmpeg`` package.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from experiments.errors import UserError

FORMATS = (".gif", ".mp4")


def check_output(out: str | Path) -> Path:
    out = Path(out)
    if out.suffix.lower() not in FORMATS:
        raise UserError(f"--out {out}: unknown video format {out.suffix or '(none)'!r}; allowed: {', '.join(FORMATS)}")
    if out.suffix.lower() == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise UserError(
                "--out .mp4 needs the optional package imageio-ffmpeg (pip install imageio-ffmpeg); use a .gif instead"
            ) from None
    from experiments.paths import ensure_parent_writable

    return ensure_parent_writable(out, "video file")


VIEWS = ("follow", "fixed")


def episode_frames(
    policy: Any, config: Any, seed: int = 0, steps: int = 200, view: str = "follow", zoom: float | None = None,
) -> tuple[list[np.ndarray], dict[str, Any]]:
    """Frames ``[H, W, 3] uint8`` of one episode and a small summary (steps run, final error)."""
    if view not in VIEWS:
        raise UserError(f"--view {view!r} is invalid; allowed: {', '.join(VIEWS)}")
    if zoom is not None and not (np.isfinite(zoom) and zoom > 0):
        raise UserError(f"--zoom must be a number > 0, got {zoom}")
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    from rostrack_mpe import rendering, tracking_v0

    env = tracking_v0.parallel_env(config=config)
    renderer = None
    try:
        observations, infos = env.reset(seed=seed)
        total = min(steps, config.max_cycles)
        if zoom is not None:
            centre = np.mean(env.world.state.target_pos[0], axis=0)
            renderer = rendering.TrackingRenderer(
                config, "rgb_array", view="fixed", view_half_width_km=rendering.VIEW_HALF_WIDTH_KM / zoom,
                view_centre_km=(float(centre[0]), float(centre[1])), total_steps=total,
            )
        else:
            renderer = rendering.TrackingRenderer(config, "rgb_array", view=view, total_steps=total)

        def frame() -> np.ndarray:
            renderer.record(env.world)
            return np.asarray(renderer.render())

        agents = list(env.possible_agents)
        if hasattr(policy, "reset"):
            policy.reset(np.ones(1, dtype=bool))
        frames = [frame()]
        taken = 0
        error = float(np.mean(infos[agents[0]]["error_m"]))
        ended = "truncated"
        for _ in range(steps):
            batch = np.stack([observations[a] for a in agents])[None]
            actions = np.asarray(policy(batch), dtype=np.float32).reshape(len(agents), 1)
            observations, _rew, term, trunc, infos = env.step({a: actions[i] for i, a in enumerate(agents)})
            frames.append(frame())
            taken += 1
            error = float(np.mean(infos[agents[0]]["error_m"]))
            if any(term.values()):
                ended = "terminated"
                break
            if not env.agents:
                break
        else:
            ended = "steps"
    finally:
        if renderer is not None:
            renderer.close()
        env.close()
    camera = f"fixed {2000.0 * renderer.camera_km[2]:.0f} m" if renderer.view == "fixed" else "follow"
    return frames, {"steps": taken, "final_error_m": error, "ended": ended, "frames": len(frames), "view": camera}


def write_video(frames: list[np.ndarray], out: str | Path, fps: float = 10.0) -> Path:
    import imageio.v3 as iio

    out = Path(out)
    if out.suffix.lower() == ".gif":
        iio.imwrite(out, np.stack(frames), extension=".gif", duration=int(round(1000.0 / fps)), loop=0)
    else:
        iio.imwrite(out, np.stack(frames), extension=".mp4", fps=fps, plugin="FFMPEG")
    return out
