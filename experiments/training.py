"""Training runs: a run folder's lock, logs, checkpoints, provenance and final evaluation around a
learner's ``learn`` (the learner built or loaded by ``experiments.learners``). The wall-time budget
counts the learner's ``elapsed_s`` (kept in every checkpoint, so it adds up across resumes) and is
checked before every env step. What a run guarantees across kills, interrupts and resumes, and
which test shows it: docs/guarantees.md.

A run folder (``<out_dir>/<name>/``)::

    .lock               held (fcntl.flock) by the process training in the folder; holds its PID
    config.toml         the resolved run config (every default written out)
    provenance.json     command, seed, episodes, stopped_by, checkpoint, wall time (the learner's
                        elapsed_s), versions, git commit, host; rewritten atomically at every checkpoint
    metrics.jsonl       one row per log interval (the learner's scalars; x = finished episodes)
    events.out.tfevents.*  TensorBoard (same scalars)
    checkpoints/        checkpoint_<episodes>.pt (full, for --resume) and final.pt (weights and
                        counters, no replay buffer: what evaluation and shipping use)
    eval/               final evaluation: errors_<name>.npy, summary.json, report.md
    eval/periodic.jsonl periodic evaluations ([run] eval_every)
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import platform
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from experiments.config import BEGINNING_STEPS, STEADY_STEPS, ConfigError, RunConfig, load_config, train_command
from experiments.errors import UserError
from experiments.learners import algorithms_package, build_learner, learner_config
from experiments.policies import LearnedPolicy, baseline

FINAL = "final.pt"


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
    handle_signals: bool = False,
) -> dict[str, Any]:
    """Train one run into ``<out_dir>/<name>/`` and evaluate it; returns paths and the summary.

    The run folder is locked while this runs (``experiments.paths.claim_run_dir``). With
    ``handle_signals`` (``rostrack train``), SIGINT and SIGTERM during training stop the learner at
    its next safe point, which writes a checkpoint, and raise a ``UserError`` (exit code 130 or
    143) that names the command resuming the run (``command`` plus ``--resume``)."""
    with _opened_run(cfg, resume, overwrite, progress, command) as (learner, run_dir, rollback):
        return _train(cfg, learner, run_dir, resume, rollback, progress, command, final_eval, handle_signals)


def train_seed_ensemble(
    cfgs: list[RunConfig], resume: bool = False, overwrite: bool = False, progress: Callable[[str], None] | None = None,
    commands: list[str] | None = None, final_eval: bool = True,
) -> list[dict[str, Any]]:  # fmt: skip
    """Train runs that differ only in ``[algo] seed`` and ``[run] name`` in this process as one seed
    ensemble (``algorithms.seeds``: one batched update per round), each into its own run folder as
    ``train_run`` would (lock, config.toml, logs, checkpoints, provenance, final.pt, evaluation;
    each folder also resumes alone with ``rostrack train ... --resume``). Returns per run
    ``{"ok": True, "run_dir", "final"}`` or ``{"ok": False, "error"}``: one run failing does not
    stop the others."""
    from algorithms.seeds import SeedEnsemble

    commands = commands or [""] * len(cfgs)
    results: list[dict[str, Any] | None] = [None] * len(cfgs)
    with contextlib.ExitStack() as stack:
        runs = []
        for i, (cfg, command) in enumerate(zip(cfgs, commands)):
            try:
                learner, run_dir, rollback = stack.enter_context(_opened_run(cfg, resume, overwrite, progress, command))
            except UserError as exc:
                results[i] = {"ok": False, "error": str(exc)}
                continue
            runs.append((i, _RunSession(cfg, learner, run_dir, resume, rollback, progress, command, False)))
        if runs:
            try:
                ensemble = SeedEnsemble([run.learner for _, run in runs])
            except ValueError as exc:
                raise UserError(f"cannot train these runs as one seed ensemble: {exc}") from None
            errors = ensemble.learn(cfgs[runs[0][0]].run.episodes, [run.learn_kwargs() for _, run in runs])
            for (i, run), error in zip(runs, errors):
                try:
                    if error is not None:
                        raise run.failure(error)
                    result = run.finish(final_eval)
                    results[i] = {"ok": True, "run_dir": result["run_dir"], "final": result.get("final_eval")}
                except UserError as exc:
                    results[i] = {"ok": False, "error": str(exc)}
                except Exception as exc:  # reported per run, as the process pool reports a crashed run
                    results[i] = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
    return results  # type: ignore[return-value]


@contextlib.contextmanager
def _opened_run(cfg: RunConfig, resume: bool, overwrite: bool, progress: Callable[[str], None] | None, command: str):
    """The locked, prepared run folder of ``cfg``: yields ``(learner, run_dir, rollback)``, the
    folder locked until the block ends; refusals (a folder in use, a resume that cannot be made)
    come before anything is written."""
    from experiments.paths import claim_run_dir, prepare_run_dir

    run_dir = run_dir_of(cfg)
    lock = claim_run_dir(run_dir, overwrite, resume) if run_dir.is_dir() else None  # in use: refuse before the slow part
    try:
        learner = build_learner(cfg)  # validate before creating or clearing anything
        from algorithms import checkpoint as ckpt  # imports torch, as build_learner did: after a refusal could be made

        lock = lock or claim_run_dir(run_dir, overwrite, resume)
        prepare_run_dir(run_dir, overwrite, resume)
        if resume and (run_dir / "config.toml").is_file():
            saved = load_config(run_dir / "config.toml")
            if _as_learned(saved) != _as_learned(cfg):
                diff = _diff(_as_learned(saved), _as_learned(cfg))
                raise UserError(f"{run_dir}: --resume with a different config ({diff}); use the same config and --set values")
        ckpt_dir = run_dir / "checkpoints"
        resume_from = None
        if resume:  # the checkpoint is the authority on the env, with or without config.toml
            try:
                resume_from = learner.check_resume(ckpt_dir)
            except ValueError as exc:
                raise UserError(f"{run_dir}: {exc}") from None
        stale = ckpt.remove_stale_temporaries(run_dir) + ckpt.remove_stale_temporaries(ckpt_dir)
        if stale and progress:
            progress(f"removed {len(stale)} temporary file(s) that killed processes left in {run_dir}")
        (run_dir / "config.toml").write_text(
            cfg.to_toml(header=f"resolved by rostrack from {cfg.source}\ncommand: {command or '(library call)'}"), encoding="utf-8"
        )
        rollback = (0 if resume_from is None else ckpt.checkpoint_episodes(resume_from)) if resume else None
        yield learner, run_dir, rollback
    finally:
        if lock is not None:
            lock.release()


def _train(
    cfg: RunConfig, learner: Any, run_dir: Path, resume: bool, rollback: int | None,
    progress: Callable[[str], None] | None, command: str, final_eval: bool, handle_signals: bool,
) -> dict[str, Any]:
    """``train_run`` in its locked, prepared run folder; ``rollback``: the episode of the checkpoint
    it resumes from (0 for a resume without one), None for a new run."""
    run = _RunSession(cfg, learner, run_dir, resume, rollback, progress, command, handle_signals)
    try:
        with run.interrupts:
            learner.learn(cfg.run.episodes, **run.learn_kwargs())
    except Exception as exc:
        error = run.failure(exc)
        if error is exc:
            raise
        raise error from None
    return run.finish(final_eval)


class _RunSession:
    """One run's training session around ``learner.learn``: the keyword arguments of ``learn``
    (logs, checkpoints, periodic evaluation, budget, signals, provenance at every checkpoint), what a
    failure becomes, and the end (final.pt, provenance, final evaluation)."""

    def __init__(
        self, cfg: RunConfig, learner: Any, run_dir: Path, resume: bool, rollback: int | None,
        progress: Callable[[str], None] | None, command: str, handle_signals: bool,
    ):  # fmt: skip
        import torch

        self.cfg, self.learner, self.run_dir, self.resume = cfg, learner, run_dir, resume
        self.progress, self.command = progress, command
        self.eval_dir = run_dir / "eval"
        self.periodic = _periodic_eval(cfg, self.eval_dir, rollback, progress or _stderr) if cfg.run.eval_every else None
        self.ckpt_dir = run_dir / "checkpoints"
        if progress:
            budget = f", at most {cfg.run.max_minutes:g} min" if cfg.run.max_minutes else ""
            progress(f"training {cfg.run.name}: {cfg.run.algorithm}, {cfg.run.episodes} episodes{budget}, {learner.config.num_envs} envs, seed {learner.config.seed} -> {run_dir}")
        self.session = {
            "command": command,
            "start": time.perf_counter(),
            "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "git_commit": _git_commit(),  # the code this process loaded, not what HEAD is when it ends
            "resumed": bool(resume),
            "versions": _versions(torch),
            "torch_threads": torch.get_num_threads(),
        }
        self.budget_s = cfg.run.max_minutes * 60.0 if cfg.run.max_minutes else math.inf
        self.interrupts = _Interrupts(handle_signals)

    def write_provenance(self, learner: Any, checkpoint: Path, stopped_by: str | None = None) -> None:
        provenance = _provenance(self.cfg, learner, self.session, checkpoint.relative_to(self.run_dir), stopped_by)
        _write_provenance(self.run_dir, provenance)

    def learn_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of ``learner.learn`` (or of its seed ensemble's member loop)."""
        from algorithms.logger import Progress

        cfg, budget_s, interrupts = self.cfg, self.budget_s, self.interrupts
        return {
            "callback": self.periodic,
            "log_dir": self.run_dir,
            "checkpoint_dir": self.ckpt_dir,
            "resume": self.resume,
            "progress_bar": Progress(cfg.run.episodes, None if budget_s == math.inf else budget_s) if self.progress is not None else False,
            "on_message": self.progress or _stderr,
            "should_stop": lambda learner: interrupts.received is not None or learner.elapsed_s >= budget_s,
            "on_checkpoint": self.write_provenance,
        }

    def failure(self, exc: BaseException) -> BaseException:
        """What training stopping with ``exc`` raises: a one-line UserError for non-finite losses, else ``exc``."""
        non_finite = getattr(algorithms_package(), "NonFiniteLossError", None)
        if non_finite is not None and isinstance(exc, non_finite):
            error = UserError(f"training {self.cfg.run.name} stopped: {exc}; try smaller learning rates, then --resume or --overwrite")
            error.exit_code = 1
            return error
        return exc

    def finish(self, final_eval: bool) -> dict[str, Any]:
        """After ``learn`` returned: a UserError naming the resume command if a signal stopped it,
        else final.pt, provenance and the final evaluation; the run's paths and summary."""
        from algorithms import checkpoint as ckpt

        cfg, learner, run_dir, ckpt_dir, interrupts = self.cfg, self.learner, self.run_dir, self.ckpt_dir, self.interrupts
        if interrupts.received is not None:
            signame = interrupts.received.name
            latest = ckpt.latest_checkpoint(ckpt_dir)
            self.write_provenance(learner, latest, signame)
            resume_command = f"{self.command or train_command(cfg.source or '<config>')} --resume"
            error = UserError(
                f"training {cfg.run.name} stopped by {signame} at episode {learner.num_episodes}; "
                f"checkpoint {latest}; resume with: {resume_command}"
            )
            error.exit_code = 128 + int(interrupts.received)
            raise error
        learner.save(ckpt_dir / FINAL, include_replay_buffer=False)
        stopped_by = "wall-time budget" if learner.num_episodes < cfg.run.episodes else "episodes"
        provenance = _provenance(cfg, learner, self.session, Path("checkpoints") / FINAL, stopped_by)
        _write_provenance(run_dir, provenance)
        result: dict[str, Any] = {"run_dir": str(run_dir), "checkpoint": str(ckpt_dir / FINAL), "provenance": provenance}
        if final_eval:
            result["final_eval"] = final_evaluation(cfg, learner, self.eval_dir, self.progress)
        if self.progress:
            self.progress(f"done in {time.perf_counter() - self.session['start']:.0f} s: {run_dir}")
        return result


