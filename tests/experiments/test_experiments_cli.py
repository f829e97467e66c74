"""The `rostrack` command line end to end, in subprocesses, on tiny budgets."""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from experiments.sweep import threads_per_worker

ENV = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy", "ROSTRACK_DEBUG": ""}
TINY_TRAIN = [
    "--set", "run.episodes=40", "--set", "algo.log_every_episodes=10", "--set", "algo.checkpoint_every_episodes=20",
    "--set", "algo.random_episodes=10", "--set", "algo.buffer_size=5000", "--set", "algo.batch_size=32",
    "--set", "algo.updates_per_round=2", "--set", "eval.episodes=4", "--set", "eval.bootstrap_reps=50",
]


def rostrack(*args, cwd, timeout=240):
    return subprocess.run(
        [sys.executable, "-m", "experiments.cli", *map(str, args)],
        cwd=cwd, env=ENV, capture_output=True, text=True, timeout=timeout,
    )


def assert_ok(proc):
    assert proc.returncode == 0, f"rc={proc.returncode}\nstdout:\n{proc.stdout}\nstderr:\n{proc.stderr}"


def assert_user_error(proc, *fragments):
    assert proc.returncode != 0, proc.stdout
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("rostrack") and "error:" in lines[0], lines[0]
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """One tiny training run shared by the end-to-end tests."""
    cwd = tmp_path_factory.mktemp("train")
    proc = rostrack("train", "quick", *TINY_TRAIN, "--quiet", cwd=cwd)
    assert_ok(proc)
    return cwd, cwd / "runs" / "quick"


# --------------------------------------------------------------------------- help
def test_help_is_fast_and_lazy(tmp_path):
    start = time.perf_counter()
    proc = rostrack("--help", cwd=tmp_path)
    assert_ok(proc)
    assert time.perf_counter() - start < 5
    for command in ("train", "evaluate", "compare", "render", "sweep", "bench", "reproduce", "plot", "ship", "configs"):
        assert command in proc.stdout
        assert_ok(rostrack(command, "--help", cwd=tmp_path))
    check = "import sys, experiments.cli as c; c.build_parser(); bad = [m for m in ('torch', 'matplotlib', 'rostrack_mpe') if m in sys.modules]; assert not bad, bad"
    assert subprocess.run([sys.executable, "-c", check], env=ENV).returncode == 0


def test_console_script_installed():
    script = Path(sys.executable).parent / "rostrack"
    assert script.exists()


# --------------------------------------------------------------------------- baselines
def test_evaluate_baseline_saves_errors(tmp_path):
    proc = rostrack("evaluate", "reference-orbit", "--episodes", 6, "--steps", 40, "--save-errors", "out/e.npy", "--bootstrap-reps", 50, cwd=tmp_path)
    assert_ok(proc)
    errors = np.load(tmp_path / "out" / "e.npy")
    assert errors.shape == (6, 40) and np.isfinite(errors).all()
    assert "steps 3-40" in proc.stdout and "change vs predefined" in proc.stdout


def test_evaluate_out_is_staged_and_a_failure_leaves_nothing(tmp_path):
    """`evaluate --out` writes its report like `compare`: into a hidden folder renamed into place,
    so a failed evaluation (a corrupt checkpoint) leaves no folder that blocks the retry."""
    bad = tmp_path / "badrun"
    (bad / "checkpoints").mkdir(parents=True)
    (bad / "config.toml").write_text((Path(__file__).resolve().parents[2] / "experiments" / "configs" / "quick.toml").read_text())
    (bad / "checkpoints" / "final.pt").write_bytes(b"this is not a torch file")
    args = ("--episodes", 2, "--steps", 5, "--bootstrap-reps", 20, "--out", "ev")
    proc = rostrack("evaluate", bad, *args, cwd=tmp_path)
    assert proc.returncode != 0 and "corrupt" in proc.stderr.strip().splitlines()[-1], proc.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["badrun"]  # neither --out nor a staging folder
    assert_ok(rostrack("evaluate", "predefined", *args, cwd=tmp_path))
    summary = json.loads((tmp_path / "ev" / "summary.json").read_text())
    assert all(Path(f).parent == Path("ev") for f in summary["files"]["error_per_step"])  # the final folder
    assert sorted(p.name for p in tmp_path.iterdir()) == ["badrun", "ev"]


