"""`rostrack reproduce` on the shipped checkpoints (reduced episode count), and the shipped files."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiments.config import load_config
from experiments.policies import SHIPPED_DIR, shipped_policies
from experiments.reproduce import SHIPPED

ENV = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy", "ROSTRACK_DEBUG": ""}


@pytest.mark.parametrize("name", sorted({*shipped_policies(), *(s.name for s in SHIPPED)}))
def test_shipped_policy_files(name):
    folder = SHIPPED_DIR / name
    for rel in ("config.toml", "provenance.json", "metrics.jsonl", "checkpoints/final.pt", "TRAINED.md"):
        assert (folder / rel).is_file(), f"{name}: {rel} missing"
    prov = json.loads((folder / "provenance.json").read_text())
    assert prov["command"].startswith("rostrack train ")
    assert prov["seed"] >= 0 and prov["episodes"] > 0 and prov["wall_s"] > 0
    # small: no replay buffer (a particle filter's env state, 16 envs x 3 targets x 2000 particles, is ~2 MB)
    assert (folder / "checkpoints" / "final.pt").stat().st_size < 8_000_000
    trained = (folder / "TRAINED.md").read_text()
    assert prov["command"] in trained and "wall time" in trained
    if (folder / "checkpoints" / "final.pt").read_bytes().startswith(b"ROSTRACK-CHECKPOINT"):
        from algorithms.state import read_checkpoint

        state = read_checkpoint(folder / "checkpoints" / "final.pt")  # digest verified, weights finite
        assert state["replay_buffer"] is None
        assert state["counters"]["num_episodes"] == prov["episodes"]
        assert state["config"]["env_kwargs"]["target_preset"] == load_config(folder / "config.toml").env.target_preset


def test_reproduce_on_shipped_checkpoints(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "experiments.cli", "reproduce", "--episodes", "8", "--large-episodes", "12", "--bootstrap-reps", "100", "--study-episodes", "2", "--beyond-episodes", "4", "--out", "rep"],
        cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    out = tmp_path / "rep"
    report = (out / "report.md").read_text()
    assert "The paper's claims beside ours" in report and "-17%" in report and "0.61" in report
    assert "`--learner-runs runs/algocmp` adds their verdicts here" in report  # no comparison runs given
    for fig in ("fig2_3_training_curves", "fig4_trajectories", "fig5_loop_radius", "fig6_depth_trajectories", "fig7_error_per_step"):
        assert (out / "figures" / f"{fig}.png").is_file() and (out / "figures" / f"{fig}.svg").is_file(), fig
    summary = json.loads((out / "summary.json").read_text())
    for name in (*(s.name for s in SHIPPED if s.name != "saca-depth200"), "predefined"):
        value = summary["test2b_15m"]["policies"][name]["windows"]["steps 1-75"]["iqm_m"]["value"]
        assert np.isfinite(value)
    # the early-episode claims are also checked against the public code's controller
    against_orbit = summary["test2b_15m_vs_reference_orbit"]["policies"][SHIPPED[3].name]["windows"]["steps 3-75"]
    assert np.isfinite(against_orbit["relative_change"]["value"]) and 0 <= against_orbit["probability_of_improvement"]["value"] <= 1
    assert any("reference-orbit" in c["claim"] for c in summary["claims"])
    errors = np.load(out / "errors" / "test2b_15m" / f"errors_{SHIPPED[0].name}.npy")
    assert errors.shape == (8, 200) and np.isfinite(errors).all()
    assert len(summary["claims"]) >= 6
    # every claim's comparison on the paper's episodes and on the large set, under five metrics
    assert summary["large_episodes"] == 12 and len(summary["comparisons"]) == 8
    for comparison in summary["comparisons"]:
        assert [comparison["sets"][s]["episodes"] for s in ("paper", "large")] == [8, 12]
        assert set(comparison["sets"]["large"]["metrics"]) == {"pooled IQM", "mean of per-step IQMs", "PoI per step", "PoI per episode", "PoI paired"}
    assert "| policy | against | window | episodes | pooled IQM | mean of per-step IQMs |" in report
    # beyond the paper: every population, each with its classical reference and its figures
    beyond = summary["beyond_the_paper"]["populations"]
    assert set(beyond) == {"1x1", "3x3", "2x2", "4x4", "5x5"}
    assert {row["path"] for row in beyond["1x1"]["rows"]} >= {"predefined", "lead", "predefined-truth"}
    assert all(np.isfinite(row["steady_iqm"]) for population in beyond.values() for row in population["rows"])
    assert "## Beyond the paper: moving targets and teams" in report and "### 5 x 5" in report
    assert (out / "figures" / "beyond_errors_3x3.png").is_file() and (out / "figures" / "beyond_trajectories_5x5.png").is_file()
    # the terminal gets one line per claim and the report's path, not the report
    lines = proc.stdout.splitlines()
    assert len(lines) == len(summary["claims"]) + 1 and lines[-1].startswith(f"report: {Path('rep') / 'report.md'}")
    assert all(line.split(":")[0] in ("reproduced", "partly", "not reproduced", "inconclusive", "depends on the metric", "not tested") for line in lines[:-1])
    assert "Not tested here" in report and "algorithm comparison" in report
    # running the main job again replaces its own report; a folder it did not write is refused
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "notes.txt").write_text("mine")
    for folder, ok in (("rep", True), ("other", False)):
        again = subprocess.run(
            [sys.executable, "-m", "experiments.cli", "reproduce", "--episodes", "2", "--large-episodes", "3", "--bootstrap-reps", "20", "--study-episodes", "1", "--beyond-episodes", "0", "--out", folder],
            cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert (again.returncode == 0) == ok and "Traceback" not in again.stderr, again.stderr
    assert "already exists" in again.stderr and (tmp_path / "other" / "notes.txt").read_text() == "mine"


def _entry(large_per_step: dict) -> dict:
    """One comparison: SAC(a) 20% below the yardstick under both IQMs and PoI 0.62 under all three
    PoIs on both sets, except the large set's mean of per-step IQMs (``large_per_step``)."""
    lower = {"value": -0.2, "low": -0.22, "high": -0.18}
    poi = {"value": 0.62, "low": 0.6, "high": 0.64}
    cell = {"pooled IQM": lower, "mean of per-step IQMs": lower, "PoI per step": poi, "PoI per episode": poi, "PoI paired": poi}
    return {"sets": {"paper": {"metrics": cell}, "large": {"metrics": {**cell, "mean of per-step IQMs": large_per_step}}}}