FINISHED = ("episodes", "wall-time budget")  # provenance "stopped_by" of a run whose final.pt is its result


def _provenance(cfg: RunConfig, learner: Any, session: dict, checkpoint: Path, stopped_by: str | None) -> dict[str, Any]:
    """provenance.json of a run at its checkpoint ``checkpoint`` (relative to the run folder):
    ``stopped_by`` is None while it trains (or after a kill), a signal name after an interrupt,
    else one of ``FINISHED``."""
    return {
        "command": session["command"],
        "config_source": cfg.source,
        "run": cfg.run.name,
        "algorithm": cfg.run.algorithm,
        "seed": learner.config.seed,
        "episodes": int(learner.num_episodes),
        "stopped_by": stopped_by,
        "checkpoint": str(checkpoint),
        "env_steps": int(learner.num_env_steps),
        "gradient_steps": int(learner.num_gradient_steps),
        "wall_s": round(learner.elapsed_s, 1),
        "wall_s_this_session": round(time.perf_counter() - session["start"], 1),
        "started_at": session["started_at"],
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z") if stopped_by in FINISHED else None,
        "resumed": session["resumed"],
        "versions": session["versions"],
        "git_commit": session["git_commit"],
        "host": f"{platform.node()} ({os.cpu_count()} CPUs, {platform.machine()})",
        "torch_threads": session["torch_threads"],
    }