def test_evaluate_json(tmp_path):
    proc = rostrack("evaluate", "predefined", "--episodes", 4, "--steps", 20, "--json", "--bootstrap-reps", 20, "--set", "env.depth_m=200", cwd=tmp_path)
    assert_ok(proc)
    data = json.loads(proc.stdout)
    assert data["env"]["depth_m"] == 200.0
    assert np.isfinite(data["policies"]["predefined"]["windows"]["steps 1-20"]["iqm_m"]["value"])


def test_compare_writes_report_and_figures(tmp_path):
    proc = rostrack("compare", "predefined", "reference-orbit", "straight", "--episodes", 6, "--steps", 80, "--bootstrap-reps", 50, "--out", "cmp", cwd=tmp_path)
    assert_ok(proc)
    out = tmp_path / "cmp"
    for name in ("report.md", "summary.json", "error_per_step.png", "error_per_step.svg", "trajectories.png", "trajectories.svg", "errors_straight.npy"):
        assert (out / name).is_file(), name
    summary = json.loads((out / "summary.json").read_text())
    for entry in summary["policies"].values():
        for win in entry["windows"].values():
            assert np.isfinite(win["iqm_m"]["value"])
    assert "P(lower error than predefined)" in (out / "report.md").read_text()
    # the same folder again: refused without --overwrite
    assert_user_error(rostrack("compare", "predefined", "--episodes", 2, "--steps", 5, "--out", "cmp", cwd=tmp_path), "already exists", "--overwrite")
    assert_ok(rostrack("compare", "predefined", "--episodes", 2, "--steps", 5, "--out", "cmp", "--overwrite", "--bootstrap-reps", 20, cwd=tmp_path))
    # Fig. 7 from the saved errors
    proc = rostrack("plot", "errors", "cmp", "--out", "figs/fig7", cwd=tmp_path)
    assert_ok(proc)
    assert (tmp_path / "figs" / "fig7.png").is_file() and (tmp_path / "figs" / "fig7.svg").is_file()


def test_compare_failure_leaves_nothing_that_blocks_the_retry(tmp_path):
    """A compare that fails midway (a corrupt checkpoint) removes its half-written report; the retry
    into the same --out then succeeds without --overwrite, and a failed --overwrite keeps the old report."""
    bad = tmp_path / "badrun"
    (bad / "checkpoints").mkdir(parents=True)
    (bad / "config.toml").write_text((Path(__file__).resolve().parents[2] / "experiments" / "configs" / "quick.toml").read_text())
    (bad / "checkpoints" / "final.pt").write_bytes(b"this is not a torch file")
    args = ("--episodes", 2, "--steps", 5, "--bootstrap-reps", 20, "--out", "cmp")
    def fails(proc):  # progress lines, then the one-line error
        assert proc.returncode != 0 and "Traceback" not in proc.stderr, proc.stderr
        last = proc.stderr.strip().splitlines()[-1]
        assert last.startswith("rostrack") and "error:" in last and "corrupt" in last, proc.stderr

    fails(rostrack("compare", "predefined", bad, *args, cwd=tmp_path))
    assert not (tmp_path / "cmp").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["badrun"]  # no staging folder left behind
    assert_ok(rostrack("compare", "predefined", *args, cwd=tmp_path))
    report = (tmp_path / "cmp" / "report.md").read_text()
    summary = json.loads((tmp_path / "cmp" / "summary.json").read_text())
    assert all(Path(f).parent == Path("cmp") for f in summary["files"]["error_per_step"])  # the final folder, not the staging one
    fails(rostrack("compare", "predefined", bad, *args, "--overwrite", cwd=tmp_path))
    assert (tmp_path / "cmp" / "report.md").read_text() == report
    assert sorted(p.name for p in tmp_path.iterdir()) == ["badrun", "cmp"]


def test_compare_names_and_protocol_source(tmp_path):
    proc = rostrack("compare", "predefined", "orbit=reference-orbit", "--steps", 6, "--bootstrap-reps", 20, "--out", "cmp", cwd=tmp_path)
    assert_ok(proc)
    summary = json.loads((tmp_path / "cmp" / "summary.json").read_text())
    assert list(summary["policies"]) == ["predefined", "orbit"]
    assert (tmp_path / "cmp" / "errors_orbit.npy").is_file()
    assert summary["protocol"]["episodes"] == {"value": 100, "from": "[eval] episodes"}
    assert summary["protocol"]["steps"] == {"value": 6, "from": "--steps"}
    assert "test2b" in summary["protocol"]["from"]
    assert "protocol: 100 episodes x 6 steps" in proc.stderr
    assert "Protocol: 100 episodes ([eval] episodes) x 6 steps (--steps)" in (tmp_path / "cmp" / "report.md").read_text()
    assert_user_error(rostrack("compare", "predefined", "predefined", "--out", "x", cwd=tmp_path), "unique", "NAME=PATH")
    assert_user_error(rostrack("compare", "bad name=predefined", "--out", "x", cwd=tmp_path), "NAME=PATH")
    assert not (tmp_path / "x").exists()


