"""The one module that talks to ``algorithms/``: build, train, save and load learners.

Run config -> learner config: the learner's config class (``cls.config_class``, a frozen
dataclass with ``from_dict``) gets the ``[algo]`` table, the fields that ``[run]`` owns
(``RUN_OWNED``: seed, parallel envs, device, threads, logging and checkpoint cadence) and the
whole env: ``env_id="tracking"``, ``env_kwargs`` = every ``[env]`` field plus ``residual_base`` /
``residual_scale`` for a residual run (``env_kwargs``). The learner builds its env from them
(``algorithms.envs.make_vector_env``), so every checkpoint records it: ``SAC.load(final.pt)``
rebuilds that env, and a ``--resume`` whose env differs from the checkpoint's is refused, with or
without config.toml. The wall-time budget counts the learner's ``elapsed_s`` (kept in every
checkpoint, so it adds up across resumes).

A run folder (``<out_dir>/<name>/``)::

    config.toml         the resolved run config (every default written out)
    provenance.json     command, seed, episodes, wall time (the learner's elapsed_s), versions, git commit, host
    metrics.jsonl       one row per log interval (the learner's scalars; x = finished episodes)
    events.out.tfevents.*  TensorBoard (same scalars)
    checkpoints/        checkpoint_<episodes>.pt (full, for --resume) and final.pt (weights and
                        counters, no replay buffer: what evaluation and shipping use)
    eval/               final evaluation: errors_<name>.npy, summary.json, report.md
    eval/periodic.jsonl periodic evaluations ([run] eval_every)
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from experiments.config import ALGORITHMS, ConfigError, RunConfig, load_config
from experiments.errors import UserError

# learner config field <- [run] field
RUN_OWNED = {
    "seed": "seed",
    "num_envs": "num_envs",
    "device": "device",
    "torch_threads": "torch_threads",
    "log_every_episodes": "log_every",
    "reward_window": "reward_window",
    "error_window": "error_window",
    "checkpoint_every_episodes": "checkpoint_every",
}
NOT_IN_ALGO = ("env_id", "env_kwargs")  # the env comes from [env]
FINAL = "final.pt"


# --------------------------------------------------------------------------- the learners
def _algorithms():
    try:
        import algorithms
    except ImportError as exc:
        raise UserError(f"the learners (package 'algorithms') cannot be imported: {exc}") from None
    return algorithms


def learner_class(name: str) -> type:
    """The learner class for ``name`` ("ddpg", "td3", "sac")."""
    if name not in ALGORITHMS:
        raise UserError(f"unknown algorithm {name!r}; allowed: {', '.join(ALGORITHMS)}")
    alg = _algorithms()
    registry = getattr(alg, "ALGORITHMS", None) or getattr(alg, "LEARNERS", None)
    if isinstance(registry, dict) and name in registry:
        return registry[name]
    for attr in (name.upper(), name.capitalize()):
        cls = getattr(alg, attr, None)
        if isinstance(cls, type):
            return cls
    raise UserError(f"the learners package has no {name!r} learner (expected algorithms.{name.upper()})")


def algo_fields(name: str) -> list[str]:
    import dataclasses

    return [f.name for f in dataclasses.fields(learner_class(name).config_class)]


def learner_config(cfg: RunConfig) -> Any:
    """The learner's config object for a run config; errors name the file and the [algo] key."""
    cls = learner_class(cfg.run.algorithm)
    fields = algo_fields(cfg.run.algorithm)
    source = cfg.source or "<config>"
    values: dict[str, Any] = {}
    for key, value in cfg.algo.items():
        if key in RUN_OWNED:
            raise ConfigError(f"{source}: [algo] {key}: set it in [run] as {RUN_OWNED[key]!r}")
        if key in NOT_IN_ALGO:
            raise ConfigError(f"{source}: [algo] {key}: the env is configured in [env]")
        if key not in fields:
            import difflib

            allowed = [f for f in fields if f not in RUN_OWNED and f not in NOT_IN_ALGO]
            close = difflib.get_close_matches(key, allowed, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ConfigError(
                f"{source}: [algo] unknown key {key!r} for {cfg.run.algorithm}{hint}; allowed: {', '.join(allowed)}"
            )
        values[key] = tuple(value) if isinstance(value, list) else value
    for learner_key, run_key in RUN_OWNED.items():
        if learner_key in fields:
            value = getattr(cfg.run, run_key)
            if learner_key == "torch_threads" and value == 0:
                value = None
            if learner_key == "checkpoint_every_episodes" and value == 0:
                value = cfg.run.episodes  # only the final one
            if learner_key == "device" and value == "auto":
                import torch

                value = "cuda" if torch.cuda.is_available() else "cpu"
            values[learner_key] = value
    values["env_id"], values["env_kwargs"] = "tracking", env_kwargs(cfg)
    try:
        return cls.config_class.from_dict(values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{source}: [algo] {exc}") from None


def env_kwargs(cfg: RunConfig) -> dict[str, Any]:
    """The learner config's ``env_kwargs`` for a run: every ``[env]`` field, plus the residual base
    and scale of ``[run]`` when it learns residuals."""
    from algorithms.envs import tracking_env_kwargs

    return tracking_env_kwargs(cfg.env, cfg.run.residual_base, cfg.run.residual_scale)


def make_env(cfg: RunConfig, num_envs: int | None = None) -> Any:
    """The training env, as the learner builds it: the vector env of ``[env]``, wrapped for
    residual actions if ``[run] residual_base`` names a base path."""
    from algorithms.envs import make_vector_env

    return make_vector_env("tracking", num_envs or cfg.run.num_envs, **env_kwargs(cfg))


def build_learner(cfg: RunConfig) -> Any:
    """A new learner for a run; it builds its env from its config (``env_kwargs``)."""
    return learner_class(cfg.run.algorithm)(learner_config(cfg))


def load_learner(checkpoint: str | Path, cfg: RunConfig) -> Any:
    """An inference-ready learner from a checkpoint file of the run ``cfg`` (its config.toml):
    that config gives the env of a format-1 checkpoint and must match a format-2 one's. A damaged
    file, another algorithm or another env is a one-line UserError."""
    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise UserError(f"checkpoint {checkpoint} does not exist")
    try:
        return learner_class(cfg.run.algorithm).load(checkpoint, env_kwargs=env_kwargs(cfg))
    except ValueError as exc:  # CorruptCheckpointError, another algorithm or format, an env unlike config.toml's
        raise UserError(str(exc)) from None


# --------------------------------------------------------------------------- a run
def run_dir_of(cfg: RunConfig) -> Path:
    return Path(cfg.run.out_dir) / cfg.run.name


def train_run(
    cfg: RunConfig,
    resume: bool = False,
    overwrite: bool = False,
    progress: Callable[[str], None] | None = print,
    command: str = "",
    final_eval: bool = True,
) -> dict[str, Any]:
    """Train one run into ``<out_dir>/<name>/`` and evaluate it; returns paths and the summary."""
    from experiments.paths import prepare_output_dir

    run_dir = run_dir_of(cfg)
    if resume and (run_dir / "config.toml").is_file():
        saved = load_config(run_dir / "config.toml")
        if saved.to_dict() != cfg.to_dict():
            diff = _diff(saved.to_dict(), cfg.to_dict())
            raise UserError(f"{run_dir}: --resume with a different config ({diff}); use the same config and --set values")
    learner = build_learner(cfg)  # validate before touching the disk
    ckpt_dir = run_dir / "checkpoints"
    if resume:  # the checkpoint is the authority on the env, with or without config.toml
        try:
            learner.check_resume(ckpt_dir)
        except ValueError as exc:
            raise UserError(f"{run_dir}: {exc}") from None
    run_dir = prepare_output_dir(run_dir, overwrite=overwrite, resume=resume, what="run folder", can_resume=True)
    (run_dir / "config.toml").write_text(
        cfg.to_toml(header=f"resolved by rostrack from {cfg.source}\ncommand: {command or '(library call)'}"), encoding="utf-8"
    )
    import torch

    eval_dir = run_dir / "eval"
    periodic = _periodic_eval(cfg, eval_dir) if cfg.run.eval_every else None
    if progress:
        budget = f", at most {cfg.run.max_minutes:g} min" if cfg.run.max_minutes else ""
        progress(f"training {cfg.run.name}: {cfg.run.algorithm}, {cfg.run.episodes} episodes{budget}, {cfg.run.num_envs} envs, seed {cfg.run.seed} -> {run_dir}")
    start = time.perf_counter()
    started_at = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    commit_at_start = _git_commit()  # the code this process loaded, not what HEAD is when it ends
    budget_s = cfg.run.max_minutes * 60.0 if cfg.run.max_minutes else math.inf
    try:
        learner.learn(
            cfg.run.episodes,
            callback=_within_budget(periodic, budget_s),
            log_dir=run_dir,
            checkpoint_dir=ckpt_dir,
            resume=resume,
            progress_bar=progress is not None and sys.stderr.isatty(),
            on_message=progress or _stderr,
        )
    except Exception as exc:
        non_finite = getattr(_algorithms(), "NonFiniteLossError", None)
        if non_finite is not None and isinstance(exc, non_finite):
            error = UserError(f"training {cfg.run.name} stopped: {exc}; try smaller learning rates, then --resume or --overwrite")
            error.exit_code = 1
            raise error from None
        raise
    wall = time.perf_counter() - start
    learner.save(ckpt_dir / FINAL, include_replay_buffer=False)
    provenance = {
        "command": command,
        "config_source": cfg.source,
        "run": cfg.run.name,
        "algorithm": cfg.run.algorithm,
        "seed": cfg.run.seed,
        "episodes": int(getattr(learner, "num_episodes", cfg.run.episodes)),
        "stopped_by": "wall-time budget" if learner.num_episodes < cfg.run.episodes else "episodes",
        "env_steps": int(getattr(learner, "num_env_steps", 0)),
        "gradient_steps": int(getattr(learner, "num_gradient_steps", 0)),
        "wall_s": round(learner.elapsed_s, 1),
        "wall_s_this_session": round(wall, 1),
        "started_at": started_at,
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "resumed": bool(resume),
        "versions": _versions(torch),
        "git_commit": commit_at_start,
        "host": f"{platform.node()} ({os.cpu_count()} CPUs, {platform.machine()})",
        "torch_threads": torch.get_num_threads(),
    }
    from experiments.reporting import write_json

    write_json(run_dir / "provenance.json", provenance)
    result: dict[str, Any] = {"run_dir": str(run_dir), "checkpoint": str(ckpt_dir / FINAL), "provenance": provenance}
    if final_eval:
        result["final_eval"] = final_evaluation(cfg, learner, eval_dir, progress)
    if progress:
        progress(f"done in {wall:.0f} s: {run_dir}")
    return result


def final_evaluation(cfg: RunConfig, learner: Any, eval_dir: Path, progress: Callable | None = None) -> dict[str, Any]:
    """The protocol on the trained learner and the [eval] baseline; writes eval/."""
    from experiments import reporting
    from experiments.evaluation import evaluate_policy, save_result, summarize
    from experiments.policies import LearnedPolicy, baseline

    ev = cfg.eval
    eval_dir.mkdir(parents=True, exist_ok=True)
    policy = LearnedPolicy.of_run(learner, cfg)
    results = [
        evaluate_policy(policy, cfg.env, episodes=ev.episodes, steps=ev.steps, seed=ev.seed, batch_size=ev.batch_size, name=cfg.run.name),
        evaluate_policy(baseline(ev.baseline, cfg.env), cfg.env, episodes=ev.episodes, steps=ev.steps, seed=ev.seed, batch_size=ev.batch_size, name=ev.baseline),
    ]
    summary = summarize(results, reference=ev.baseline, reps=ev.bootstrap_reps, confidence=ev.confidence)
    for res in results:
        save_result(res, eval_dir)
    reporting.write_json(eval_dir / "summary.json", summary)
    (eval_dir / "report.md").write_text(f"# Final evaluation of {cfg.run.name}\n\n" + reporting.summary_tables(summary), encoding="utf-8")
    entry = summary["policies"][cfg.run.name]
    if progress:
        cells = ", ".join(f"{k}: IQM {v['iqm_m']['value']:.2f} m" for k, v in entry["windows"].items())
        progress(f"final evaluation ({ev.episodes} episodes): {cells}")
    return entry


def _within_budget(callback: Callable | None, budget_s: float) -> Callable | None:
    """``callback`` that also stops training (returns False) once the learner's ``elapsed_s`` (all
    sessions of the run) reaches ``budget_s``."""
    if budget_s == math.inf:
        return callback

    def stop_at_budget(learner: Any, row: dict) -> bool | None:
        result = callback(learner, row) if callback is not None else None
        return False if learner.elapsed_s >= budget_s else result

    return stop_at_budget


def _periodic_eval(cfg: RunConfig, eval_dir: Path) -> Callable:
    from experiments import metrics
    from experiments.evaluation import evaluate_policy
    from experiments.policies import LearnedPolicy

    state = {"next": cfg.run.eval_every}
    eval_dir.mkdir(parents=True, exist_ok=True)

    def callback(learner: Any, row: dict) -> None:
        episodes = int(row["episodes"])
        if episodes < state["next"]:
            return None
        state["next"] = (episodes // cfg.run.eval_every + 1) * cfg.run.eval_every
        res = evaluate_policy(LearnedPolicy.of_run(learner, cfg), cfg.env, episodes=cfg.run.eval_episodes, steps=cfg.eval.steps, seed=cfg.eval.seed)
        out = {"episodes": episodes}
        for label, (a, b) in {"steps 1-75": (1, 75), "steps 126-200": (126, 200)}.items():
            if b <= res.steps:
                out[f"iqm_m {label}"] = metrics.iqm(metrics.window(res.errors, a, b))
        out["terminated"] = int(res.terminated.sum())
        with open(eval_dir / "periodic.jsonl", "a", encoding="utf-8") as f:
            f.write(json.dumps(out) + "\n")
        return None

    return callback


def read_metrics(folder: str | Path) -> tuple[str, dict[str, np.ndarray], RunConfig | None]:
    """Training curves of a run folder, keyed by the folder's name: episode, reward_mean/std,
    error_m (rolling, as logged)."""
    folder = Path(folder)
    path = folder / "metrics.jsonl"
    if not path.is_file():
        raise UserError(f"{folder}: no metrics.jsonl (not a training run folder?)")
    rows = []
    with open(path, encoding="utf-8") as f:
        for line in f:
            try:
                rows.append(json.loads(line))
            except ValueError:
                continue
    if not rows:
        raise UserError(f"{path}: no rows")

    def col(name: str) -> np.ndarray:
        return np.array([np.nan if r.get(name) is None else r.get(name) for r in rows], dtype=np.float64)

    data = {
        "episode": col("episodes"),
        "reward_mean": col("rollout/episode_reward_mean"),
        "reward_std": col("rollout/episode_reward_std"),
        "error_m": col("rollout/estimate_error_m_mean"),
        "error_std_m": col("rollout/estimate_error_m_std"),
    }
    cfg = None
    if (folder / "config.toml").is_file():
        try:
            cfg = load_config(folder / "config.toml")
        except ConfigError:
            cfg = None
    return folder.name, data, cfg


def _stderr(message: str) -> None:
    """Where a quiet run's notes go (a damaged checkpoint set aside on resume)."""
    print(f"rostrack: {message}", file=sys.stderr)


def _diff(a: dict, b: dict) -> str:
    out = []
    for section in sorted(set(a) | set(b)):
        x, y = a.get(section), b.get(section)
        if isinstance(x, dict) and isinstance(y, dict):
            for k in sorted(set(x) | set(y)):
                if x.get(k) != y.get(k):
                    out.append(f"{section}.{k}: {x.get(k)!r} -> {y.get(k)!r}")
        elif x != y:
            out.append(f"{section}: {x!r} -> {y!r}")
    return ", ".join(out[:4]) + (" ..." if len(out) > 4 else "")


def _versions(torch: Any) -> dict[str, str]:
    import numpy

    return {"python": platform.python_version(), "numpy": numpy.__version__, "torch": torch.__version__}


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, capture_output=True, text=True, timeout=5
        )
        commit = out.stdout.strip()
        if not commit:
            return None
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=Path(__file__).resolve().parent,
            capture_output=True, text=True, timeout=5,
        ).stdout.strip()
        return commit + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None
