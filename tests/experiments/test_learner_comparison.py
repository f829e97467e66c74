"""`rostrack compare-learners` (experiments.learner_comparison): runs grouped by their configs, the
aggregates over seeds, and verdicts that hold only where every metric agrees."""

import json
import subprocess
import sys

import numpy as np
import pytest

from experiments import learner_comparison as lc
from experiments.config import load_config
from experiments.errors import UserError
from experiments.sweep import plan

LEARNERS = ("ddpg", "td3", "sacc", "saca")
TESTS = ("test1", "test2a", "test2b")


def synthetic_runs(score_of, seeds=5) -> list:
    """Runs with scores set directly: ``score_of(learner, test, seed, metric)``."""
    runs = []
    for learner in LEARNERS:
        for test in TESTS:
            for seed in range(1, seeds + 1):
                run = lc.LearnerRun(f"{learner}-{test}-s{seed}", None, learner, test, seed, None)
                run.scores = {m: float(score_of(learner, test, seed, m)) for m in lc.METRICS}
                runs.append(run)
    return runs


def ranked(order):
    """Scores by a learner ranking (lower = better), the same under every metric, seeds spread."""
    return lambda learner, test, seed, metric: 1.0 + order.index(learner) + 0.01 * seed


def test_a_claim_that_every_metric_supports_reproduces():
    agg = lc.aggregate(synthetic_runs(ranked(["saca", "sacc", "td3", "ddpg"])), reps=200)
    verdicts = {c["claim"].split(" (")[0]: c["verdict"] for c in agg["claims"]}
    assert verdicts == {
        "SAC(a) outperforms DDPG and TD3 on all reward tests": "reproduces",
        "SAC(c) reaches the best accuracy on Test 2b": "does not reproduce",  # SAC(a) is better still
    }
    poi = agg["poi"]["saca>ddpg"]["steady_pooled_iqm_m"]
    assert poi["all"]["value"] == 1.0 and poi["test1"]["low"] == 1.0
    assert agg["poi"]["ddpg>saca"]["steady_pooled_iqm_m"]["all"]["value"] == 0.0
    assert agg["iqm"]["td3"]["training_error_m"]["test2b"]["value"] == pytest.approx(3.03)  # IQM of 3.01..3.05
    assert "all" not in agg["iqm"]["td3"]["negated_training_reward"]  # rewards differ in scale by test


def test_a_claim_that_one_metric_contradicts_depends_on_the_metric():
    good = ranked(["sacc", "saca", "td3", "ddpg"])

    def score(learner, test, seed, metric):
        if metric == "negated_training_reward" and learner == "saca" and test == "test1":
            return 10.0  # SAC(a) has the lowest training reward on Test 1 only
        return good(learner, test, seed, metric)

    claims = {c["claim"].split(" (")[0]: c for c in lc.aggregate(synthetic_runs(score), reps=200)["claims"]}
    a = claims["SAC(a) outperforms DDPG and TD3 on all reward tests"]
    assert a["verdict"] == "depends on the metric"
    assert [m for m, ok in a["support"].items() if not ok] == ["negated_training_reward"]
    assert claims["SAC(c) reaches the best accuracy on Test 2b"]["verdict"] == "reproduces"


def test_unequal_seeds_are_refused_by_name():
    runs = [r for r in synthetic_runs(ranked(list(LEARNERS))) if not (r.learner == "td3" and r.test == "test2a" and r.seed == 5)]
    with pytest.raises(UserError, match=r"TD3: unequal or missing seeds over test1, test2a, test2b \(\[5, 4, 5\]\)"):
        lc.aggregate(runs, reps=50)


def test_performance_profile_is_the_share_of_runs_at_most_tau():
    scores = np.array([[1.0, 4.0], [2.0, 5.0], [3.0, 6.0]])
    profile = lc.performance_profile(scores, np.array([0.5, 2.0, 4.5, 10.0]), reps=100)
    assert profile["share"].tolist() == [0.0, 2 / 6, 4 / 6, 1.0]
    assert (profile["low"] <= profile["share"]).all() and (profile["share"] <= profile["high"]).all()


@pytest.mark.parametrize("test", TESTS)
def test_a_runs_reward_test_comes_from_its_env(test):
    assert lc.reward_test(load_config("algorithm_comparison", [f"env.preset={test}"]).env) == test


def test_the_comparison_grid_names_runs_by_learner_test_and_seed():
    runs = plan("algorithm_comparison", [1, 2], ["algo.preset=ddpg,saca", "env.preset=test1,test2b"], [])
    assert [r["name"] for r in runs][:3] == [
        "algorithm_comparison-ddpg-test1-s1", "algorithm_comparison-ddpg-test1-s2", "algorithm_comparison-ddpg-test2b-s1",
    ]
    cfg = load_config("algorithm_comparison", runs[-1]["sets"])
    assert (cfg.algo_preset, cfg.run.algorithm, cfg.env.error_threshold_m, cfg.seed) == ("saca", "sac", 0.3, 2)