def test_render_gif(tmp_path):
    import imageio.v3 as iio

    proc = rostrack("render", "predefined", "--out", "video/ep.gif", "--steps", 12, "--size", 128, cwd=tmp_path)
    assert_ok(proc)
    frames = iio.imread(tmp_path / "video" / "ep.gif")
    assert frames.shape[0] == 13 and frames.shape[1:3] == (128, 128)


def test_plot_loop_radius(tmp_path):
    proc = rostrack("plot", "loop-radius", "--episodes", 2, "--radii", "150,600", "--out", "fig5", cwd=tmp_path)
    assert_ok(proc)
    assert (tmp_path / "fig5.png").is_file() and "30 LS points" in proc.stdout


def test_bench_quick(tmp_path):
    proc = rostrack("bench", "--quick", "--out", "bench.md", cwd=tmp_path)
    assert_ok(proc)
    assert "vector_env" in proc.stdout and "env-steps/s" in (tmp_path / "bench.md").read_text()


# --------------------------------------------------------------------------- training end to end
def test_train_writes_the_run_folder(trained):
    _, run = trained
    for rel in ("config.toml", "metrics.jsonl", "provenance.json", "checkpoints/final.pt", "eval/summary.json", "eval/report.md", "eval/errors_quick.npy"):
        assert (run / rel).is_file(), rel
    assert list(run.glob("events.out.tfevents.*")), "no TensorBoard events"
    prov = json.loads((run / "provenance.json").read_text())
    assert prov["episodes"] >= 40 and prov["seed"] == 1 and prov["wall_s"] > 0 and "rostrack train quick" in prov["command"]
    assert prov["stopped_by"] == "episodes"
    summary = json.loads((run / "eval" / "summary.json").read_text())
    assert np.isfinite(summary["policies"]["quick"]["windows"]["steps 1-75"]["iqm_m"]["value"])
    assert np.isfinite(np.load(run / "eval" / "errors_quick.npy")).all()


def test_trained_policy_evaluate_compare_render(trained):
    cwd, run = trained
    proc = rostrack("evaluate", run, "--episodes", 4, "--steps", 30, "--save-errors", "q.npy", "--bootstrap-reps", 20, cwd=cwd)
    assert_ok(proc)
    assert np.load(cwd / "q.npy").shape == (4, 30)
    proc = rostrack("evaluate", run / "checkpoints" / "final.pt", "--episodes", 2, "--steps", 10, "--bootstrap-reps", 20, cwd=cwd)
    assert_ok(proc)
    proc = rostrack("compare", run, "predefined", "--episodes", 4, "--steps", 30, "--bootstrap-reps", 20, "--out", "cmp", cwd=cwd)
    assert_ok(proc)
    assert (cwd / "cmp" / "report.md").is_file() and (cwd / "cmp" / "errors_quick.npy").is_file()
    proc = rostrack("render", run, "--out", "q.gif", "--steps", 8, "--size", 96, cwd=cwd)
    assert_ok(proc)
    assert (cwd / "q.gif").stat().st_size > 0
    proc = rostrack("plot", "training", run, "--out", "curves", cwd=cwd)
    assert_ok(proc)
    assert (cwd / "curves.png").is_file()


