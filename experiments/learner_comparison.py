"""``rostrack compare-learners``: the paper's algorithm comparison (section V-B, Figs. 2-3).

Input: the run folders of a sweep over ``[algo] preset`` (the four learners) and ``[env] preset``
(the three reward tests), several seeds each, e.g. the ``algorithm_comparison`` config's::

    rostrack sweep algorithm_comparison --grid algo.preset=ddpg,td3,sacc,saca \\
        --grid env.preset=test1,test2a,test2b --seeds 1..5 --out-dir runs/algocmp
    rostrack compare-learners runs/algocmp

Each run is identified by its ``config.toml`` (the learner by its ``[algo] preset``, the test by
the env's reward preset), never by its folder name. Scores per run, each lower-is-better:

- the evaluation error of its final policy on ``episodes`` (1000) paired episodes of its own env
  (the protocol's seeds, section V-D): the IQM pooled over episodes x steps and the mean of the
  per-step IQMs, over steps 1-75 (the paper's "beginning") and 126-200 (steady state);
- its training curves' last rolling values (Figs. 2-3): the estimate error, and the reward negated
  (a reward is higher-is-better).

Aggregates over seeds, rliable style (Agarwal et al. 2021; ``experiments.metrics``): a learner's
score matrix is ``[seeds, tests]``; its IQM with a 95% stratified-bootstrap CI (per test, and over
the three tests for the errors, whose scale the tests share; rewards differ in scale by test and
are compared per test only); the probability of improvement P(X < Y) between two learners
(Mann-Whitney over seeds, averaged over tests, independent bootstrap CI); and performance
profiles (the share of a learner's runs whose score is at most tau). Each of the paper's two
claims gets a verdict that holds only where every metric agrees.

Writes ``report.md``, ``summary.json``, ``scores.csv`` and ``figures/`` (learning curves against
episodes and against training wall time, performance profiles).
"""

from __future__ import annotations

import csv
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from experiments.config import (
    ALGO_PRESETS,
    BEGINNING_STEPS,
    ENV_PRESETS,
    EVAL_SEED,
    STEADY_STEPS,
    ConfigError,
    RunConfig,
    load_config,
)
from experiments.errors import UserError

LEARNER_LABELS = {"ddpg": "DDPG", "td3": "TD3", "sacc": "SAC(c)", "saca": "SAC(a)"}  # keys: ALGO_PRESETS
TEST_LABELS = {"test1": "Test 1", "test2a": "Test 2a", "test2b": "Test 2b"}  # keys: ENV_PRESETS
# Every score is lower-is-better; "reward" is the negated rolling reward.
EVAL_METRICS = ("beginning_pooled_iqm_m", "beginning_mean_step_iqm_m", "steady_pooled_iqm_m", "steady_mean_step_iqm_m")
TRAINING_METRICS = ("training_error_m", "negated_training_reward")
METRICS = EVAL_METRICS + TRAINING_METRICS
ACCURACY_METRICS = EVAL_METRICS + ("training_error_m",)  # claim B is about accuracy
METRIC_LABELS = {
    "beginning_pooled_iqm_m": "eval error, steps 1-75, pooled IQM (m)",
    "beginning_mean_step_iqm_m": "eval error, steps 1-75, mean of per-step IQMs (m)",
    "steady_pooled_iqm_m": "eval error, steps 126-200, pooled IQM (m)",
    "steady_mean_step_iqm_m": "eval error, steps 126-200, mean of per-step IQMs (m)",
    "training_error_m": "last rolling training error (m, Fig. 3)",
    "negated_training_reward": "last rolling training reward, negated (Fig. 2)",
}


@dataclass
class LearnerRun:
    """One run folder of the comparison and its scores."""

    name: str
    folder: Path
    learner: str  # an ALGO_PRESETS key
    test: str  # an ENV_PRESETS key
    seed: int
    config: RunConfig
    curves: dict[str, np.ndarray] = field(default_factory=dict)  # training.read_metrics: episode, elapsed_s, reward_mean, error_m...
    scores: dict[str, float] = field(default_factory=dict)


