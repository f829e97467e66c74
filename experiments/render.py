"""Headless episode videos: ``rgb_array`` frames of the PettingZoo env, written as GIF (or MP4).

The policy drives ``tracking_v0.parallel_env(render_mode="rgb_array")`` (a batch of one through the
same ``policy(obs [1, N, obs_dim])`` call the evaluation uses); one frame after the reset and one
after each step. The PettingZoo env ends an episode at termination, so the video stops there.
GIF is written with imageio's pillow plugin; MP4 needs the optional ``imageio-ffmpeg`` package.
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


def episode_frames(policy: Any, config: Any, seed: int = 0, steps: int = 200) -> tuple[list[np.ndarray], dict[str, Any]]:
    """Frames ``[H, W, 3] uint8`` of one episode and a small summary (steps run, final error)."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    from rostrack_mpe import tracking_v0

    env = tracking_v0.parallel_env(config=config, render_mode="rgb_array")
    try:
        observations, infos = env.reset(seed=seed)
        agents = list(env.possible_agents)
        if hasattr(policy, "reset"):
            policy.reset(np.ones(1, dtype=bool))
        frames = [np.asarray(env.render())]
        taken = 0
        error = float(np.mean(infos[agents[0]]["error_m"]))
        ended = "truncated"
        for _ in range(steps):
            batch = np.stack([observations[a] for a in agents])[None]
            actions = np.asarray(policy(batch), dtype=np.float32).reshape(len(agents), 1)
            observations, _rew, term, trunc, infos = env.step({a: actions[i] for i, a in enumerate(agents)})
            frames.append(np.asarray(env.render()))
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
        env.close()
    return frames, {"steps": taken, "final_error_m": error, "ended": ended, "frames": len(frames)}


def write_video(frames: list[np.ndarray], out: str | Path, fps: float = 10.0) -> Path:
    import imageio.v3 as iio

    out = Path(out)
    if out.suffix.lower() == ".gif":
        iio.imwrite(out, np.stack(frames), extension=".gif", duration=int(round(1000.0 / fps)), loop=0)
    else:
        iio.imwrite(out, np.stack(frames), extension=".mp4", fps=fps, plugin="FFMPEG")
    return out