def test_compare_two_checkpoints_of_one_run(trained, tmp_path):
    """Two checkpoints of one run (and two `bench learn`-style snapshots beside one config.toml) are
    named RUN-STEM; NAME=PATH names one; the protocol comes from the first learned policy's config,
    which the output says, and another learned policy whose config disagrees is named."""
    _, run = trained
    final = run / "checkpoints" / "final.pt"
    early = sorted((run / "checkpoints").glob("checkpoint_*.pt"))[0]
    proc = rostrack("compare", final, early, "--steps", 8, "--bootstrap-reps", 20, "--reference", "none", "--out", "cmp", cwd=tmp_path)
    assert_ok(proc)
    summary = json.loads((tmp_path / "cmp" / "summary.json").read_text())
    assert list(summary["policies"]) == ["quick-final", f"quick-{early.stem}"]
    assert summary["protocol"]["episodes"] == {"value": 4, "from": "[eval] episodes"}  # TINY_TRAIN's eval.episodes
    assert "first learned policy `quick-final`" in summary["protocol"]["from"] and str(run / "config.toml") in summary["protocol"]["from"]
    assert "[eval] from the training config of the first learned policy" in proc.stderr
    # snapshots beside one config.toml, as `bench learn --save-dir` writes them; one named on the command line
    snaps = tmp_path / "snaps"
    snaps.mkdir()
    config = (run / "config.toml").read_text()
    (snaps / "config.toml").write_text(config)
    for stem in ("sac-1min", "sac-2min"):
        (snaps / f"{stem}.pt").write_bytes(final.read_bytes())
    proc = rostrack("compare", snaps / "sac-1min.pt", snaps / "sac-2min.pt", f"early={early}", "--steps", 6, "--bootstrap-reps", 20, "--out", "snap", cwd=tmp_path)
    assert_ok(proc)
    summary = json.loads((tmp_path / "snap" / "summary.json").read_text())
    assert list(summary["policies"]) == ["quick-sac-1min", "quick-sac-2min", "early", "predefined"]
    # another learned policy whose [eval] would have chosen another protocol is named
    other = tmp_path / "other"
    (other / "checkpoints").mkdir(parents=True)
    head, sep, tail = config.partition("[eval]")
    assert sep and "episodes = 4" in tail
    (other / "config.toml").write_text(head + sep + tail.replace("episodes = 4", "episodes = 3", 1))
    (other / "checkpoints" / "final.pt").write_bytes(final.read_bytes())
    proc = rostrack("compare", final, f"other={other}", "--steps", 6, "--bootstrap-reps", 20, "--out", "notes", cwd=tmp_path)
    assert_ok(proc)
    assert "`other`'s own config" in proc.stderr and "3 episodes x" in proc.stderr
    assert "`other`'s own config" in (tmp_path / "notes" / "report.md").read_text()


def test_train_refuses_existing_run_folder(trained):
    cwd, _ = trained
    assert_user_error(rostrack("train", "quick", *TINY_TRAIN, "--quiet", cwd=cwd), "run folder runs/quick already exists", "--overwrite", "--resume")


def test_train_resume_of_a_finished_run(trained):
    cwd, run = trained
    proc = rostrack("train", "quick", *TINY_TRAIN, "--quiet", "--resume", cwd=cwd)
    assert_ok(proc)
    assert_user_error(rostrack("train", "quick", *TINY_TRAIN, "--set", "algo.seed=9", "--quiet", "--resume", cwd=cwd), "different config")


def test_train_stops_at_its_wall_time_budget(tmp_path):
    # 1 ms of budget: training stops within its first env steps, then writes the final checkpoint.
    proc = rostrack("train", "quick", *TINY_TRAIN, "--set", "run.episodes=100000", "--set", "run.max_minutes=0.00002", "--quiet", cwd=tmp_path)
    assert_ok(proc)
    prov = json.loads((tmp_path / "runs" / "quick" / "provenance.json").read_text())
    assert prov["stopped_by"] == "wall-time budget" and prov["episodes"] < 100
    assert (tmp_path / "runs" / "quick" / "checkpoints" / "final.pt").is_file()


def test_sweep_process_pool(tmp_path):
    proc = rostrack("sweep", "quick", "--seeds", "1..2", *TINY_TRAIN, "--set", "run.episodes=20", "--workers", 2, "--backend", "process", cwd=tmp_path, timeout=300)
    assert_ok(proc)
    for seed in (1, 2):
        assert (tmp_path / "runs" / f"quick-s{seed}" / "checkpoints" / "final.pt").is_file()
    assert (tmp_path / "runs" / "quick-sweep" / "sweep.md").is_file()
    # The two workers share the cores: each runs its kernels on its share of them, not on all.
    runs = json.loads((tmp_path / "runs" / "quick-sweep" / "sweep.json").read_text())["runs"]
    assert [run["kernel_threads"] for run in runs] == [threads_per_worker(2)] * 2
    dry = rostrack("sweep", "quick", "--seeds", "1,2", "--grid", "algo.alpha=0.05,0.1", "--dry-run", cwd=tmp_path)
    assert_ok(dry)
    assert "4 runs" in dry.stdout and "quick-alpha0.1-s2" in dry.stdout


