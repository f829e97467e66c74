"""Wall time to a good policy: ``rostrack bench learn``.

Trains one run config (the ``fast`` profile by default) with its fixed seed and, every
``eval_every_s`` seconds of *training* wall time (evaluation time is not counted), evaluates the
current deterministic policy with the paper's protocol on paired initial states. The predefined
path is evaluated once on the same states, in the same process. Each row gives the transient IQM
error (steps 3-75) and the steady-state IQM error (steps 126-200), their change against the
predefined path, and the probability of improvement on the transient window with its 95%
bootstrap interval.

``--learner sb3`` (or ``both``) trains Stable-Baselines3's SAC for the same wall-time budget on the single-tracker
Gymnasium face of the same env (``rostrack_mpe.gym_env``), with the same network sizes, and
reports it the same way.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from experiments import metrics
from experiments.evaluation import DEFAULT_EVAL_SEED, evaluate_policy

TRANSIENT = (3, 75)
STEADY = (126, 200)


@dataclass(frozen=True)
class CurvePoint:
    learner: str
    train_wall_s: float
    episodes: int
    transient_iqm_m: float
    steady_iqm_m: float
    transient_change: float  # relative to the predefined path, e.g. -0.17 = 17% lower
    steady_change: float
    poi: metrics.Interval  # P(error < predefined error) over the transient window


class _Reference:
    """The predefined path's errors on the evaluation states, computed once."""

    def __init__(self, env_config: Any, episodes: int, seed: int):
        from rostrack_mpe.policies import PredefinedPath

        self.env_config, self.episodes, self.seed = env_config, episodes, seed
        self.result = evaluate_policy(PredefinedPath(env_config), env_config, episodes=episodes, seed=seed)

    def point(self, name: str, policy: Callable, wall_s: float, episodes: int) -> CurvePoint:
        result = evaluate_policy(policy, self.env_config, episodes=self.episodes, seed=self.seed)
        ref = self.result.errors
        transient = metrics.window(result.errors, *TRANSIENT)
        steady = metrics.window(result.errors, *STEADY)
        ref_transient = metrics.window(ref, *TRANSIENT)
        ref_steady = metrics.window(ref, *STEADY)
        return CurvePoint(
            learner=name,
            train_wall_s=wall_s,
            episodes=episodes,
            transient_iqm_m=float(metrics.iqm(transient)),
            steady_iqm_m=float(metrics.iqm(steady)),
            transient_change=float(metrics.iqm(transient) / metrics.iqm(ref_transient) - 1.0),
            steady_change=float(metrics.iqm(steady) / metrics.iqm(ref_steady) - 1.0),
            poi=metrics.poi_ci(transient, ref_transient, reps=1000, seed=0),
        )

    def baseline_row(self) -> str:
        errors = self.result.errors
        return (
            f"| predefined path | - | - | {metrics.iqm(metrics.window(errors, *TRANSIENT)):.3f} | | "
            f"{metrics.iqm(metrics.window(errors, *STEADY)):.3f} | | |"
        )


def ours(cfg: Any, budget_s: float, eval_every_s: float, reference: _Reference, report: Callable[[CurvePoint], None]) -> list[CurvePoint]:
    """Train ``cfg`` (a RunConfig) in chunks, evaluating at every ``eval_every_s`` of training time."""
    from experiments.training import build_learner

    learner = build_learner(cfg)
    chunk = max(cfg.run.num_envs, 16)
    points, trained, next_eval = [], 0.0, eval_every_s
    name = f"{cfg.run.algorithm} ({cfg.run.name})"
    while trained < budget_s:
        start = time.perf_counter()
        learner.learn(learner.num_episodes + chunk)
        trained += time.perf_counter() - start
        if trained >= next_eval or trained >= budget_s:
            point = reference.point(name, lambda obs: learner.predict(obs, deterministic=True), trained, learner.num_episodes)
            points.append(point)
            report(point)
            next_eval += eval_every_s
    return points


def sb3_sac(train_config: Any, seed: int, budget_s: float, eval_every_s: float, reference: _Reference, report: Callable[[CurvePoint], None]) -> list[CurvePoint]:
    """SB3's SAC (auto alpha, net_arch [64, 32], its default hyperparameters) on the Gymnasium face
    of the run's env (``train_config``, the same reward as ours)."""
    try:
        from stable_baselines3 import SAC
        from stable_baselines3.common.env_util import make_vec_env
    except ImportError as exc:
        raise RuntimeError("--sb3 needs stable-baselines3: pip install -e '.[bench]'") from exc
    import torch

    from rostrack_mpe.gym_env import TrackingGymEnv

    torch.set_num_threads(1)
    venv = make_vec_env(lambda: TrackingGymEnv(train_config), n_envs=1, seed=seed)
    model = SAC("MlpPolicy", venv, policy_kwargs={"net_arch": [64, 32]}, seed=seed, verbose=0)

    def policy(obs: np.ndarray) -> np.ndarray:
        actions, _ = model.predict(obs.reshape(-1, obs.shape[-1]), deterministic=True)
        return actions.reshape(obs.shape[:2] + (1,))

    points, trained, next_eval, steps = [], 0.0, eval_every_s, 0
    chunk = 2000
    while trained < budget_s:
        start = time.perf_counter()
        model.learn(chunk, reset_num_timesteps=False)
        trained += time.perf_counter() - start
        steps += chunk
        if trained >= next_eval or trained >= budget_s:
            episodes = steps // train_config.max_cycles  # approximate: episodes can end early
            point = reference.point("SB3 SAC", policy, trained, episodes)
            points.append(point)
            report(point)
            next_eval += eval_every_s
    return points


HEADER = (
    "| learner | train wall time | episodes | transient IQM (m) | vs predefined | steady IQM (m) | vs predefined | "
    "P(improvement), transient [95% CI] |\n|---|---:|---:|---:|---:|---:|---:|---|"
)


def format_point(p: CurvePoint) -> str:
    return (
        f"| {p.learner} | {p.train_wall_s / 60:.1f} min | {p.episodes} | {p.transient_iqm_m:.3f} | "
        f"{100 * p.transient_change:+.1f}% | {p.steady_iqm_m:.3f} | {100 * p.steady_change:+.1f}% | "
        f"{p.poi.format('{:.2f}')} |"
    )


def run(cfg: Any, minutes: float, eval_every_min: float, episodes: int = 100, learners: str = "ours", seed: int = DEFAULT_EVAL_SEED) -> str:
    """Print the table row by row as it is measured and return it as markdown."""
    from rostrack_mpe import TrackingConfig

    # Errors are evaluated on the physics of the run's env; the reward (shaping) plays no part.
    env_config = TrackingConfig.from_dict({**cfg.env.to_dict(), "error_shaping": 0.0})
    reference = _Reference(env_config, episodes, seed)
    lines = [HEADER, reference.baseline_row()]
    print(HEADER, flush=True)
    print(lines[-1], flush=True)

    def report(point: CurvePoint) -> None:
        lines.append(format_point(point))
        print(lines[-1], flush=True)

    if learners in ("ours", "both"):
        ours(cfg, minutes * 60.0, eval_every_min * 60.0, reference, report)
    if learners in ("sb3", "both"):
        sb3_sac(cfg.env, cfg.run.seed, minutes * 60.0, eval_every_min * 60.0, reference, report)
    return "\n".join(lines) + "\n"
