"""Wall time to a good policy: ``rostrack bench learn``.

Trains one run config (the ``fast`` profile by default) with its fixed seed and, every
``eval_every_s`` seconds of *training* wall time (evaluation time is not counted), evaluates the
current deterministic policy with the paper's protocol on paired initial states. Each row gives
the transient IQM error (steps 3-75) and the steady-state IQM error (steps 126-200), their change
against two yardsticks evaluated once on the same states in the same process, and the probability
of improvement on the transient window with its 95% bootstrap interval, and the mean episode
return of the env's own reward without the shaping term (for Test 2b: eqs. 6-8), which is what
the learner maximises (discounted); it shows how much the reward pays for a better transient:

* ``predefined``: ``PredefinedPath``, our circle guidance round the LS estimate (the issue's
  yardstick);
* ``reference-orbit``: ``ReferenceOrbit``, the public code's ``circle_path`` heuristic, which is
  what the paper's "predefined path" curves were flown with (docs/reference-code.md, section 5.5).

The table also carries an oracle row: ``TrueTargetCircle`` flies the predefined circle round the
*true* target from the first step (it reads the world state, so it is an instrument, not a
policy). How far it gets below the predefined path shows how much a perfect approach to the
predefined circle is worth; it is not a strict bound (another path shape could do better).

``--learner sb3`` (or ``both``) trains Stable-Baselines3's SAC for the same wall-time budget on the
single-tracker Gymnasium face of the same env (``rostrack_mpe.gym_env``), with the same network
sizes, and reports it the same way. ``save_dir`` keeps the policy of every row
(``<learner>-<minutes>min``) with the run's ``config.toml``, so ``rostrack evaluate`` or
``compare`` can take a row's ``.pt`` file later.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from experiments import metrics
from experiments.config import EVAL_SEED, STEADY_STEPS, TRANSIENT_STEPS
from experiments.evaluation import EvaluationResult, evaluate_policy
from experiments.paths import make_dir

YARDSTICKS = ("predefined", "reference-orbit")
PROGRESS_EVERY_S = 10.0  # a progress line on stderr between the table rows


@dataclass(frozen=True)
class Comparison:
    """One policy against one yardstick on the paired states."""

    transient_change: float  # IQM(policy) / IQM(yardstick) - 1 over steps 3-75; -0.17 = 17% lower
    steady_change: float  # the same over steps 126-200
    poi: metrics.Interval  # P(error < yardstick error) over the transient window


@dataclass(frozen=True)
class CurvePoint:
    learner: str
    train_wall_s: float
    episodes: int
    transient_iqm_m: float
    steady_iqm_m: float
    mean_return: float  # the task's reward (no shaping) summed over an evaluation episode, mean
    against: dict[str, Comparison]  # keyed by YARDSTICKS


def _compare(errors: np.ndarray, reference: np.ndarray) -> Comparison:
    transient, ref_transient = metrics.window(errors, *TRANSIENT_STEPS), metrics.window(reference, *TRANSIENT_STEPS)
    steady, ref_steady = metrics.window(errors, *STEADY_STEPS), metrics.window(reference, *STEADY_STEPS)
    return Comparison(
        transient_change=metrics.relative_change(transient, ref_transient),
        steady_change=metrics.relative_change(steady, ref_steady),
        poi=metrics.poi_ci(transient, ref_transient, reps=1000, seed=0),
    )


class _Yardsticks:
    """The baselines' errors on the evaluation states, computed once."""

    def __init__(self, env_config: Any, episodes: int, seed: int):
        from experiments.studies import TrueTargetCircle
        from rostrack_mpe.policies import PredefinedPath, ReferenceOrbit

        self.env_config, self.episodes, self.seed = env_config, episodes, seed
        predefined = PredefinedPath(env_config)
        policies = {
            "predefined": predefined,
            "reference-orbit": ReferenceOrbit(env_config),
            "true-target circle (oracle)": TrueTargetCircle(env_config, predefined.radius_km),
        }
        self.results: dict[str, EvaluationResult] = {
            name: evaluate_policy(policy, env_config, episodes=episodes, seed=seed) for name, policy in policies.items()
        }

    def point(self, name: str, policy: Callable, wall_s: float, episodes: int) -> CurvePoint:
        result = evaluate_policy(policy, self.env_config, episodes=self.episodes, seed=self.seed)
        return self._point(name, result, wall_s, episodes)

    def _point(self, name: str, result: EvaluationResult, wall_s: float, episodes: int) -> CurvePoint:
        errors = result.errors
        return CurvePoint(
            learner=name,
            train_wall_s=wall_s,
            episodes=episodes,
            transient_iqm_m=float(metrics.iqm(metrics.window(errors, *TRANSIENT_STEPS))),
            steady_iqm_m=float(metrics.iqm(metrics.window(errors, *STEADY_STEPS))),
            mean_return=float(np.mean(result.returns)),
            against={y: _compare(errors, self.results[y].errors) for y in YARDSTICKS},
        )

    def baseline_rows(self) -> list[str]:
        return [format_point(self._point(name, r, float("nan"), 0)) for name, r in self.results.items()]


def _row_name(learner: str, wall_s: float, eval_every_s: float) -> str:
    """``sac-15min``; in seconds (``sac-30s``) when rows are less than a minute apart, with as many
    decimals as rows under a second apart need (``sac-1.2s``), so that no row's file overwrites
    another's."""
    decimals = max(0, math.ceil(-math.log10(eval_every_s))) if eval_every_s < 1.0 else 0
    when = f"{wall_s / 60:.0f}min" if eval_every_s >= 60.0 else f"{wall_s:.{decimals}f}s"
    return f"{learner.split()[0].lower()}-{when}"