# --------------------------------------------------------------------------- bad input
def test_missing_and_corrupt_checkpoints(tmp_path, trained):
    _, run = trained
    assert_user_error(rostrack("evaluate", "runs/none/checkpoints/final.pt", cwd=tmp_path), "not found")
    bad = tmp_path / "badrun"
    (bad / "checkpoints").mkdir(parents=True)
    (bad / "config.toml").write_text((run / "config.toml").read_text())
    assert_user_error(rostrack("evaluate", bad, cwd=tmp_path), "no checkpoint")
    (bad / "checkpoints" / "final.pt").write_bytes(b"this is not a torch file")
    assert_user_error(rostrack("evaluate", bad, "--episodes", 2, "--steps", 5, cwd=tmp_path), "corrupt")
    (bad / "checkpoints" / "final.pt").write_bytes((run / "checkpoints" / "final.pt").read_bytes()[:1000])
    assert_user_error(rostrack("evaluate", bad, "--episodes", 2, "--steps", 5, cwd=tmp_path), "corrupt")
    assert_user_error(rostrack("render", bad, "--out", "x.gif", cwd=tmp_path), "corrupt")


def test_config_errors_are_one_line(tmp_path):
    (tmp_path / "v1.toml").write_text('env_id = "rostrack/tracking-v1"\n')
    assert_user_error(rostrack("train", "v1.toml", cwd=tmp_path), "another env version", "rostrack/tracking-v0")
    (tmp_path / "typo.toml").write_text("[run]\nepisdoes = 3\n")
    assert_user_error(rostrack("train", "typo.toml", cwd=tmp_path), "typo.toml", "episdoes", "allowed:")
    assert_user_error(rostrack("train", "quick", "--set", "algo.alfa=1", cwd=tmp_path), "[algo] unknown key 'alfa'")
    assert_user_error(rostrack("train", "quick", "--set", "run.episodes=-1", cwd=tmp_path), "[run] episodes = -1 is invalid")
    assert_user_error(rostrack("train", "nothere", cwd=tmp_path), "not found")
    assert_user_error(rostrack("evaluate", "predefined", "--config", "v1.toml", cwd=tmp_path), "another env version")
    assert not (tmp_path / "runs").exists()  # nothing written for a bad config


def test_unwritable_outputs(tmp_path):
    (tmp_path / "afile").write_text("x")
    assert_user_error(rostrack("evaluate", "predefined", "--episodes", 2, "--steps", 5, "--save-errors", "afile/e.npy", cwd=tmp_path), "cannot create")
    assert_user_error(rostrack("compare", "predefined", "--episodes", 2, "--steps", 5, "--out", "afile/sub", cwd=tmp_path), "cannot create")
    assert_user_error(rostrack("render", "predefined", "--out", "afile/v.gif", cwd=tmp_path), "cannot create")
    assert_user_error(rostrack("train", "quick", "--set", 'run.out_dir="afile/runs"', cwd=tmp_path), "cannot create")


def test_other_user_mistakes(tmp_path):
    assert_user_error(rostrack("evaluate", "no-such-policy", cwd=tmp_path), "not found", "baseline")
    assert_user_error(rostrack("render", "predefined", "--out", "v.avi", cwd=tmp_path), "unknown video format")
    assert_user_error(rostrack("evaluate", "predefined", "--episodes", 0, cwd=tmp_path), "--episodes must be >= 1")
    assert_user_error(rostrack("sweep", "quick", "--seeds", "5..1", cwd=tmp_path), "--seeds")
    assert_user_error(rostrack("evaluate", cwd=tmp_path), "required")
    assert_user_error(rostrack("frobnicate", cwd=tmp_path), "invalid choice")
    try:
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        assert_user_error(rostrack("render", "predefined", "--out", "v.mp4", cwd=tmp_path), "imageio-ffmpeg")
    try:
        import ray  # noqa: F401
    except ImportError:
        assert_user_error(rostrack("sweep", "quick", "--backend", "ray", *TINY_TRAIN, cwd=tmp_path), "pip install 'rostrack[ray]'")