def test_folders_without_a_preset_or_unfinished_are_refused(tmp_path):
    with pytest.raises(UserError, match="no run folders"):
        lc.find_runs([tmp_path])
    run = tmp_path / "r"
    (run / "checkpoints").mkdir(parents=True)
    (run / "metrics.jsonl").write_text("")
    (run / "config.toml").write_text(load_config("quick").to_toml())
    with pytest.raises(UserError, match="has no checkpoints/final.pt"):
        lc.find_runs([tmp_path])
    (run / "checkpoints" / "final.pt").write_bytes(b"")
    with pytest.raises(UserError, match=r"config.toml has no \[algo\] preset"):
        lc.find_runs([tmp_path])


@pytest.mark.slow
def test_sweep_then_compare_learners_end_to_end(tmp_path):
    """Two learners x two tests x two seeds, a few episodes each: the sweep's folders go straight
    into compare-learners, which writes its report, scores and figures."""
    tiny = ["run.episodes=12", "algo.log_every_episodes=4", "algo.checkpoint_every_episodes=12", "algo.random_episodes=4", "env.max_cycles=20", "eval.episodes=4"]
    command = [sys.executable, "-m", "experiments.cli"]
    sweep = [*command, "sweep", "algorithm_comparison", "--grid", "algo.preset=ddpg,saca", "--grid", "env.preset=test1,test2b",
             "--seeds", "1..2", "--workers", "1", "--out-dir", str(tmp_path / "runs"), *(w for s in tiny for w in ("--set", s))]
    subprocess.run(sweep, check=True, capture_output=True, text=True)
    out = tmp_path / "report"
    done = subprocess.run([*command, "compare-learners", str(tmp_path / "runs"), "--episodes", "6", "--bootstrap-reps", "50", "--out", str(out)],
                          check=True, capture_output=True, text=True)
    assert "SAC(a) outperforms DDPG and TD3" not in done.stdout  # no TD3 runs: that claim is not made
    assert "SAC(c)" not in done.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["learners"] == ["ddpg", "saca"] and summary["tests"] == ["test1", "test2b"]
    assert summary["seeds"] == {"ddpg": 2, "saca": 2} and len(summary["runs"]) == 8
    assert (out / "scores.csv").read_text().count("\n") == 9
    for figure in ("learning_curves_episodes", "learning_curves_wall_time", "performance_profiles"):
        assert (out / "figures" / f"{figure}.png").stat().st_size > 0
    assert "## eval error, steps 126-200, pooled IQM (m)" in (out / "report.md").read_text()


@pytest.mark.slow
def test_reproduce_adds_the_comparisons_claims(tmp_path):
    """`reproduce --learner-runs` compares a sweep's runs and puts both claims in its table."""
    tiny = ["run.episodes=8", "algo.log_every_episodes=4", "algo.random_episodes=4", "env.max_cycles=12", "eval.episodes=2"]
    command = [sys.executable, "-m", "experiments.cli"]
    subprocess.run([*command, "sweep", "algorithm_comparison", "--grid", "algo.preset=ddpg,td3,sacc,saca", "--grid", "env.preset=test2b",
                    "--seeds", "1..2", "--workers", "1", "--out-dir", str(tmp_path / "runs"), *(w for s in tiny for w in ("--set", s))],
                   check=True, capture_output=True, text=True)
    with pytest.raises(subprocess.CalledProcessError) as refused:
        subprocess.run([*command, "reproduce", "--learner-runs", str(tmp_path / "nowhere"), "--out", str(tmp_path / "r0")], check=True, capture_output=True, text=True)
    assert "nowhere: not a folder" in refused.value.stderr and not (tmp_path / "r0").exists()  # refused before the job
    done = subprocess.run([*command, "reproduce", "--episodes", "2", "--large-episodes", "3", "--bootstrap-reps", "20", "--study-episodes", "1",
                           "--beyond-episodes", "0", "--learner-runs", str(tmp_path / "runs"), "--out", str(tmp_path / "rep")],
                          check=True, capture_output=True, text=True)
    assert "SAC(a) outperforms DDPG and TD3 on all reward tests" in done.stdout
    assert "SAC(c) reaches the best accuracy on Test 2b" in done.stdout
    report = (tmp_path / "rep" / "report.md").read_text()
    assert "[learners/report.md](learners/report.md)" in report and "adds their verdicts here" not in report
    assert (tmp_path / "rep" / "learners" / "summary.json").is_file()


def test_aggregates_agree_with_rliable():
    """The comparison's IQM, probability of improvement and performance profile over a
    ``[seeds, tests]`` matrix are rliable's (on negated scores: rliable is higher-is-better)."""
    rliable_metrics = pytest.importorskip("rliable.metrics")
    from rliable import library as rly

    from experiments import metrics

    rng = np.random.default_rng(3)
    a, b = rng.gamma(2.0, size=(5, 3)), rng.gamma(2.5, size=(5, 3))
    assert metrics.iqm(a) == pytest.approx(rliable_metrics.aggregate_iqm(a))
    assert metrics.probability_of_improvement(a, b) == pytest.approx(rliable_metrics.probability_of_improvement(-a, -b))
    taus = np.array([0.7, 1.3, 2.1, 4.4])  # none equal to a score: <= and rliable's strict > agree
    ours = lc.performance_profile(a, taus, reps=50)["share"]
    theirs, _ = rly.create_performance_profile({"a": -a}, -taus, reps=50)
    assert ours == pytest.approx(theirs["a"])