def check_finished_run(run_dir: Path) -> dict[str, Any]:
    """The provenance of ``run_dir`` if it is a finished run whose files agree (what ``rostrack
    ship`` needs), else a one-line UserError naming the file: config.toml loads, provenance.json
    says the run finished and names its algorithm, seed and run, and checkpoints/final.pt is intact
    and holds that many episodes."""
    config_file, final, path = run_dir / "config.toml", run_dir / "checkpoints" / FINAL, run_dir / "provenance.json"
    if not config_file.is_file() or not final.is_file():
        raise UserError(f"{run_dir}: not a finished run folder (needs config.toml and checkpoints/{FINAL})")
    cfg = load_config(config_file)
    try:
        provenance = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UserError(f"{path} is missing; only a run trained by `rostrack train` can be shipped") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise UserError(f"{path} is not readable JSON ({type(exc).__name__}: {exc})") from None
    if not isinstance(provenance, dict):
        raise UserError(f"{path} is not a JSON object")
    missing = [key for key in ("command", "run", "algorithm", "seed", "episodes", "wall_s") if key not in provenance]
    if missing:
        raise UserError(f"{path} lacks {', '.join(missing)}")
    stopped_by = provenance.get("stopped_by", "episodes")  # provenance files from before stopped_by were written only at the end
    if stopped_by not in FINISHED:
        raise UserError(f"{path}: the run has not finished (stopped_by={stopped_by!r}); resume it with `{provenance['command']} --resume`")
    for key, value in (("run", cfg.run.name), ("algorithm", cfg.run.algorithm), ("seed", cfg.seed)):
        if provenance[key] != value:
            raise UserError(f"{path} says {key}={provenance[key]!r}, but {config_file} has {value!r}")
    try:
        state = algorithms_package().read_checkpoint(final)
    except ValueError as exc:  # CorruptCheckpointError, an unknown format
        raise UserError(str(exc)) from None
    if state["algorithm"] != cfg.run.algorithm:
        raise UserError(f"{final} holds a {state['algorithm']!r} learner, but {config_file} trains {cfg.run.algorithm!r}")
    if state["counters"]["num_episodes"] != provenance["episodes"]:
        raise UserError(f"{final} holds {state['counters']['num_episodes']} episodes, but {path} says {provenance['episodes']}")
    return provenance