def reward_test(env: Any) -> str:
    """The paper's reward test an env config was built from (its reward preset's values)."""
    from rostrack_mpe.config import REWARD_PRESETS

    for name in ENV_PRESETS:
        if all(getattr(env, key) == value for key, value in REWARD_PRESETS[name].items()):
            return name
    raise UserError(f"env with error_threshold_m={env.error_threshold_m} matches none of the reward tests {', '.join(ENV_PRESETS)}")


def find_runs(paths: Sequence[str | Path]) -> list[LearnerRun]:
    """The finished run folders among ``paths`` (a run folder, or a folder of run folders)."""
    folders: list[Path] = []
    for path in map(Path, paths):
        if not path.is_dir():
            raise UserError(f"{path}: not a folder; expected a run folder or a sweep's --out-dir")
        if (path / "config.toml").is_file():
            folders.append(path)
        else:
            folders += sorted(p for p in path.iterdir() if (p / "config.toml").is_file() and (p / "metrics.jsonl").is_file())
    if not folders:
        raise UserError(f"no run folders (config.toml and metrics.jsonl) in {', '.join(map(str, paths))}")
    runs = []
    for folder in folders:
        if not (folder / "checkpoints" / "final.pt").is_file():
            raise UserError(f"{folder}: has no checkpoints/final.pt (unfinished? resume its sweep with --resume)")
        try:
            cfg = load_config(folder / "config.toml")
        except ConfigError as exc:
            raise UserError(str(exc)) from None
        if cfg.algo_preset not in ALGO_PRESETS:
            raise UserError(f"{folder}: config.toml has no [algo] preset; compare-learners groups runs by it (one of {', '.join(ALGO_PRESETS)})")
        runs.append(LearnerRun(folder.name, folder, cfg.algo_preset, reward_test(cfg.env), cfg.seed, cfg))
    cells: dict[tuple[str, str], list[int]] = {}
    for run in runs:
        cells.setdefault((run.learner, run.test), []).append(run.seed)
    for (learner, test), seeds in cells.items():
        if len(set(seeds)) != len(seeds):
            raise UserError(f"{LEARNER_LABELS[learner]} on {test}: seed given twice among the runs ({sorted(seeds)})")
    return runs


def read_curves(run: LearnerRun) -> None:
    """The run's logged training curves (``training.read_metrics``: rolling, as logged) and their
    last values as scores."""
    from experiments.training import read_metrics

    run.curves = read_metrics(run.folder)[1]
    run.scores["training_error_m"] = float(run.curves["error_m"][-1])
    run.scores["negated_training_reward"] = -float(run.curves["reward_mean"][-1])


def evaluation_scores(policy: Any, env: Any, episodes: int, seed: int = EVAL_SEED) -> dict[str, float]:
    """The four evaluation scores (``EVAL_METRICS``) of a policy on ``episodes`` paired episodes."""
    from experiments.evaluation import evaluate_policy
    from experiments.metrics import iqm, window

    result = evaluate_policy(policy, env, episodes=episodes, steps=env.max_cycles, seed=seed)
    steps = result.errors.shape[1]  # the paper's 200: steps 1-75 and 126-200; a shorter env cuts them
    beginning = (BEGINNING_STEPS[0], min(BEGINNING_STEPS[1], steps))
    steady = (max(1, steps - (STEADY_STEPS[1] - STEADY_STEPS[0])), steps)
    scores = {}
    for prefix, (first, last) in (("beginning", beginning), ("steady", steady)):
        errors = window(result.errors, first, last)
        scores[f"{prefix}_pooled_iqm_m"] = float(iqm(errors))
        scores[f"{prefix}_mean_step_iqm_m"] = float(np.mean(iqm(errors, axis=0)))
    return scores


def evaluate_run(run: LearnerRun, episodes: int, seed: int = EVAL_SEED) -> None:
    """Evaluate the run's final policy on its own env."""
    from experiments.policies import resolve_policy

    env = run.config.env
    run.scores.update(evaluation_scores(resolve_policy(str(run.folder)).make(env), env, episodes, seed))


