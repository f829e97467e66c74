"""``rostrack reproduce``: the shipped policies and the baselines under the paper's protocol.

What it runs (``runs/reproduce/`` by default; minutes on 2 CPU cores):

1. **Test 2b at 15 m** (section V-D, Fig. 7): SAC(a) and SAC(c) (small budget), SAC(a) trained
   for 30 min with the ``fast`` profile, the predefined path and the public code's reference orbit
   on the same ``episodes`` (100) episodes; IQM over steps 1-75, 3-75 and 126-200, change and
   probability of improvement against the predefined path and against the reference orbit (the
   controller the paper's predefined-path curves were flown with).
2. **200 m depth** (section V-C): the SAC(a) trained at 200 m, the 15 m SAC(a) moved to 200 m,
   and the predefined path (whose radius follows sqrt(2) x depth).
3. **Path shape**: loop radius and centre offset in steady state (steps 126-200) per policy and
   depth; the depth adaptation claim is "the 200 m agent flies a larger loop" (Fig. 6).
4. **Loop-radius study** (Fig. 5): ``studies.loop_radius_study`` at 200 m, 30 vs 300 LS points.
5. **Figures**: training curves of the shipped runs (Figs. 2-3), trajectories (Figs. 4, 6), the
   loop-radius study (Fig. 5), error per step (Fig. 7); PNG and SVG in ``figures/``.
6. ``report.md`` with the tables, the paper's claims beside the measured numbers, and
   ``summary.json`` with everything. Every comparison behind a claim (a learned policy against a
   yardstick over a window) is computed on the paper's ``episodes`` and on ``large_episodes``
   (1000) paired episodes, each under both IQM definitions and three probabilities of
   improvement (``experiments.metrics.comparison_intervals``); a claim's verdict is the one all
   its readings give (both sets x the two IQMs, or x the three PoIs), else "depends on the
   metric", with the table beside it.
7. **Beyond the paper** (``experiments.beyond``, ``beyond_episodes`` paired episodes, 1000 by
   default): moving targets with one tracker and teams of trackers, classical paths against the
   shipped learned planners.

``--retrain`` first trains every shipped policy again from its recorded config (seed, episodes)
into ``<out>/retrain/<name>/`` (in parallel, one process per run) and evaluates those instead.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from experiments.config import EVAL_SEED, STEADY_STEPS
from experiments.errors import UserError
from experiments.policies import SHIPPED_DIR


@dataclass(frozen=True)
class Shipped:
    name: str  # folder under experiments/checkpoints/
    config: str  # the shipped config it was trained with (experiments/configs/<config>.toml)
    label: str


SHIPPED = (
    Shipped("saca-test2b-15m", "small_test2b_saca", "SAC(a), Test 2b, 15 m"),
    Shipped("sacc-test2b-15m", "small_test2b_sacc", "SAC(c), Test 2b, 15 m"),
    Shipped("saca-depth200", "small_depth200_saca", "SAC(a), Test 2b, 200 m"),
    Shipped("saca-test2b-15m-fast", "fast", "SAC(a), Test 2b, 15 m, `fast` profile, 30 min"),
)
SHIP_FILES = ("config.toml", "provenance.json", "metrics.jsonl", "checkpoints/final.pt", "eval/summary.json", "eval/report.md")

REPORT_MARKER = ".rostrack-reproduce"  # marks a folder `reproduce` wrote, which a later run may replace
# What the report does not test, said in the report itself.
ALGORITHM_COMPARISON_NOT_RUN = (
    "the algorithm comparison (section V-B, Figs. 2-3: SAC(a) outperforms DDPG and TD3; SAC(c) best on Test 2b): "
    "it needs the 60 runs of `rostrack sweep algorithm_comparison --grid algo.preset=ddpg,td3,sacc,saca "
    "--grid env.preset=test1,test2a,test2b --seeds 1..5 --out-dir runs/algocmp` (about 45 min on 2 cores); "
    "`--learner-runs runs/algocmp` adds their verdicts here. Measured verdicts: docs/reproduction.md, \"Algorithm comparison\""
)
NOT_TESTED = (
    "the paper's training budget: the shipped policies trained for minutes on 2 CPU cores (their TRAINED.md "
    "gives episodes and wall time), against the paper's 2M episodes; a gap to the paper can be the budget",
    "the sea trials (section VI)",
)

# The paper's numbers (section V-D, V-C) that the report checks.
PAPER = {
    "early_relative_change": -0.17,  # SAC(a) vs predefined, IQM at the beginning of the trial
    "early_poi": 0.61,
    "depth_error_threshold_m": 0.16,  # "maintained below the 0.16 m threshold" (section V-C)
}


# --------------------------------------------------------------------------- shipping
def ship_run(run_dir: str | Path, name: str, overwrite: bool = False) -> Path:
    """Copy the parts of a finished run folder that evaluation needs into ``experiments/checkpoints/<name>/``.

    The run is checked first (``training.check_finished_run``: provenance says it finished and
    agrees with config.toml and final.pt). The copy is made in a hidden ``.<name>.tmp-<pid>``
    folder (which ``shipped_policies`` ignores) and renamed into place, so a shipped policy is
    complete or absent, never half-copied."""
    import os

    from experiments import training

    run_dir = Path(run_dir)
    training.check_finished_run(run_dir)
    dest = SHIPPED_DIR / name
    if dest.exists() and not overwrite:
        raise UserError(f"shipped policy {dest} already exists; pass --overwrite")
    tmp, old = SHIPPED_DIR / f".{name}.tmp-{os.getpid()}", SHIPPED_DIR / f".{name}.old-{os.getpid()}"
    try:
        for rel in SHIP_FILES:
            src = run_dir / rel
            if src.is_file():
                (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(src, tmp / rel)
        (tmp / "TRAINED.md").write_text(_trained_md(tmp, name), encoding="utf-8")
        if dest.exists():
            os.replace(dest, old)
            try:
                os.replace(tmp, dest)
            except OSError:
                os.replace(old, dest)
                raise
        else:
            os.replace(tmp, dest)
    finally:
        for leftover in (tmp, old):
            if leftover.exists():
                shutil.rmtree(leftover)
    return dest


def _trained_md(dest: Path, name: str) -> str:
    import json

    prov = json.loads((dest / "provenance.json").read_text()) if (dest / "provenance.json").is_file() else {}
    lines = [
        f"# {name}",
        "",
        "Trained by `rostrack train`; evaluate with `rostrack evaluate " + name + "`.",
        "",
        f"- command: `{prov.get('command', '?')}`",
        f"- algorithm: {prov.get('algorithm', '?')}, seed {prov.get('seed', '?')}",
        f"- episodes: {prov.get('episodes', '?')} ({prov.get('env_steps', '?')} env steps, {prov.get('gradient_steps', '?')} gradient steps)",
        f"- stopped by: {prov.get('stopped_by', 'episodes')}",
        f"- wall time: {prov.get('wall_s', '?')} s on {prov.get('host', '?')}, torch threads {prov.get('torch_threads', '?')}",
        f"- finished: {prov.get('finished_at', '?')}, started from git commit {prov.get('git_commit', '?')}",
        f"- versions: {prov.get('versions', '?')}",
        "",
        "Files: `config.toml` (the resolved run config), `checkpoints/final.pt` (weights, no replay buffer),",
        "`metrics.jsonl` (training curves), `eval/` (the final evaluation of `rostrack train`).",
        "",
    ]
    return "\n".join(lines)


# --------------------------------------------------------------------------- the job
def _progress_default(message: str) -> None:
    print(message, flush=True)


def _retrain(out: Path, workers: int | None, progress: Callable[[str], None]) -> dict[str, str]:
    import os

    from experiments.config import load_config
    from experiments.sweep import run_in_processes

    jobs = []
    for s in SHIPPED:
        shipped_cfg = SHIPPED_DIR / s.name / "config.toml"
        config = str(shipped_cfg) if shipped_cfg.is_file() else s.config
        load_config(config)  # validate now
        jobs.append((s.name, config, [f"run.name={s.name}"]))
    workers = workers or max(1, min(len(jobs), os.cpu_count() or 1))
    progress(f"retraining {len(jobs)} policies with {workers} workers into {out / 'retrain'}")
    results = run_in_processes(jobs, str(out / "retrain"), True, workers, progress)
    failed = [(name, res["error"]) for (name, _, _), res in zip(jobs, results) if not res["ok"]]
    if failed:
        raise UserError("retraining failed: " + "; ".join(f"{name}: {error}" for name, error in failed))
    return {name: res["run_dir"] for (name, _, _), res in zip(jobs, results)}


def reproduce(
    out: str | Path = "runs/reproduce",
    episodes: int = 100,
    overwrite: bool = False,
    retrain: bool = False,
    reps: int = 2000,
    study_episodes: int | None = None,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
    seed: int = EVAL_SEED,
    beyond_episodes: int = 1000,
    large_episodes: int = 1000,
    learner_runs: str | Path | None = None,
) -> str:
    """Run the main job into ``out`` and return report.md's text (module docstring).

    ``large_episodes``: the paired episodes of the large evaluation set on which every comparison
    is also made (seeds ``seed .. seed + large_episodes - 1``; the paper's ``episodes`` are its
    first ones). At least 1000 for the report's verdicts; smaller only to test the job quickly.
    ``learner_runs``: the folder of an ``algorithm_comparison`` sweep; its runs are compared
    (``experiments.learner_comparison``, each on ``large_episodes`` episodes) into ``learners/``
    and its claims join the report's.
    """
    from experiments import metrics, plots, reporting, studies, training
    from experiments.compare import env_differences, run_protocol
    from experiments.evaluation import orbit_stats, save_result, summarize
    from experiments.learners import learner_config
    from experiments.paths import prepare_output_dir
    from experiments.policies import resolve_policy

    if isinstance(large_episodes, bool) or not isinstance(large_episodes, int) or large_episodes < 1:
        raise UserError(f"large_episodes={large_episodes!r} is invalid; allowed: an integer >= 1 (1000 for the report's verdicts)")
    if learner_runs is not None:
        from experiments.learner_comparison import find_runs

        find_runs([learner_runs])  # a wrong folder is refused now, not after the rest of the job
    progress = progress or _progress_default
    start = time.perf_counter()
    if (Path(out) / REPORT_MARKER).is_file():
        overwrite = True  # our own previous report: the main job can simply be run again
    out = prepare_output_dir(out, overwrite=overwrite, what="report folder")
    (out / REPORT_MARKER).write_text("a rostrack reproduce report folder: the next run replaces it\n", encoding="utf-8")
    figures = out / "figures"
    if retrain:
        sources = _retrain(out, workers, progress)
    else:
        missing = [s.name for s in SHIPPED if not (SHIPPED_DIR / s.name / "config.toml").is_file()]
        if missing:
            raise UserError(
                f"shipped policies missing in {SHIPPED_DIR}: {', '.join(missing)}; run `rostrack reproduce --retrain` to train them"
            )
        sources = {s.name: s.name for s in SHIPPED}
    specs = {name: resolve_policy(src) for name, src in sources.items()}
    for name, spec in specs.items():
        spec.name = name
    labels = {s.name: s.label for s in SHIPPED}
    saca15, sacc15, saca200, fast15 = (specs[s.name] for s in SHIPPED)
    report: dict[str, Any] = {"episodes": episodes, "large_episodes": large_episodes, "seed": seed, "retrain": retrain, "sources": sources}

    # 1. Test 2b, 15 m
    env15 = saca15.env_config
    base = [resolve_policy("predefined"), resolve_policy("reference-orbit")]
    res15 = run_protocol([saca15, sacc15, fast15, *base], env15, episodes, 200, seed, record=True, progress=progress)
    sum15 = summarize(res15, reference="predefined", reps=reps)
    sum15_orbit = summarize(res15, reference="reference-orbit", reps=reps)
    # 2. 200 m
    env200 = saca200.env_config
    moved = resolve_policy(sources[SHIPPED[0].name])
    moved.name = f"{SHIPPED[0].name}@200m"
    res200 = run_protocol([saca200, moved, resolve_policy("predefined")], env200, episodes, 200, seed, record=True, progress=progress)
    sum200 = summarize(res200, reference="predefined", reps=reps)
    report["test2b_15m"] = sum15
    report["test2b_15m_vs_reference_orbit"] = sum15_orbit
    report["depth_200m"] = sum200
    # the claims' comparisons again on the large set (the policies they name, nothing recorded)
    large_start = time.perf_counter()
    large15 = run_protocol([saca15, fast15, *base], env15, large_episodes, 200, seed, record=0, progress=progress)
    large200 = run_protocol([saca200], env200, large_episodes, 200, seed, record=0, progress=progress)
    sets = {
        "paper": {r.name: r.errors for r in res15},
        "large": {r.name: r.errors for r in large15},
    }
    report["comparisons"] = comparisons(sets, _claim_pairs(), {"paper": reps, "large": min(reps, LARGE_SET_REPS)})
    report["steady_200m"] = {
        label: _iqms(metrics.window(results[0].errors, *STEADY_STEPS))
        for label, results in (("paper", [r for r in res200 if r.name == saca200.name]), ("large", large200))
    }
    report["large_set_wall_s"] = time.perf_counter() - large_start
    progress(f"large set ({large_episodes} episodes) evaluated and compared in {report['large_set_wall_s']:.0f} s")
    report["env_differences"] = {s.name: env_differences(s, env15) for s in (saca15, sacc15, fast15)}
    for res in res15:
        save_result(res, out / "errors" / "test2b_15m")
    for res in res200:
        save_result(res, out / "errors" / "depth_200m")
    # 3. path shape in steady state
    shapes = {}
    for tag, results in (("15 m", res15), ("200 m", res200)):
        for res in results:
            st = orbit_stats(res.trajectories, *STEADY_STEPS)
            shapes[f"{res.name} at {tag}"] = {k: v for k, v in st.items() if k != "per_episode"}
    report["orbits"] = shapes
    # 4. loop-radius study
    study_eps = study_episodes or min(episodes, 50)
    progress(f"loop-radius study: {len(studies.DEFAULT_RADII_M)} radii x 2 windows x {study_eps} episodes x 600 steps")
    study = studies.loop_radius_study(episodes=study_eps, base_config=env200.replace(depth_m=200.0))
    report["loop_radius"] = study.as_dict()
    # 5. figures
    figs: dict[str, list[str]] = {}
    curves = {}
    windows = (1000, 100)
    for s in SHIPPED:
        folder = Path(specs[s.name].source).parent.parent
        try:
            _, data, run_cfg = training.read_metrics(folder)
        except UserError:
            continue
        curves[s.name] = data
        if run_cfg is not None:
            learner_cfg = learner_config(run_cfg)
            windows = (learner_cfg.reward_window, learner_cfg.error_window)
    if curves:
        groups = {"Test 2b, 15 m": [n for n in (SHIPPED[0].name, SHIPPED[1].name, SHIPPED[3].name) if n in curves], "Test 2b, 200 m": [n for n in (SHIPPED[2].name,) if n in curves]}
        groups = {k: v for k, v in groups.items() if v}
        figs["training"] = plots.training_curves(curves, figures / "fig2_3_training_curves", *windows, groups=groups)
    figs["trajectories"] = plots.trajectories(
        {f"{r.name}: error {r.errors[0, -1]:.2f} m at step 200": r.trajectories for r in res15[:4]}, figures / "fig4_trajectories"
    )
    figs["loop_radius"] = plots.loop_radius(study, figures / "fig5_loop_radius")
    by_name15 = {r.name: r for r in res15}
    by_name200 = {r.name: r for r in res200}
    figs["depth"] = plots.trajectories(
        {
            f"{SHIPPED[0].name} at 15 m": by_name15[SHIPPED[0].name].trajectories,
            f"{SHIPPED[2].name} at 200 m": by_name200[SHIPPED[2].name].trajectories,
            "predefined at 200 m": by_name200["predefined"].trajectories,
        },
        figures / "fig6_depth_trajectories", share_axes=True,
    )
    figs["errors_15m"] = plots.error_per_step(
        {r.name: r.errors for r in res15}, figures / "fig7_error_per_step",
        title=f"Test 2b, 15 m depth: {episodes} paired episodes",
    )
    figs["errors_200m"] = plots.error_per_step({r.name: r.errors for r in res200}, figures / "fig7b_error_per_step_200m", title=f"200 m depth: {episodes} paired episodes")
    report["figures"] = figs
    report["claims"] = claims(report["comparisons"], report["steady_200m"], shapes, study, {"paper": episodes, "large": large_episodes})
    if learner_runs is not None:
        from experiments.learner_comparison import claim_rows, compare_learners

        progress(f"algorithm comparison: the runs in {learner_runs}")
        learners = compare_learners([learner_runs], out / "learners", episodes=large_episodes, reps=min(reps, LARGE_SET_REPS), progress=progress)
        report["algorithm_comparison"] = {"runs": str(learner_runs), "claims": learners["claims"], "meta": learners["meta"]}
        report["claims"] += claim_rows(learners)
    beyond_text = ""
    if beyond_episodes:
        from experiments.beyond import beyond_the_paper

        beyond_text, report["beyond_the_paper"] = beyond_the_paper(out, beyond_episodes, progress)
    report["wall_s"] = time.perf_counter() - start
    reporting.write_json(out / "summary.json", report)
    text = render_report(report, out, labels, study) + ("\n" + beyond_text if beyond_text else "")
    (out / "report.md").write_text(text, encoding="utf-8")
    progress(f"wrote {out / 'report.md'} in {report['wall_s']:.0f} s")
    return text


# --------------------------------------------------------------------------- claims
SETS = ("paper", "large")  # the paper's episodes and the large paired set (report["comparisons"])
YARDSTICKS = (  # name in the claims, policy, the windows its claims are made on
    ("the predefined path", "predefined", ("steps 1-75", "steps 3-75", "steps 126-200")),
    ("the public code's predefined-path controller (reference-orbit)", "reference-orbit", ("steps 3-75",)),
)
DEPENDS = "depends on the metric"
# Bootstrap replicates of the large set's CIs (the paper's set keeps ``reps``, 2000): at 1000
# episodes the intervals are about a third as wide as at 100, and 500 replicates leave 12 in each
# 2.5% tail. With 2000 the large set's part of `rostrack reproduce` took 542 s on 2 shared cores,
# with 500 about 2 minutes (docs/reproduction.md, "Verdict rule").
LARGE_SET_REPS = 500


def _claim_pairs() -> list[tuple[str, str, str]]:
    """(policy, yardstick, window) of every comparison a claim is made on."""
    saca, fast = SHIPPED[0].name, SHIPPED[3].name
    return [(policy, yardstick, window) for policy in (saca, fast) for _, yardstick, windows in YARDSTICKS for window in windows]


def _iqms(errors: Any) -> dict[str, float]:
    """The two IQM definitions of a window ``[episodes, steps]`` (metres)."""
    from experiments import metrics

    return {"pooled IQM": metrics.iqm(errors), "mean of per-step IQMs": float(metrics.iqm(errors, axis=0).mean())}


def comparisons(sets: dict[str, dict[str, Any]], pairs: list[tuple[str, str, str]], reps: dict[str, int]) -> list[dict[str, Any]]:
    """Each (policy, yardstick, window) of ``pairs`` on each set of ``sets`` (label to
    ``{policy: errors [episodes, 200]}``) under the five metrics of
    ``metrics.comparison_intervals`` (``reps[label]`` bootstrap replicates), with the direction all
    five agree on (``metrics.direction_verdict``)."""
    from experiments import metrics
    from experiments.evaluation import WINDOWS

    out = []
    for policy, yardstick, window in pairs:
        first, last = WINDOWS[window]
        entry: dict[str, Any] = {"policy": policy, "yardstick": yardstick, "window": window, "sets": {}}
        for label, errors in sets.items():
            a, b = metrics.window(errors[policy], first, last), metrics.window(errors[yardstick], first, last)
            intervals = metrics.comparison_intervals(a, b, reps=reps[label])
            entry["sets"][label] = {
                "episodes": int(a.shape[0]),
                "bootstrap_reps": reps[label],
                "metrics": {name: interval.as_dict() for name, interval in intervals.items()},
                "direction": metrics.direction_verdict({name: i.value for name, i in intervals.items()}),
            }
        out.append(entry)
    return out


def _fmt(d: dict | None, pct: bool = False) -> str:
    if not d:
        return "n/a"
    f = (lambda v: f"{100 * v:+.1f}%") if pct else (lambda v: f"{v:.2f}")
    return f"{f(d['value'])} [{f(d['low'])}, {f(d['high'])}]"


def _early_change_verdict(rel: dict | None) -> str:
    if not rel:
        return "n/a"
    if rel["high"] < 0:
        if rel["low"] <= PAPER["early_relative_change"] <= rel["high"]:
            return "reproduces (-17% inside our CI)"
        if rel["high"] < PAPER["early_relative_change"]:
            return f"reproduces: lower than the paper's -17% (ours {100 * rel['value']:+.1f}%)"
        return f"reproduces the direction (lower); paper -17%, ours {100 * rel['value']:+.1f}%"
    if rel["low"] > 0:
        return f"does not reproduce: SAC(a) is {100 * rel['value']:+.1f}% against the paper's -17%"
    return "inconclusive: CI spans 0 (paper -17%)"


def _poi_verdict(poi: dict | None) -> str:
    if not poi:
        return "n/a"
    if poi["low"] <= PAPER["early_poi"] <= poi["high"]:
        return "reproduces (0.61 inside our CI)"
    if poi["low"] > PAPER["early_poi"]:
        return f"reproduces: above the paper's 0.61 (ours {poi['value']:.2f})"
    if poi["low"] > 0.5:
        return f"SAC(a) better (PoI > 0.5) but {poi['value']:.2f} vs 0.61"
    return f"does not reproduce: PoI {poi['value']:.2f} (0.61 in the paper)"


def _steady_verdict(rel: dict | None) -> str:
    if not rel:
        return "n/a"
    if abs(rel["value"]) <= 0.25:
        return f"reproduces: within 25% of the predefined path ({100 * rel['value']:+.1f}%)"
    return f"does not reproduce: {100 * rel['value']:+.1f}% against the predefined path"


def agreed_verdict(readings: dict[str, str]) -> str:
    """One claim's verdict from its verdict under each reading (``"<metric>, <n> episodes"`` to
    a verdict). Where every reading gives the same ``verdict_class``, the first reading's verdict
    (the paper's episodes, pooled IQM or per-step PoI) with the number of readings that agree;
    otherwise "depends on the metric", naming each reading's class."""
    classes = {label: verdict_class(verdict) for label, verdict in readings.items()}
    if len(set(classes.values())) == 1:
        first = next(iter(readings.values()))
        return f"{first}; the same under all {len(readings)} readings (metrics x episode sets)" if len(readings) > 1 else first
    return f"{DEPENDS}: " + "; ".join(f"{label}: {cls}" for label, cls in classes.items())


def _readings(entry: dict, names: tuple[str, ...], verdict: Callable[[dict], str], sizes: dict[str, int]) -> dict[str, str]:
    return {f"{name}, {sizes[label]} episodes": verdict(entry["sets"][label]["metrics"][name]) for label in SETS for name in names}


def _measured(entry: dict, name: str, pct: bool, sizes: dict[str, int]) -> str:
    return "; ".join(f"{_fmt(entry['sets'][label]['metrics'][name], pct)} ({sizes[label]} ep.)" for label in SETS)


def claims(comparisons: list[dict], steady_200m: dict[str, dict[str, float]], shapes: dict, study: Any, sizes: dict[str, int]) -> list[dict[str, str]]:
    """The paper's claims with our measurements. The early-episode claims are checked against our
    predefined path and against the public code's controller that flew the paper's
    predefined-path curves (reference-orbit). Each comparison claim is judged under every reading
    of ``comparisons`` (two IQM changes or three PoIs, on the paper's and on the large episode
    set; ``sizes`` gives their episodes) and holds only where all agree (``agreed_verdict``)."""
    from experiments import metrics

    saca, _, saca200, fast = (s.name for s in SHIPPED)
    found = {(c["policy"], c["yardstick"], c["window"]): c for c in comparisons}
    out = []
    for policy, label in ((saca, "SAC(a)"), (fast, "SAC(a) `fast`")):
        for yardstick, name, windows in YARDSTICKS:
            for window in windows:
                entry = found[(policy, name, window)]
                if window == "steps 126-200":
                    readings = _readings(entry, metrics.CHANGE_METRICS, _steady_verdict, sizes)
                    out.append({"claim": f"steady state ({window}): {label} similar to {yardstick}", "paper": "similar", "measured": _measured(entry, "pooled IQM", True, sizes), "verdict": agreed_verdict(readings)})
                    continue
                readings = _readings(entry, metrics.CHANGE_METRICS, _early_change_verdict, sizes)
                out.append({"claim": f"{label} IQM error early in the episode is 17% lower than {yardstick} ({window})", "paper": "-17%", "measured": _measured(entry, "pooled IQM", True, sizes), "verdict": agreed_verdict(readings)})
                readings = _readings(entry, metrics.POI_METRICS, _poi_verdict, sizes)
                out.append({"claim": f"probability of improvement of {label} over {yardstick} is 0.61 ({window})", "paper": "0.61", "measured": _measured(entry, "PoI per step", False, sizes), "verdict": agreed_verdict(readings)})
    r15 = shapes.get(f"{saca} at 15 m", {}).get("radius_m")
    r200 = shapes.get(f"{saca200} at 200 m", {}).get("radius_m")
    if r15 is not None and r200 is not None:
        ratio = r200 / r15
        if ratio > 1.2:
            verdict = f"reproduces: the 200 m agent's loop is {ratio:.2f}x wider"
        elif ratio > 1.05:
            verdict = f"partly: the 200 m agent's loop is only {ratio:.2f}x wider ({100 * (ratio - 1):.0f}%)"
        else:
            verdict = f"does not reproduce: loop radius {r15:.0f} m at 15 m vs {r200:.0f} m at 200 m"
        out.append({"claim": "the agent trained at 200 m flies a larger loop than the one trained at 15 m (Fig. 6)", "paper": "larger radius", "measured": f"{r15:.0f} m (15 m agent) vs {r200:.0f} m (200 m agent), steady-state loop radius", "verdict": verdict})
    readings = {
        f"{name}, {sizes[label]} episodes": ("reproduces" if value < PAPER["depth_error_threshold_m"] else f"does not reproduce: {value:.2f} m")
        for label in SETS for name, value in steady_200m[label].items()
    }  # fmt: skip
    measured = "; ".join(f"IQM {steady_200m[label]['pooled IQM']:.2f} m ({sizes[label]} ep.)" for label in SETS)
    out.append({"claim": "the 200 m SAC(a) keeps the error below 0.16 m (section V-C)", "paper": "< 0.16 m", "measured": f"{measured}, steps 126-200", "verdict": agreed_verdict(readings)})
    b30, b300 = study.best_radius_m(30), study.best_radius_m(300)
    big30 = study.iqm_m[study.windows.index(30), -1] > 2 * study.iqm_m[study.windows.index(30)].min()
    out.append({
        "claim": "Fig. 5: with 30 LS points a too-large loop (> 200 m) is worse; with 300 points larger loops keep helping",
        "paper": "optimum near 200 m (30 pts)",
        "measured": f"best radius {b30:.0f} m with 30 points, {b300:.0f} m with 300 points",
        "verdict": "reproduces" if (b30 <= 300 and b300 > b30 and big30) else "differs (see the table)",
    })
    return out


def comparison_table(comparisons: list[dict]) -> str:
    """Markdown: every comparison on every episode set under the five metrics, with the direction
    they agree on (or "depends on the metric")."""
    from experiments import metrics

    head = "| policy | against | window | episodes | " + " | ".join(metrics.COMPARISON_METRICS) + " | all five say |"
    lines = [head, "|---|---|---|---:|" + "---:|" * len(metrics.COMPARISON_METRICS) + "---|"]
    for c in comparisons:
        for label in SETS:
            cell = c["sets"][label]
            values = [_fmt(cell["metrics"][m], pct=m in metrics.CHANGE_METRICS) for m in metrics.COMPARISON_METRICS]
            lines.append(f"| {c['policy']} | {c['yardstick']} | {c['window']} | {cell['episodes']} | " + " | ".join(values) + f" | {cell['direction']} |")
    return "\n".join(lines)


def verdict_class(verdict: str) -> str:
    """"reproduced", "partly", "not reproduced", "inconclusive", "depends on the metric" or "not
    tested" for one claim's verdict."""
    if verdict.startswith(DEPENDS):
        return DEPENDS
    if verdict.startswith(("reproduces the direction", "partly", "SAC(a) better")):
        return "partly"
    if verdict.startswith("reproduces"):
        return "reproduced"
    if verdict.startswith(("does not", "differs")):
        return "not reproduced"
    if verdict.startswith("inconclusive"):
        return "inconclusive"
    return "not tested"


def claim_lines(report: dict) -> list[str]:
    """One line per claim for the terminal: its verdict class and the claim."""
    return [f"{verdict_class(c['verdict'])}: {c['claim']} (paper {c['paper']}, measured {c['measured']})" for c in report["claims"]]


def render_report(report: dict, out: Path, labels: dict, study: Any) -> str:
    from experiments import reporting

    lines = [
        "# Reproduction of Masmitja et al., section V (range-only target localisation with RL)",
        "",
        f"Made by `rostrack reproduce{' --retrain' if report['retrain'] else ''} --episodes {report['episodes']} --large-episodes {report['large_episodes']}` in {report['wall_s']:.0f} s "
        f"({report['large_set_wall_s']:.0f} s of it for the large set). "
        "Policies: " + ", ".join(f"`{k}` ({labels.get(k, k)}; {v})" for k, v in report["sources"].items()) + ".",
        "",
        "Protocol (section V-D, Agarwal et al. 2021): every policy runs the same episodes (identical initial "
        "states and noise), 200 steps each, no reset at termination; the error is ||q_hat - q|| in metres; "
        "step t is the state after the t-th action. The LS needs 4 ranges, so steps 1-2 show the tracker-target "
        "distance for every policy: steps 3-75 is the early window without them.",
        "",
        "## The paper's claims beside ours",
        "",
        "| claim | paper | measured (95% CI) | verdict |",
        "|---|---|---|---|",
    ]
    for c in report["claims"]:
        lines.append(f"| {c['claim']} | {c['paper']} | {c['measured']} | {c['verdict']} |")
    lines += [
        "",
        f"Each comparison claim is judged on the paper's {report['episodes']} episodes and on {report['large_episodes']} "
        f"paired episodes (seeds {report['seed']}.., the first {report['episodes']} being the paper's), under both IQM "
        "definitions (pooled over episodes x steps; mean of the per-step IQMs) or all three probabilities of improvement "
        "(per step, unpaired, as rliable; per-episode RMSE over the window, unpaired; per episode, paired). It counts as "
        "reproduced only where every reading agrees; otherwise the verdict is \"depends on the metric\" and names each "
        "reading. Every comparison under all five metrics (change a / b - 1, P(lower error); 95% bootstrap CIs from "
        f"{report['comparisons'][0]['sets']['paper']['bootstrap_reps']} replicates on the paper's episodes and "
        f"{report['comparisons'][0]['sets']['large']['bootstrap_reps']} on the large set, drawn apart from the tables "
        "further down, so they may differ from those in the last digit):",
        "",
        comparison_table(report["comparisons"]),
        "",
        "How each verdict is computed and why some differ from the paper: "
        "[docs/reproduction.md](../../docs/reproduction.md) (in the repository). Not tested here:",
        "",
    ]
    not_tested = NOT_TESTED if "algorithm_comparison" in report else (ALGORITHM_COMPARISON_NOT_RUN, *NOT_TESTED)
    lines += [f"- {item}" for item in not_tested]
    if "algorithm_comparison" in report:
        lines += ["", f"The algorithm comparison's claims come from the runs in `{report['algorithm_comparison']['runs']}`; "
                  "its whole report (IQMs over seeds, probabilities of improvement, performance profiles, learning curves): "
                  "[learners/report.md](learners/report.md)."]
    lines += ["", "## Test 2b, 15 m depth (Fig. 7)", "", reporting.summary_tables(report["test2b_15m"])]
    lines.append(reporting.figure_links(report["figures"]["errors_15m"], out, "Error per step, learned policies against the predefined path and the public code's controller (reference-orbit) (Fig. 7)"))
    lines.append(reporting.figure_links(report["figures"]["trajectories"], out, "Episode 0 of each policy: tracker (blue dots), estimates (red squares), target (star) (Fig. 4)"))
    lines += ["## 200 m depth (section V-C)", "", reporting.summary_tables(report["depth_200m"])]
    lines.append(reporting.figure_links(report["figures"]["errors_200m"], out, "Error per step at 200 m depth"))
    lines += ["## Path shape in steady state (steps 126-200)", "", "| policy | loop radius (m) | centre offset from target (m) | mean distance to target (m) |", "|---|---:|---:|---:|"]
    for name, st in report["orbits"].items():
        lines.append(f"| {name} | {st['radius_m']:.0f} | {st['offset_m']:.0f} | {st['distance_m']:.0f} |")
    lines += ["", "IQM over episodes of per-episode values; the predefined path circles the current estimate at max(sqrt(2) x depth, 110 m).", ""]
    lines.append(reporting.figure_links(report["figures"]["depth"], out, "Agents trained at 15 m and 200 m, each at its depth (Fig. 6)"))
    lines += ["## Loop radius at 200 m depth (Fig. 5)", "", study.table(), "",
              f"A circle flown around the true target ({study.episodes} episodes per cell, error over the last {study.measure_steps} of {study.steps} steps).", ""]
    lines.append(reporting.figure_links(report["figures"]["loop_radius"], out, "Estimate error against loop radius, 30 and 300 LS points (Fig. 5)"))
    if "training" in report["figures"]:
        lines += ["## Training (Figs. 2-3)", ""]
        lines.append(reporting.figure_links(report["figures"]["training"], out, "Rolling episode reward (mean, SD band) and estimate error of the shipped runs (Figs. 2, 3)"))
    lines += ["Data: `summary.json` (everything above), `errors/<comparison>/errors_<policy>.npy` ([episodes, steps] metres).", ""]
    return "\n".join(lines)