def _write_provenance(run_dir: Path, provenance: dict[str, Any]) -> None:
    from experiments.reporting import write_json

    write_json(run_dir / "provenance.json", provenance)


class _Interrupts:
    """While active (and ``enabled``), the first SIGINT or SIGTERM is recorded in ``received``
    (the learner's ``should_stop`` sees it at the next safe point) and the previous handlers come
    back, so a second one acts at once (Ctrl-C: KeyboardInterrupt; SIGTERM: the default exit)."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.received: signal.Signals | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> _Interrupts:
        if self.enabled:
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.received = signal.Signals(signum)
        self._restore()

    def _restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()

    def __exit__(self, *exc: Any) -> None:
        self._restore()


def final_evaluation(cfg: RunConfig, learner: Any, eval_dir: Path, progress: Callable | None = None) -> dict[str, Any]:
    """The protocol on the trained learner and the [eval] baseline; writes eval/."""
    from experiments import reporting
    from experiments.evaluation import evaluate_policy, save_result, summarize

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


def _periodic_eval(cfg: RunConfig, eval_dir: Path, rollback: int | None, on_message: Callable[[str], Any]) -> Callable:
    """The callback that evaluates at the first logged row past each multiple of ``[run]
    eval_every`` into ``eval/periodic.jsonl``. On a resume from episode ``rollback`` the file keeps
    its rows up to that episode and the next evaluation is the one the uninterrupted run made next."""
    from algorithms.logger import truncate_jsonl

    from experiments import metrics
    from experiments.evaluation import evaluate_policy

    eval_dir.mkdir(parents=True, exist_ok=True)
    path = eval_dir / "periodic.jsonl"
    last = 0
    if rollback is not None and path.exists():
        truncate_jsonl(path, rollback, on_message)
        rows = path.read_text(encoding="utf-8").splitlines()
        last = int(json.loads(rows[-1])["episodes"]) if rows else 0
    state = {"next": (last // cfg.run.eval_every + 1) * cfg.run.eval_every}

    def callback(learner: Any, row: dict) -> None:
        episodes = int(row["episodes"])
        if episodes < state["next"]:
            return None
        state["next"] = (episodes // cfg.run.eval_every + 1) * cfg.run.eval_every
        res = evaluate_policy(LearnedPolicy.of_run(learner, cfg), cfg.env, episodes=cfg.run.eval_episodes, steps=cfg.eval.steps, seed=cfg.eval.seed)
        out = {"episodes": episodes}
        for label, (a, b) in {f"steps {a}-{b}": (a, b) for a, b in (BEGINNING_STEPS, STEADY_STEPS)}.items():
            if b <= res.steps:
                out[f"iqm_m {label}"] = metrics.iqm(metrics.window(res.errors, a, b))
        out["terminated"] = int(res.terminated.sum())
        with open(path, "a", encoding="utf-8") as f:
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
    rows, skipped = [], []
    with open(path, encoding="utf-8", errors="replace") as f:
        for number, line in enumerate(f, 1):
            try:
                row = json.loads(line)
            except ValueError:
                row = None
            if isinstance(row, dict) and isinstance(row.get("episodes"), (int, float)):
                rows.append(row)
            else:
                skipped.append(number)
    if skipped:
        import warnings

        warnings.warn(f"{path}: skipped {len(skipped)} line(s) that are not log rows (line {', '.join(map(str, skipped[:5]))})", stacklevel=2)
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
        "elapsed_s": col("time/elapsed_s"),  # NaN in rows logged before it was recorded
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


def _as_learned(cfg: RunConfig) -> dict[str, Any]:
    """``cfg.to_dict()`` with ``[algo]`` as the learner reads it (its defaults filled in), so that a
    run folder's config.toml of an earlier layout compares equal to the same config written anew."""
    return {**cfg.to_dict(), "algo": dataclasses.asdict(learner_config(cfg))}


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
