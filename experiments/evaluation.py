"""The paper's evaluation protocol (section V-D, after Agarwal et al. 2021).

- ``episodes`` (100) episodes of ``steps`` (200) steps each. Episode i starts from the initial
  state drawn by the env seed ``seed + i``: every policy evaluated with the same ``seed`` starts
  from the identical initial states and sees the identical per-step noise (the world pre-draws its
  noise from each row's own generator, independent of the actions), so comparisons are paired.
- The error is ``||q_hat - q||`` in metres (``info["error_m"]``, averaged over targets when there
  are several). **Step t (1..steps) is the state after the t-th action**; column ``t - 1`` of the
  ``[episodes, steps]`` error array. The error after the reset (before any action, "step 0") is
  kept separately in ``initial_errors``: it is the same for every policy.
- The env runs without auto-reset: an episode that terminates (too far or too close) keeps
  stepping until ``steps`` (as the authors' evaluation script does); terminations are counted
  separately (``terminated`` and ``first_termination``).
- The LS estimator needs 4 ranges (one at reset plus one per step): before step 3 the "estimate"
  is the tracker's own position, so steps 1-2 measure the distance to the target for every policy.
  That is why the summary reports steps 1-75 (the paper's "beginning of the trial") and also
  steps 3-75, plus 126-200 (steady state).
- Actions are deterministic (``predict(..., deterministic=True)`` for learners).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from experiments import metrics
from experiments.config import BEGINNING_STEPS, EVAL_SEED, STEADY_STEPS, TRANSIENT_STEPS

# Windows of the summary, in step numbers (1-based, inclusive).
WINDOWS: dict[str, tuple[int, int]] = {f"steps {a}-{b}": (a, b) for a, b in (BEGINNING_STEPS, TRANSIENT_STEPS, STEADY_STEPS)}
LOST_THRESHOLD_M = 50.0  # a target whose error is above this at the last step is lost


@dataclass
class EvaluationResult:
    """Per-episode, per-step errors of one policy under the protocol."""

    name: str
    errors: np.ndarray  # [episodes, steps] metres; column t-1 = after step t
    initial_errors: np.ndarray  # [episodes] metres, after the reset (step 0)
    terminated: np.ndarray  # [episodes] bool: the episode met a termination condition
    first_termination: np.ndarray  # [episodes] step number of the first termination, 0 if none
    returns: np.ndarray  # [episodes] summed reward over all steps (tracker 0)
    final_target_errors: np.ndarray  # [episodes, M] metres per target after the last step
    collisions: np.ndarray  # [episodes] steps on which two trackers were closer than tracker_collision_km
    seed: int
    # [episodes, 3] bool: which terminal tests (scenario.TERMINAL_TESTS: far, near, collision) held at
    # the episode's first termination; None where the reward's tests are not eq. 8's (reference form)
    termination_causes: np.ndarray | None = None
    wall_s: float = 0.0
    trajectories: dict[str, np.ndarray] | None = None  # tracker [E,T+1,N,2], estimate/target [E,T+1,M,2] km
    meta: dict[str, Any] = field(default_factory=dict)

    def collision_fraction(self) -> float:
        """Fraction of episodes with at least one step of two trackers in collision."""
        return float(np.mean(self.collisions > 0))

    def termination_counts(self) -> dict[str, int] | None:
        """Episodes whose first termination had each terminal test true (several can hold at once),
        by test name; None when the causes were not recorded."""
        from rostrack_mpe.scenario import TERMINAL_TESTS

        if self.termination_causes is None:
            return None
        return {name: int(self.termination_causes[:, k].sum()) for k, name in enumerate(TERMINAL_TESTS)}

    def lost_fraction(self, threshold_m: float = LOST_THRESHOLD_M) -> float:
        """Fraction of targets (over episodes x targets) whose final error exceeds ``threshold_m``."""
        return float(np.mean(self.final_target_errors > threshold_m))

    @property
    def episodes(self) -> int:
        return self.errors.shape[0]

    @property
    def steps(self) -> int:
        return self.errors.shape[1]


def _collided(tracker_pos: np.ndarray, collision_km: float) -> np.ndarray:
    """[B] bool: some pair of trackers of the env closer than ``collision_km`` (``[B, N, 2]`` km)."""
    gaps = np.linalg.norm(tracker_pos[:, :, None, :] - tracker_pos[:, None, :, :], axis=-1)
    n = tracker_pos.shape[1]
    gaps[:, np.arange(n), np.arange(n)] = np.inf
    return (gaps < collision_km).any(axis=(1, 2))


def _call_policy(policy: Callable, obs: np.ndarray) -> np.ndarray:
    actions = np.asarray(policy(obs), dtype=np.float64)
    expected = obs.shape[:2] + (1,)
    if actions.shape == obs.shape[:2]:
        actions = actions[..., None]
    if actions.shape != expected:
        raise ValueError(f"policy returned actions of shape {actions.shape}; expected {expected}")
    return actions


def evaluate_policy(
    policy: Callable[[np.ndarray], np.ndarray],
    config: Any = None,
    episodes: int = 100,
    steps: int = 200,
    seed: int = EVAL_SEED,
    batch_size: int = 1024,
    record: bool | int = False,
    name: str = "",
) -> EvaluationResult:
    """Run the protocol for ``policy`` on ``config`` (a ``TrackingConfig``).

    ``policy(obs [B, N, obs_dim]) -> actions [B, N, 1]``; if it has ``reset(mask)`` it is called
    with all rows at the start of each batch, and ``bind(venv)`` (if present) before that.
    ``record=True`` keeps the trajectories of all episodes, an int k of the first k episodes.
    A policy whose ``clip_actions`` attribute is False (the faithful ``ReferenceOrbit``, whose
    turns exceed |a| = 1 as the public code's do) is flown with ``config.clip_actions = False``;
    that changes nothing else, so its episodes stay paired with the other policies'.
    """
    from rostrack_mpe import TrackingConfig, tracking_v0
    from rostrack_mpe.scenario import TERMINAL_TESTS

    config = config if config is not None else TrackingConfig()
    if not config.terminal_ends_episode:
        # Episodes fly on after a terminal test either way; this only makes `terminated` count the
        # tests, as for every other config, when the policy was trained through them.
        config = config.replace(terminal_ends_episode=True)
    if getattr(policy, "clip_actions", True) is False:
        config = config.replace(clip_actions=False)
    if episodes < 1 or steps < 1:
        raise ValueError("episodes and steps must be >= 1")
    keep = episodes if record is True else int(record)
    errors = np.zeros((episodes, steps))
    initial = np.zeros(episodes)
    terminated = np.zeros(episodes, dtype=bool)
    first_term = np.zeros(episodes, dtype=np.int64)
    returns = np.zeros(episodes)
    n, m = config.num_trackers, config.num_targets
    final_target = np.zeros((episodes, m))
    collisions = np.zeros(episodes, dtype=np.int64)
    causes = None if config.reward_form == "reference" else np.zeros((episodes, len(TERMINAL_TESTS)), dtype=bool)
    traj = None
    if keep:
        traj = {
            "tracker": np.zeros((keep, steps + 1, n, 2)),
            "estimate": np.zeros((keep, steps + 1, m, 2)),
            "target": np.zeros((keep, steps + 1, m, 2)),
            "has_estimate": np.zeros((keep, steps + 1, m), dtype=bool),
        }
    start_time = time.perf_counter()
    for start in range(0, episodes, batch_size):
        b = min(batch_size, episodes - start)
        venv = tracking_v0.vector_env(num_envs=b, config=config, autoreset=False)
        obs, info = venv.reset(seed=seed + start)
        if hasattr(policy, "bind"):
            policy.bind(venv)
        if hasattr(policy, "reset"):
            policy.reset(np.ones(b, dtype=bool))
        initial[start : start + b] = info["error_m"].mean(axis=1)
        rec = slice(start, min(start + b, keep)) if traj is not None and start < keep else None
        k = 0 if rec is None else rec.stop - rec.start

        def record_state(t: int, info: Mapping[str, np.ndarray]) -> None:
            if rec is None:
                return
            traj["tracker"][rec, t] = venv.world.state.tracker_pos[:k]
            traj["estimate"][rec, t] = info["estimate"][:k]
            traj["target"][rec, t] = info["target"][:k]
            traj["has_estimate"][rec, t] = info["has_estimate"][:k]

        record_state(0, info)
        done_any = np.zeros(b, dtype=bool)
        for t in range(steps):
            actions = _call_policy(policy, obs)
            obs, rewards, term, _trunc, info = venv.step(actions)
            errors[start : start + b, t] = info["error_m"].mean(axis=1)
            returns[start : start + b] += rewards[:, 0]
            now = term[:, 0] & ~done_any
            first_term[start : start + b][now] = t + 1
            if causes is not None and now.any():
                causes[start : start + b][now] = venv.scenario.terminal_tests(venv.world)[now]
            done_any |= term[:, 0]
            if n > 1:
                collisions[start : start + b] += _collided(venv.world.state.tracker_pos, config.tracker_collision_km)
            record_state(t + 1, info)
        final_target[start : start + b] = info["error_m"]
        terminated[start : start + b] = done_any
        venv.close()
    return EvaluationResult(
        name=name or getattr(policy, "name", type(policy).__name__),
        errors=errors,
        initial_errors=initial,
        terminated=terminated,
        first_termination=first_term,
        returns=returns,
        final_target_errors=final_target,
        collisions=collisions,
        seed=seed,
        termination_causes=causes,
        wall_s=time.perf_counter() - start_time,
        trajectories=traj,
        meta={"depth_m": config.depth_m, "ls_window": config.ls_window},
    )


# --------------------------------------------------------------------------- summaries
def window_steps(steps: int) -> dict[str, tuple[int, int]]:
    """The summary windows that fit into ``steps`` (a shorter evaluation drops or cuts windows)."""
    if steps >= 200:
        return dict(WINDOWS)
    out: dict[str, tuple[int, int]] = {}
    early = min(75, steps)
    out[f"steps 1-{early}"] = (1, early)
    if early >= 3:
        out[f"steps 3-{early}"] = (3, early)
    tail_start = max(1, steps - 74)
    if steps > 75:
        out[f"steps {tail_start}-{steps}"] = (tail_start, steps)
    return out


def summarize(
    results: Sequence[EvaluationResult],
    reference: str | None = "predefined",
    reps: int = 2000,
    confidence: float = 0.95,
    bootstrap_seed: int = 0,
    paired: bool = True,
) -> dict[str, Any]:
    """Window IQMs (with CIs), relative change and probability of improvement vs ``reference``,
    and the paired difference of mean returns from it (``return_vs_reference``, with its CI).

    ``reference`` names one of the results (e.g. ``"predefined"``); if it is None or absent, only
    the IQMs are computed. All results must share the evaluation seed and size (paired).
    """
    if not results:
        raise ValueError("nothing to summarize")
    shapes = {r.errors.shape for r in results}
    seeds = {r.seed for r in results}
    if len(shapes) > 1 or len(seeds) > 1:
        raise ValueError(f"results are not paired: shapes {sorted(shapes)}, seeds {sorted(seeds)}")
    steps = results[0].steps
    windows = window_steps(steps)
    ref = next((r for r in results if r.name == reference), None)
    out: dict[str, Any] = {
        "episodes": results[0].episodes,
        "steps": steps,
        "seed": results[0].seed,
        "reference": ref.name if ref is not None else None,
        "windows": {k: list(v) for k, v in windows.items()},
        "bootstrap": {
            "reps": reps,
            "confidence": confidence,
            "relative_change": "paired" if paired else "independent",
            "probability_of_improvement": "independent (as rliable)",
            "seed": bootstrap_seed,
        },
        "step_numbering": "step t = after the t-th action (1..steps); step 0 = after reset",
        "policies": {},
    }
    for res in results:
        entry: dict[str, Any] = {
            "initial_error_iqm_m": metrics.iqm(res.initial_errors),
            "terminated_episodes": int(res.terminated.sum()),
            "lost_target_fraction": res.lost_fraction(),  # final error above LOST_THRESHOLD_M
            "collision_episodes": int((res.collisions > 0).sum()),
            "terminated_by": res.termination_counts(),  # episodes whose first termination had each test true
            "mean_return": float(res.returns.mean()),
            "final_error_iqm_m": metrics.iqm(res.errors[:, -1]),
            "windows": {},
        }
        if ref is not None and res is not ref:
            # the env's reward summed per episode, paired: what the training objective says of the two
            entry["return_vs_reference"] = metrics.stratified_bootstrap(
                lambda a, b: (a - b).mean(axis=(1, 2)), [res.returns[:, None], ref.returns[:, None]],
                reps=reps, confidence=confidence, seed=bootstrap_seed,
            ).as_dict()
        for label, (first, last) in windows.items():
            w = metrics.window(res.errors, first, last)
            per_step = metrics.per_step_stats(w)
            win: dict[str, Any] = {
                "iqm_m": metrics.iqm_ci(w, reps=reps, confidence=confidence, seed=bootstrap_seed).as_dict(),
                "mean_of_step_iqm_m": float(np.mean(per_step["iqm"])),
                "sd_m": float(np.mean(per_step["sd"])),
            }
            if ref is not None and res is not ref:
                wr = metrics.window(ref.errors, first, last)
                win["relative_change"] = metrics.relative_change_ci(
                    w, wr, reps=reps, confidence=confidence, seed=bootstrap_seed, paired=paired
                ).as_dict()
                win["probability_of_improvement"] = metrics.poi_ci(
                    w, wr, reps=reps, confidence=confidence, seed=bootstrap_seed
                ).as_dict()
            entry["windows"][label] = win
        out["policies"][res.name] = entry
    return out


def save_result(result: EvaluationResult, folder: Any) -> dict[str, str]:
    """Write ``errors.npy`` ([episodes, steps] m) and the per-episode extras as ``.npz``."""
    from pathlib import Path

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    safe = result.name.replace("/", "_")
    errors_path = folder / f"errors_{safe}.npy"
    np.save(errors_path, result.errors)
    extras = folder / f"episodes_{safe}.npz"
    np.savez_compressed(
        extras,
        initial_errors=result.initial_errors,
        terminated=result.terminated,
        first_termination=result.first_termination,
        returns=result.returns,
        final_target_errors=result.final_target_errors,
        collisions=result.collisions,
        seed=result.seed,
        **({} if result.termination_causes is None else {"termination_causes": result.termination_causes}),
    )
    return {"errors": str(errors_path), "episodes": str(extras)}


def orbit_stats(trajectories: Mapping[str, np.ndarray], first: int, last: int, tracker: int = 0, target: int = 0) -> dict[str, Any]:
    """Shape of the path over steps ``first..last`` (1-based), per episode, then IQM over episodes.

    ``radius_m``: mean distance of the tracker from the centroid of its positions in the window
    (the loop radius when it circles); ``offset_m``: distance from that centroid to the true
    target (0 for loops centred on the target, section V-B); ``distance_m``: mean horizontal
    distance tracker-target.
    """
    pos = np.asarray(trajectories["tracker"])[:, first : last + 1, tracker, :]  # index t = after step t
    tgt = np.asarray(trajectories["target"])[:, first : last + 1, target, :]
    centre = pos.mean(axis=1, keepdims=True)
    radius = np.linalg.norm(pos - centre, axis=-1).mean(axis=1) * 1000.0
    offset = np.linalg.norm(centre[:, 0] - tgt.mean(axis=1), axis=-1) * 1000.0
    distance = np.linalg.norm(pos - tgt, axis=-1).mean(axis=1) * 1000.0
    return {
        "steps": [first, last],
        "radius_m": metrics.iqm(radius),
        "offset_m": metrics.iqm(offset),
        "distance_m": metrics.iqm(distance),
        "per_episode": {"radius_m": radius, "offset_m": offset, "distance_m": distance},
    }