def predefined_scores(runs: Sequence[LearnerRun], episodes: int) -> dict[str, dict[str, float]]:
    """The predefined path's evaluation scores on each test's env (the same paired episodes as
    the learners'): the classical yardstick beside them, outside the aggregates and claims."""
    from experiments.policies import baseline

    out = {}
    for test in ENV_PRESETS:
        env = next((r.config.env for r in runs if r.test == test), None)
        if env is not None:
            out[test] = evaluation_scores(baseline("predefined", env), env, episodes)
    return out


def score_matrix(runs: Sequence[LearnerRun], learner: str, metric: str, tests: Sequence[str]) -> np.ndarray:
    """``[seeds, tests]`` scores of one learner (seeds sorted; every test needs the same count)."""
    columns = []
    for test in tests:
        cell = sorted((r for r in runs if r.learner == learner and r.test == test), key=lambda r: r.seed)
        columns.append([r.scores[metric] for r in cell])
    counts = {len(c) for c in columns}
    if len(counts) != 1 or 0 in counts:
        raise UserError(f"{LEARNER_LABELS[learner]}: unequal or missing seeds over {', '.join(tests)} ({[len(c) for c in columns]})")
    return np.array(columns, dtype=np.float64).T


def performance_profile(scores: np.ndarray, taus: np.ndarray, reps: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Share of runs with score <= tau for each tau, with a 95% stratified-bootstrap band
    (resampling seeds within each test), from a ``[seeds, tests]`` matrix."""
    rng = np.random.default_rng(seed)
    share = (scores[..., None] <= taus).mean(axis=(0, 1))
    seeds, tests = scores.shape
    idx = rng.integers(0, seeds, size=(reps, seeds, tests))
    resampled = scores[idx, np.arange(tests)]
    boot = (resampled[..., None] <= taus).mean(axis=(1, 2))
    low, high = np.percentile(boot, [2.5, 97.5], axis=0)
    return {"tau": taus, "share": share, "low": low, "high": high}


def _better(entry: dict[str, Any]) -> bool:
    """Row beats column in one comparison: the lower IQM over seeds and P(better) > 1/2."""
    return entry["a_iqm"] < entry["b_iqm"] and entry["value"] > 0.5


def aggregate(runs: Sequence[LearnerRun], reps: int = 2000) -> dict[str, Any]:
    """IQMs with CIs per learner (per test and over tests), the probabilities of improvement
    between every pair of learners, and the two claims' verdicts."""
    from experiments.metrics import iqm, iqm_ci, poi_ci

    learners = [l for l in ALGO_PRESETS if any(r.learner == l for r in runs)]
    tests = [t for t in ENV_PRESETS if any(r.test == t for r in runs)]
    out: dict[str, Any] = {"learners": learners, "tests": tests, "iqm": {}, "poi": {}, "seeds": {}}
    for learner in learners:
        out["seeds"][learner] = int(score_matrix(runs, learner, METRICS[0], tests).shape[0])
        for metric in METRICS:
            matrix = score_matrix(runs, learner, metric, tests)
            per_test = {t: iqm_ci(matrix[:, [j]], reps=reps).as_dict() for j, t in enumerate(tests)}
            if metric != "negated_training_reward":
                per_test["all"] = iqm_ci(matrix, reps=reps).as_dict()
            out["iqm"].setdefault(learner, {})[metric] = per_test
    for a in learners:
        for b in learners:
            if a == b:
                continue
            for metric in METRICS:
                ma, mb = score_matrix(runs, a, metric, tests), score_matrix(runs, b, metric, tests)
                entry = {t: {**poi_ci(ma[:, [j]], mb[:, [j]], reps=reps).as_dict(), "a_iqm": float(iqm(ma[:, j])), "b_iqm": float(iqm(mb[:, j]))} for j, t in enumerate(tests)}
                if metric != "negated_training_reward":
                    entry["all"] = {**poi_ci(ma, mb, reps=reps).as_dict(), "a_iqm": float(iqm(ma)), "b_iqm": float(iqm(mb))}
                out["poi"].setdefault(f"{a}>{b}", {})[metric] = entry
    out["claims"] = claims(out)
    return out


def _verdict(per_metric: dict[str, bool]) -> str:
    """The reproduce report's verdict words (``reproduce.verdict_class``)."""
    if all(per_metric.values()):
        return "reproduces"
    if not any(per_metric.values()):
        return "does not reproduce"
    return "depends on the metric"


def claims(agg: dict[str, Any]) -> list[dict[str, Any]]:
    """Claim A: SAC(a) beats DDPG and TD3 on every reward test; claim B: SAC(c) has the best
    accuracy on Test 2b. A metric supports a claim where every comparison it makes has the lower
    IQM over seeds and P(better) > 1/2; the verdict holds only if every metric supports it."""
    learners, tests = agg["learners"], agg["tests"]
    result = []
    if {"saca", "ddpg", "td3"} <= set(learners):
        support = {}
        for metric in METRICS:
            support[metric] = all(
                _better(agg["poi"][f"saca>{other}"][metric][t]) for other in ("ddpg", "td3") for t in tests
            )
        result.append({
            "claim": "SAC(a) outperforms DDPG and TD3 on all reward tests (section V-B, Figs. 2-3)",
            "support": support, "verdict": _verdict(support),
        })
    if "sacc" in learners and "test2b" in tests and len(learners) > 1:
        support = {}
        for metric in ACCURACY_METRICS:
            support[metric] = all(_better(agg["poi"][f"sacc>{other}"][metric]["test2b"]) for other in learners if other != "sacc")
        result.append({
            "claim": "SAC(c) reaches the best accuracy on Test 2b (section V-B, Fig. 3)",
            "support": support, "verdict": _verdict(support),
        })
    return result


CLAIM_PAPER = {  # what the paper shows for each claim (section V-B), beside the measured numbers
    "saca": "SAC(a) above DDPG and TD3 in every test's reward and error curves (2M episodes, Figs. 2-3)",
    "sacc": "SAC(c) reaches the lowest error on Test 2b (Fig. 3)",
}


def claim_rows(summary: dict[str, Any]) -> list[dict[str, str]]:
    """The claims as rows of the reproduce report: claim, paper, measured, verdict."""
    rows = []
    for claim in summary["claims"]:
        learner = "saca" if claim["claim"].startswith("SAC(a)") else "sacc"
        failing = [METRIC_LABELS[m] for m, ok in claim["support"].items() if not ok]
        test = "all" if learner == "saca" else "test2b"
        iqms = ", ".join(
            f"{LEARNER_LABELS[l]} {_ci(summary['iqm'][l]['steady_pooled_iqm_m'][test])}" for l in summary["learners"]
        )
        measured = (
            f"{len(claim['support']) - len(failing)} of {len(claim['support'])} metrics support it"
            + (f" (not: {'; '.join(failing)})" if failing else "")
            + f"; steady-state eval error (m), IQM over seeds{' and tests' if test == 'all' else ' on Test 2b'}: {iqms}; "
            f"{summary['meta']['train_episodes']} training episodes per run"
        )
        rows.append({"claim": claim["claim"], "paper": CLAIM_PAPER[learner], "measured": measured, "verdict": claim["verdict"]})
    return rows


def write_scores_csv(runs: Sequence[LearnerRun], path: Path) -> None:
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(["run", "learner", "test", "seed", *METRICS, "train_wall_s"])
        for r in sorted(runs, key=lambda r: (r.learner, r.test, r.seed)):
            writer.writerow([r.name, r.learner, r.test, r.seed, *(f"{r.scores[m]:.6g}" for m in METRICS), f"{r.curves['elapsed_s'][-1]:.1f}"])


def _curve_band(runs: Sequence[LearnerRun], key: str, x_key: str, grid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median and the spread (min, max) over seeds of a curve, interpolated on ``grid``."""
    values = np.array([np.interp(grid, r.curves[x_key], r.curves[key], left=np.nan, right=np.nan) for r in runs])
    with warnings.catch_warnings():  # grid points before a run's first log row are all NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(values, 0), np.nanmin(values, 0), np.nanmax(values, 0)


def plot_curves(runs: Sequence[LearnerRun], agg: dict[str, Any], figures: Path, x_key: str) -> list[str]:
    """Figs. 2-3 per test: rolling reward and rolling error per learner, median over seeds with
    the seeds' range, against episodes (``x_key="episode"``) or training wall time."""
    from experiments.plots import plt, save

    tests, learners = agg["tests"], agg["learners"]
    fig, axes = plt.subplots(2, len(tests), figsize=(4.8 * len(tests), 6.4), squeeze=False, sharex="col")
    for c, test in enumerate(tests):
        cell_runs = [r for r in runs if r.test == test]
        for i, learner in enumerate(learners):
            mine = [r for r in cell_runs if r.learner == learner]
            # up to where every seed has a curve: past it the median would be of fewer seeds
            grid = np.linspace(0.0, min(float(np.nanmax(r.curves[x_key])) for r in mine), 200)
            for row, key in ((0, "reward_mean"), (1, "error_m")):
                median, low, high = _curve_band(mine, key, x_key, grid)
                colour = f"C{i}"
                axes[row, c].plot(grid, median, color=colour, lw=1.3, label=f"{LEARNER_LABELS[learner]} ({len(mine)} seeds)")
                axes[row, c].fill_between(grid, low, high, color=colour, alpha=0.15, lw=0)
        axes[0, c].set_title(TEST_LABELS[test])
        axes[1, c].set_yscale("log")
        axes[1, c].set_xlabel("training episodes" if x_key == "episode" else "training wall time of the seed ensemble, s")
        for ax in axes[:, c]:
            ax.grid(alpha=0.3, which="both")
    axes[0, 0].set_ylabel("rolling episode reward")
    axes[1, 0].set_ylabel("rolling estimate error, m")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    return save(fig, figures / ("learning_curves_episodes" if x_key == "episode" else "learning_curves_wall_time"))


def plot_profiles(runs: Sequence[LearnerRun], agg: dict[str, Any], figures: Path, reps: int) -> tuple[list[str], dict[str, Any]]:
    """Performance profiles of the steady-state and beginning evaluation errors over all runs."""
    from experiments.plots import plt, save

    metrics = ("beginning_pooled_iqm_m", "steady_pooled_iqm_m")
    fig, axes = plt.subplots(1, len(metrics), figsize=(5.2 * len(metrics), 3.8), squeeze=False)
    profiles: dict[str, Any] = {}
    for c, metric in enumerate(metrics):
        everything = np.array([r.scores[metric] for r in runs])
        taus = np.geomspace(max(everything.min(), 1e-3) * 0.9, everything.max() * 1.1, 100)
        for i, learner in enumerate(agg["learners"]):
            profile = performance_profile(score_matrix(runs, learner, metric, agg["tests"]), taus, reps)
            profiles.setdefault(metric, {})[learner] = {k: v.tolist() for k, v in profile.items()}
            axes[0, c].plot(taus, profile["share"], color=f"C{i}", lw=1.3, label=LEARNER_LABELS[learner])
            axes[0, c].fill_between(taus, profile["low"], profile["high"], color=f"C{i}", alpha=0.15, lw=0)
        axes[0, c].set_xscale("log")
        axes[0, c].set_xlabel(f"tau: {METRIC_LABELS[metric]}")
        axes[0, c].set_ylabel("share of runs with score <= tau")
        axes[0, c].grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    return save(fig, figures / "performance_profiles"), profiles


def _ci(d: dict[str, Any], fmt: str = "{:.2f}") -> str:
    return f"{fmt.format(d['value'])} [{fmt.format(d['low'])}, {fmt.format(d['high'])}]"


def render_report(runs: Sequence[LearnerRun], agg: dict[str, Any], meta: dict[str, Any], figure_files: Sequence[str], out: Path) -> str:
    learners, tests = agg["learners"], agg["tests"]
    seeds = ", ".join(f"{LEARNER_LABELS[l]} {agg['seeds'][l]}" for l in learners)
    lines = [
        "# The paper's algorithm comparison (section V-B, Figs. 2-3)",
        "",
        f"{len(runs)} runs ({seeds} seeds per test); episodes per run: {meta['train_episodes']}, "
        f"{meta['budget_fraction']:.3%} of the paper's 2M. Each final policy evaluated on {meta['episodes']} paired "
        f"episodes of its own env (seeds {EVAL_SEED}...). Aggregates over seeds: IQM with 95% stratified-bootstrap CIs, "
        f"P(row better than column) over seeds, averaged over tests ({meta['reps']} bootstrap replicates).",
        "",
        "## Verdicts",
        "",
        "A metric supports a claim where every comparison it makes has the lower IQM over seeds and a probability of "
        "improvement above 1/2; a claim reproduces only if every metric supports it, and does not if none does.",
        "",
        "| claim | verdict | " + " | ".join(METRIC_LABELS[m] for m in METRICS) + " |",
        "|---|---|" + "---|" * len(METRICS),
    ]
    for c in agg["claims"]:
        cells = [("yes" if c["support"][m] else "no") if m in c["support"] else "-" for m in METRICS]
        lines.append(f"| {c['claim']} | **{c['verdict']}** | " + " | ".join(cells) + " |")
    for metric in METRICS:
        lines += ["", f"## {METRIC_LABELS[metric]}", "", "IQM over seeds [95% CI]:", ""]
        cols = tests + ([] if metric == "negated_training_reward" else ["all"])
        lines.append("| learner | " + " | ".join(TEST_LABELS.get(t, "all tests") for t in cols) + " |")
        lines.append("|---|" + "---:|" * len(cols))
        for learner in learners:
            lines.append(f"| {LEARNER_LABELS[learner]} | " + " | ".join(_ci(agg["iqm"][learner][metric][t]) for t in cols) + " |")
        if metric in EVAL_METRICS and agg.get("predefined"):
            cells = [f"{agg['predefined'][t][metric]:.2f}" if t in agg["predefined"] else "-" for t in cols]
            lines.append("| predefined path (one evaluation; not aggregated) | " + " | ".join(cells) + " |")
        last = cols[-1]
        lines += ["", f"P(row better than column), {TEST_LABELS.get(last, 'over all tests')} [95% CI]:", ""]
        lines.append("| | " + " | ".join(LEARNER_LABELS[l] for l in learners) + " |")
        lines.append("|---|" + "---:|" * len(learners))
        for a in learners:
            cells = ["-" if a == b else _ci(agg["poi"][f"{a}>{b}"][metric][last]) for b in learners]
            lines.append(f"| {LEARNER_LABELS[a]} | " + " | ".join(cells) + " |")
    lines += ["", "## Figures", ""]
    lines += [f"![{Path(f).stem}]({Path(f).relative_to(out)})" for f in figure_files if f.endswith(".png")]
    lines += ["", "Per-run scores: `scores.csv`; everything: `summary.json`.", ""]
    return "\n".join(lines)


def compare_learners(
    paths: Sequence[str | Path],
    out: Path,
    episodes: int = 1000,
    reps: int = 2000,
    progress: Callable[[str], None] = lambda message: None,
) -> dict[str, Any]:
    """Score, aggregate and report the runs under ``paths`` into ``out`` (an existing folder)."""
    from experiments.reporting import write_json

    runs = find_runs(paths)
    start = time.perf_counter()
    for i, run in enumerate(runs, 1):
        read_curves(run)
        evaluate_run(run, episodes)
        progress(f"[{i}/{len(runs)}] {run.name}: {LEARNER_LABELS[run.learner]}, {run.test}, seed {run.seed}: "
                 f"steady IQM {run.scores['steady_pooled_iqm_m']:.2f} m ({time.perf_counter() - start:.0f} s)")
    agg = aggregate(runs, reps=reps)
    agg["predefined"] = predefined_scores(runs, episodes)
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    files = plot_curves(runs, agg, figures, "episode") + plot_curves(runs, agg, figures, "elapsed_s")
    profile_files, profiles = plot_profiles(runs, agg, figures, reps)
    files += profile_files
    train_episodes = sorted({int(r.curves["episode"][-1]) for r in runs})
    meta = {
        "episodes": episodes, "reps": reps, "train_episodes": ", ".join(map(str, train_episodes)),
        "budget_fraction": max(train_episodes) / 2_000_000,
    }
    write_scores_csv(runs, out / "scores.csv")
    (out / "report.md").write_text(render_report(runs, agg, meta, files, out), encoding="utf-8")
    summary = {**agg, "meta": meta, "profiles": profiles,
               "runs": [{"name": r.name, "learner": r.learner, "test": r.test, "seed": r.seed, "scores": r.scores} for r in runs]}
    write_json(out / "summary.json", summary)
    return summary