def ours(
    cfg: Any, budget_s: float, eval_every_s: float, yardsticks: _Yardsticks, report: Callable[[CurvePoint], None],
    save_dir: Path | None = None,
) -> list[CurvePoint]:
    """Train ``cfg`` (a RunConfig) in chunks, evaluating at every ``eval_every_s`` of training time."""
    from experiments.policies import LearnedPolicy
    from experiments.learners import build_learner

    learner = build_learner(cfg)
    chunk = max(learner.config.num_envs, 16)
    points, trained, next_eval = [], 0.0, eval_every_s
    name = f"{cfg.run.algorithm} ({cfg.run.name})"
    next_line = time.perf_counter() + PROGRESS_EVERY_S
    while trained < budget_s:
        start = time.perf_counter()
        learner.learn(learner.num_episodes + chunk)
        trained += time.perf_counter() - start
        if time.perf_counter() >= next_line:  # a person sees the row being trained between rows
            next_line = time.perf_counter() + PROGRESS_EVERY_S
            print(f"progress: {name}: {trained:.0f} of {budget_s:.0f} s trained, {learner.num_episodes:,} episodes", file=sys.stderr, flush=True)
        if trained >= next_eval or trained >= budget_s:
            point = yardsticks.point(name, LearnedPolicy.of_run(learner, cfg, name), trained, learner.num_episodes)
            if save_dir is not None:
                learner.save(save_dir / f"{_row_name(name, trained, eval_every_s)}.pt", include_replay_buffer=False)
            points.append(point)
            report(point)
            next_eval += eval_every_s
    return points


def sb3_sac(
    train_config: Any, seed: int, budget_s: float, eval_every_s: float, yardsticks: _Yardsticks,
    report: Callable[[CurvePoint], None], save_dir: Path | None = None,
) -> list[CurvePoint]:
    """SB3's SAC (auto alpha, net_arch [64, 32], its default hyperparameters) on the Gymnasium face
    of the run's env (``train_config``, the same reward as ours)."""
    try:
        from stable_baselines3 import SAC
        from stable_baselines3.common.env_util import make_vec_env
    except ImportError as exc:
        raise RuntimeError("--learner sb3 needs stable-baselines3: pip install -e '.[bench]'") from exc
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
            point = yardsticks.point("SB3 SAC", policy, trained, episodes)
            if save_dir is not None:
                model.save(save_dir / f"{_row_name('SB3', trained, eval_every_s)}.zip")
            points.append(point)
            report(point)
            next_eval += eval_every_s
    return points


HEADER = (
    "| learner | train wall time | episodes | transient IQM (m) | vs predefined | PoI vs predefined [95% CI] | "
    "vs reference orbit | PoI vs reference orbit [95% CI] | steady IQM (m) | vs predefined | vs reference orbit | "
    "task return |\n"
    "|---|---:|---:|---:|---:|---|---:|---|---:|---:|---:|---:|"
)


def format_point(p: CurvePoint) -> str:
    wall = "-" if np.isnan(p.train_wall_s) else f"{p.train_wall_s / 60:.1f} min"
    episodes = str(p.episodes) if p.episodes else "-"
    pre, orbit = p.against["predefined"], p.against["reference-orbit"]

    def change(value: float) -> str:
        return f"{100 * value:+.1f}%" if abs(value) > 1e-12 else "0"

    def poi(c: Comparison) -> str:
        return c.poi.format("{:.2f}")

    return (
        f"| {p.learner} | {wall} | {episodes} | {p.transient_iqm_m:.3f} | {change(pre.transient_change)} | {poi(pre)} | "
        f"{change(orbit.transient_change)} | {poi(orbit)} | {p.steady_iqm_m:.3f} | {change(pre.steady_change)} | "
        f"{change(orbit.steady_change)} | {p.mean_return:.1f} |"
    )


def run(
    cfg: Any, minutes: float, eval_every_min: float, episodes: int = 100, learners: str = "ours",
    seed: int = EVAL_SEED, save_dir: str | Path | None = None,
) -> str:
    """Print the table row by row as it is measured and return it as markdown."""
    if save_dir is not None:
        save_dir = make_dir(save_dir, "--save-dir folder")
        # The run config beside the policies makes them `rostrack evaluate/compare` inputs.
        (save_dir / "config.toml").write_text(cfg.to_toml(header=f"resolved by rostrack bench learn from {cfg.source}"), encoding="utf-8")
    # Errors are evaluated on the physics of the run's env; the reward (shaping) plays no part.
    env_config = cfg.env.replace(error_shaping=0.0)
    yardsticks = _Yardsticks(env_config, episodes, seed)
    lines = [HEADER, *yardsticks.baseline_rows()]
    print("\n".join(lines), flush=True)

    def report(point: CurvePoint) -> None:
        lines.append(format_point(point))
        print(lines[-1], flush=True)

    if learners in ("ours", "both"):
        ours(cfg, minutes * 60.0, eval_every_min * 60.0, yardsticks, report, save_dir)
    if learners in ("sb3", "both"):
        sb3_sac(cfg.env, cfg.seed, minutes * 60.0, eval_every_min * 60.0, yardsticks, report, save_dir)
    return "\n".join(lines) + "\n"
