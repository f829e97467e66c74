"""The loop-radius study (paper Fig. 5, section V-C): LS error against the radius of the circle flown.

The paper's figure: a target at 200 m depth, the estimate error as a function of the radius of
the loop the tracker flies, with the LS on the last 30 and on the last 300 ranges. We compute it
by flying a fixed-radius circle **centred on the true target** (not on the estimate): the policy
is ``rostrack_mpe.policies.PredefinedPath`` with ``radius_km`` fixed, fed an observation in which
the estimate slot holds the true target (``TrueTargetCircle``). The tracker starts on the circle
(``init_min_distance_km = init_max_distance_km = radius``) with a random heading, turns onto it
within a few steps, and keeps circling; the error is measured once the LS window holds only
ranges taken on the circle (steps ``steps - measure_steps + 1 .. steps``; with 300 points and
``steps = 600`` the window covers steps 301..600 at the earliest measured step).

The circle is flown as a polygon of 30 m legs (1 m/s, 30 s); radii below about 110 m cannot be
flown (the minimum turning radius is 100 m at 0.3 rad per step), so the smallest default radius is
110 m. Each (radius, window) cell runs ``episodes`` paired episodes (the same seeds for every
cell), and reports the IQM over episodes x measured steps, with a stratified bootstrap CI.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from experiments import metrics
from experiments.evaluation import evaluate_policy

DEFAULT_RADII_M = (110.0, 150.0, 200.0, 250.0, 300.0, 400.0, 500.0, 600.0, 800.0, 1000.0)
DEFAULT_WINDOWS = (30, 300)


class TrueTargetCircle:
    """``PredefinedPath``'s circle guidance at a fixed radius around the TRUE target.

    ``bind(venv)`` gives it the env whose ``world.state`` holds the true target positions; each
    call replaces the estimate slot of the observation by the true relative position, so the
    guidance law circles the target itself. This is a study instrument, not a fair policy.
    """

    def __init__(self, config: Any, radius_km: float):
        from rostrack_mpe.policies import PredefinedPath

        self.config = config
        self.radius_km = float(radius_km)
        self.inner = PredefinedPath(config, radius_km=self.radius_km)
        self.name = f"circle-{radius_km * 1000:.0f}m"
        self._venv = None

    def bind(self, venv: Any) -> None:
        self._venv = venv

    def reset(self, mask: np.ndarray | None = None) -> None:
        self.inner.reset(mask)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if self._venv is None:
            raise RuntimeError("TrueTargetCircle needs bind(venv) before use")
        cfg = self.config
        m = cfg.num_targets
        state = self._venv.world.state
        p = state.tracker_pos[:, :, None, :]  # [B, N, 1, 2]
        q = state.target_pos[:, None, :, :]  # [B, 1, M, 2]
        rel = (p - q) if cfg.observation_layout == "paper" else (q - p)  # the layout's estimate slot
        obs = np.array(obs, dtype=np.float64, copy=True)
        obs[..., 4 : 4 + 2 * m] = rel.reshape(rel.shape[0], rel.shape[1], 2 * m)
        return self.inner(obs)


@dataclass
class LoopRadiusStudy:
    radii_m: np.ndarray  # [R]
    windows: tuple[int, ...]  # LS windows (points)
    depth_m: float
    iqm_m: np.ndarray  # [W, R]
    low_m: np.ndarray  # [W, R] CI
    high_m: np.ndarray  # [W, R]
    median_m: np.ndarray  # [W, R]
    episodes: int
    steps: int
    measure_steps: int
    errors: dict[tuple[int, float], np.ndarray] = field(default_factory=dict)  # (window, radius) -> [E, measure]

    def table(self) -> str:
        head = "| radius (m) | " + " | ".join(f"IQM error, {w} LS points (m) [95% CI]" for w in self.windows) + " |"
        sep = "|---:|" + "---:|" * len(self.windows)
        rows = [head, sep]
        for j, r in enumerate(self.radii_m):
            cells = [f"{self.iqm_m[i, j]:.2f} [{self.low_m[i, j]:.2f}, {self.high_m[i, j]:.2f}]" for i in range(len(self.windows))]
            rows.append(f"| {r:.0f} | " + " | ".join(cells) + " |")
        return "\n".join(rows)

    def best_radius_m(self, window: int) -> float:
        i = self.windows.index(window)
        return float(self.radii_m[int(np.argmin(self.iqm_m[i]))])

    def as_dict(self) -> dict[str, Any]:
        return {
            "radii_m": self.radii_m.tolist(),
            "windows": list(self.windows),
            "depth_m": self.depth_m,
            "iqm_m": self.iqm_m.tolist(),
            "low_m": self.low_m.tolist(),
            "high_m": self.high_m.tolist(),
            "median_m": self.median_m.tolist(),
            "episodes": self.episodes,
            "steps": self.steps,
            "measure_steps": self.measure_steps,
            "best_radius_m": {str(w): self.best_radius_m(w) for w in self.windows},
        }


def loop_radius_study(
    radii_m: Sequence[float] = DEFAULT_RADII_M,
    windows: Sequence[int] = DEFAULT_WINDOWS,
    depth_m: float = 200.0,
    episodes: int = 100,
    steps: int = 600,
    measure_steps: int = 200,
    seed: int = 2_000_000,
    base_config: Any = None,
    reps: int = 1000,
) -> LoopRadiusStudy:
    """Error of the LS against the loop radius (Fig. 5); see the module docstring for the method."""
    from rostrack_mpe import TrackingConfig

    base = base_config if base_config is not None else TrackingConfig.preset("test2b")
    if not 1 <= measure_steps <= steps:
        raise ValueError(f"measure_steps={measure_steps} must be in [1, steps={steps}]")
    radii = np.asarray(sorted(float(r) for r in radii_m))
    iqm = np.zeros((len(windows), len(radii)))
    low, high, median = np.zeros_like(iqm), np.zeros_like(iqm), np.zeros_like(iqm)
    kept: dict[tuple[int, float], np.ndarray] = {}
    for i, w in enumerate(windows):
        for j, r in enumerate(radii):
            km = r / 1000.0
            cfg = base.replace(
                depth_m=float(depth_m),
                ls_window=int(w),
                init_min_distance_km=km,
                init_max_distance_km=km,
                max_cycles=int(steps),
                max_distance_km=max(base.max_distance_km, 2.0 * km + 0.5),
            )
            res = evaluate_policy(TrueTargetCircle(cfg, km), cfg, episodes=episodes, steps=steps, seed=seed)
            tail = res.errors[:, steps - measure_steps :]
            ci = metrics.iqm_ci(tail, reps=reps, seed=0)
            iqm[i, j], low[i, j], high[i, j] = ci.value, ci.low, ci.high
            median[i, j] = float(np.median(tail))
            kept[(int(w), float(r))] = tail
    return LoopRadiusStudy(
        radii_m=radii,
        windows=tuple(int(w) for w in windows),
        depth_m=float(depth_m),
        iqm_m=iqm,
        low_m=low,
        high_m=high,
        median_m=median,
        episodes=episodes,
        steps=steps,
        measure_steps=measure_steps,
        errors=kept,
    )
