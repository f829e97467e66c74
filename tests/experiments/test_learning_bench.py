"""`rostrack bench learn` (experiments.learning_bench): the table's rows are reproducible from the
policies it saves."""

from __future__ import annotations

import numpy as np
import pytest

from experiments import learning_bench, metrics
from experiments.config import TRANSIENT_STEPS, load_config
from experiments.evaluation import evaluate_policy
from experiments.policies import resolve_policy
from rostrack_mpe.policies import PredefinedPath

EPISODES = 6
SEED = 123


def _cells(line: str) -> list[str]:
    return [cell.strip() for cell in line.strip().strip("|").split("|")]


@pytest.mark.parametrize("config", ["fast", "fast_residual"])
def test_rows_match_the_saved_policies(tmp_path, config):
    cfg = load_config(config, ["algo.num_envs=4", "algo.random_episodes=4", "algo.updates_per_round=4", "algo.batch_size=64"])
    table = learning_bench.run(cfg, minutes=0.05, eval_every_min=0.05, episodes=EPISODES, seed=SEED, save_dir=tmp_path)
    lines = table.strip().splitlines()
    header, rows = _cells(lines[0]), [_cells(line) for line in lines[2:]]
    assert header[-1] == "task return" and len(rows) >= 4
    assert [row[0] for row in rows[:3]] == ["predefined", "reference-orbit", "true-target circle (oracle)"]
    assert rows[0][4] == "0" and rows[0][5].startswith("0.50")

    env = cfg.env.replace(error_shaping=0.0)
    predefined = evaluate_policy(PredefinedPath(env), env, episodes=EPISODES, seed=SEED)
    assert float(rows[0][3]) == pytest.approx(metrics.iqm(metrics.window(predefined.errors, *TRANSIENT_STEPS)), abs=1e-3)
    assert float(rows[0][-1]) == pytest.approx(predefined.returns.mean(), abs=0.05)

    saved = sorted(tmp_path.glob("*.pt"), key=lambda path: path.stat().st_mtime_ns)
    assert len(saved) == len(rows) - 3 and (tmp_path / "config.toml").is_file()
    last = rows[-1]
    policy = resolve_policy(str(saved[-1])).make(env)
    result = evaluate_policy(policy, env, episodes=EPISODES, seed=SEED)
    transient = metrics.iqm(metrics.window(result.errors, *TRANSIENT_STEPS))
    assert float(last[3]) == pytest.approx(transient, abs=1e-3)
    assert float(last[-1]) == pytest.approx(result.returns.mean(), abs=0.05)
    change = transient / metrics.iqm(metrics.window(predefined.errors, *TRANSIENT_STEPS)) - 1.0
    assert last[4] == f"{100 * change:+.1f}%"
    assert np.isfinite(result.errors).all()