def test_a_claim_holds_only_where_every_metric_and_episode_set_agree():
    from experiments import metrics, reproduce

    sizes = {"paper": 100, "large": 1000}
    agree = reproduce._readings(_entry({"value": -0.19, "low": -0.2, "high": -0.18}), metrics.CHANGE_METRICS, reproduce._early_change_verdict, sizes)
    assert list(agree) == ["pooled IQM, 100 episodes", "mean of per-step IQMs, 100 episodes", "pooled IQM, 1000 episodes", "mean of per-step IQMs, 1000 episodes"]
    verdict = reproduce.agreed_verdict(agree)
    assert verdict.startswith("reproduces: lower than the paper's -17%") and "all 4 readings" in verdict
    assert reproduce.verdict_class(verdict) == "reproduced"
    # on 1000 episodes the mean of per-step IQMs is 5% higher: the claim no longer counts as reproduced
    split = reproduce._readings(_entry({"value": 0.05, "low": 0.03, "high": 0.07}), metrics.CHANGE_METRICS, reproduce._early_change_verdict, sizes)
    verdict = reproduce.agreed_verdict(split)
    assert verdict.startswith("depends on the metric: ") and "mean of per-step IQMs, 1000 episodes: not reproduced" in verdict
    assert reproduce.verdict_class(verdict) == "depends on the metric"
    # the PoI claim of the same comparison is judged by the three PoIs only, which agree
    pois = reproduce._readings(_entry({"value": 0.05, "low": 0.03, "high": 0.07}), metrics.POI_METRICS, reproduce._poi_verdict, sizes)
    assert reproduce.verdict_class(reproduce.agreed_verdict(pois)) == "reproduced" and len(pois) == 6


def test_retrain_trains_each_shipped_config_in_the_process_pool(tmp_path, monkeypatch):
    """`reproduce --retrain`'s training step (experiments.sweep.run_in_processes), on two tiny configs."""
    from experiments import reproduce

    tiny = {"run.episodes": 20, "algo.log_every_episodes": 10, "algo.random_episodes": 10, "algo.batch_size": 32, "algo.updates_per_round": 2, "eval.episodes": 2, "eval.bootstrap_reps": 20}
    from experiments.config import CONFIG_DIR, load_config

    base = load_config(CONFIG_DIR / "quick.toml", [f"{k}={v}" for k, v in tiny.items()])
    config = tmp_path / "tiny.toml"
    config.write_text(base.to_toml(), encoding="utf-8")
    monkeypatch.setattr(reproduce, "SHIPPED", (reproduce.Shipped("tiny-a", str(config), "a"), reproduce.Shipped("tiny-b", str(config), "b")))
    monkeypatch.setattr(reproduce, "SHIPPED_DIR", tmp_path / "no-shipped-policies")
    messages = []
    dirs = reproduce._retrain(tmp_path / "out", 2, messages.append)
    assert set(dirs) == {"tiny-a", "tiny-b"}
    for name, folder in dirs.items():
        provenance = json.loads((tmp_path / "out" / "retrain" / name / "provenance.json").read_text())
        assert provenance["command"] == f"rostrack train {config} --set run.name={name}"
        assert os.path.samefile(folder, tmp_path / "out" / "retrain" / name)
    assert any("tiny-a: done" in m for m in messages) and any("tiny-b: done" in m for m in messages)