def test_bench_learn_prints_a_finite_table_and_keeps_each_rows_policy(tmp_path):
    out = tmp_path / "learn.md"
    proc = rostrack(
        "bench", "learn", "--minutes", "0.02", "--eval-every", "0.01", "--episodes", "4", "--out", out,
        "--save-dir", "policies", "--set", "algo.num_envs=4", "--set", "algo.updates_per_round=2", cwd=tmp_path,
    )
    assert_ok(proc)
    lines = out.read_text().splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    parsed = [[c.strip() for c in line.strip("|").split("|")] for line in lines[2:]]
    table = {cells[0]: cells for cells in parsed}  # the yardsticks, one row each
    # Learner rows share a name (one per evaluation), so they are kept as a list, not keyed by it.
    rows = [cells for cells in parsed if cells[0].startswith("sac (fast)")]
    assert rows, out.read_text()
    transient, steady = header.index("transient IQM (m)"), header.index("steady IQM (m)")
    for cells in rows:
        assert np.isfinite(float(cells[transient])) and float(cells[transient]) > 0
        assert np.isfinite(float(cells[steady])) and float(cells[steady]) > 0
    # Each yardstick against itself is no change; the bound is measured in the same run.
    assert table["predefined"][header.index("vs predefined")] == "0"
    assert table["reference-orbit"][header.index("vs reference orbit")] == "0"
    assert float(table["true-target circle (oracle)"][transient]) > 0
    saved = sorted((tmp_path / "policies").glob("sac-*.pt"))
    assert len(saved) == len(rows)
    from algorithms import load_learner

    learner = load_learner(saved[-1])
    assert np.isfinite(learner.predict(np.zeros((1, 1, learner.spec.obs_dim), dtype=np.float32))).all()
    assert_ok(rostrack("evaluate", saved[-1], "--episodes", 2, "--steps", 10, "--bootstrap-reps", 20, cwd=tmp_path))


def test_bench_learn_rejects_a_bad_budget(tmp_path):
    assert_user_error(rostrack("bench", "learn", "--minutes", "0", cwd=tmp_path), "--minutes")


def test_bench_tracking_prints_a_finite_table(tmp_path):
    out = tmp_path / "tracking.md"
    proc = rostrack("bench", "tracking", "--presets", "static,medium", "--estimators", "ls,ekf", "--episodes", "6",
                    "--out", out, cwd=tmp_path)  # fmt: skip
    assert_ok(proc)
    assert proc.stdout.strip() == out.read_text().strip()  # every table on the terminal too, comparisons included
    accuracy, comparisons = out.read_text().split("Steps 126-200 against `ls` + `predefined`")
    steady, transient = comparisons.split("Steps 3-75 against `ls` + `predefined`")
    rows = [line for line in accuracy.splitlines() if line.startswith("| static") or line.startswith("| medium")]
    assert len(rows) == 4
    for row in rows:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert all(np.isfinite(float(c)) for c in cells[4:7]), row
        assert cells[7].endswith("%") and cells[8].endswith("%")
    against = [
        line for comparison in (steady, transient) for line in comparison.splitlines()
        if line.startswith("| static") or line.startswith("| medium")
    ]  # fmt: skip
    assert [line.split("|")[3].strip() for line in against] == ["ekf"] * 4  # each preset's ekf row against its ls row, per window
    for row in against:
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert all(0.0 <= float(c) <= 1.0 for c in cells[6:9]), row
        assert cells[9] in ("lower under every metric", "higher under every metric", "depends on the metric", "no difference")


def test_bench_tracking_flies_a_shipped_policy_beside_the_baselines(tmp_path):
    out = tmp_path / "tracking.md"
    proc = rostrack("bench", "tracking", "--presets", "static", "--estimators", "ls", "--paths",
                    "predefined,saca-test2b-15m-fast", "--episodes", "4", "--out", out, cwd=tmp_path)  # fmt: skip
    assert_ok(proc)
    rows = [line for line in out.read_text().splitlines() if line.startswith("| static | 1 x 1 | ls | saca-test2b-15m-fast")]
    assert len(rows) == 3  # its accuracy row and its comparisons with predefined (steps 126-200, 3-75)


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["--presets", "fast"], "--presets ['fast'] unknown"),
        (["--estimators", "kalman"], "--estimators ['kalman'] unknown"),
        (["--paths", "spiral"], "policy 'spiral' not found"),
        (["--populations", "3by3"], "--populations '3by3' is invalid"),
        (["--episodes", "0"], "--episodes=0 is invalid"),
        (["--reference", "pf:spiral"], "--reference 'pf:spiral' is invalid"),
    ],
)
def test_bench_tracking_rejects_bad_arguments_in_one_line(tmp_path, args, fragment):
    assert_user_error(rostrack("bench", "tracking", *args, cwd=tmp_path), fragment)
