"""Fault injection on training runs: real `rostrack train` processes stopped by SIGTERM, SIGINT
and SIGKILL at random moments, two trainers on one folder; in process: the wall-time budget,
provenance at every checkpoint, the rollback of both logs, leftover temporary files and `ship`.

docs/guarantees.md lists what a run guarantees and which test shows it. A bit-flipped newest
checkpoint (resume falls back to the previous intact one and says so) is tested in
tests/algorithms/test_checkpoint_integrity.py (test_resume_falls_back_to_the_previous_checkpoint_and_says_so,
test_rostrack_train_resume_reports_the_fallback_and_ends_where_the_run_did).
"""

import json
import os
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from checkpoint_helpers import assert_tree_equal

from algorithms import checkpoint as ckpt
from algorithms import read_checkpoint
from experiments import policies, reproduce, training
from experiments.config import load_config
from experiments.errors import UserError

REPO = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "SDL_VIDEODRIVER": "dummy", "SDL_AUDIODRIVER": "dummy", "ROSTRACK_DEBUG": "", "PYTHONPATH": str(REPO)}
SETS = [
    "run.episodes=160", "algo.log_every_episodes=10", "algo.checkpoint_every_episodes=20", "run.eval_every=40", "run.eval_episodes=1",
    "algo.random_episodes=10", "algo.buffer_size=5000", "algo.batch_size=32", "algo.updates_per_round=2",
    "eval.episodes=2", "eval.steps=80", "eval.bootstrap_reps=10",
]  # fmt: skip
ARGS = ["quick", *(w for s in SETS for w in ("--set", s))]
WALL_TIME = ("time/sps", "time/gradient_steps_per_s", "time/elapsed_s")


def _cli(*args):
    return [sys.executable, "-m", "experiments.cli", *map(str, args)]


def _start(cwd, *args):
    return subprocess.Popen(_cli("train", *args), cwd=cwd, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(condition, timeout=120):
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def _one_line_error(stderr, fragment):
    """The last stderr line: a one-line rostrack error containing ``fragment``, no traceback."""
    assert "Traceback" not in stderr, stderr
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("rostrack: error: ") and fragment in last, stderr
    return last


def _rows(path):
    return [{k: v for k, v in json.loads(line).items() if k not in WALL_TIME} for line in path.read_text().splitlines()]


def _final_state(run):
    state = read_checkpoint(run / "checkpoints" / "final.pt")
    assert state["counters"].pop("elapsed_s") > 0
    return state


def _assert_same_run(run, reference):
    """Final weights, optimisers, counters, generators and env state, metrics.jsonl (but wall-time
    columns) and eval/periodic.jsonl equal the uninterrupted run's."""
    assert_tree_equal(_final_state(run), _final_state(reference))
    assert _rows(run / "metrics.jsonl") == _rows(reference / "metrics.jsonl")
    assert _rows(run / "eval" / "periodic.jsonl") == _rows(reference / "eval" / "periodic.jsonl")
    assert not list((run / "checkpoints").glob(".*.tmp-*")), "temporary files of the killed process are left"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run (in process: the same code and the same one thread as the CLI's)."""
    out = tmp_path_factory.mktemp("reference")
    training.train_run(load_config("quick", [*SETS, f"run.out_dir={out}"]), progress=None)
    run = out / "quick"
    assert len(_rows(run / "metrics.jsonl")) == 16 and len(_rows(run / "eval" / "periodic.jsonl")) == 4
    return run


# --------------------------------------------------------------------------- interrupts
def test_sigterm_saves_a_checkpoint_and_prints_the_command_that_resumes(tmp_path, reference):
    child = _start(tmp_path, *ARGS)
    checkpoints = tmp_path / "runs" / "quick" / "checkpoints"
    _wait_for(lambda: ckpt.list_checkpoints(checkpoints) or child.poll() is not None)
    time.sleep(np.random.default_rng().uniform(0.0, 0.5))
    child.send_signal(signal.SIGTERM)
    _, stderr = child.communicate(timeout=60)
    assert child.returncode == 128 + signal.SIGTERM, stderr
    line = _one_line_error(stderr, "stopped by SIGTERM at episode ")
    prefix = "resume with: "
    command = line[line.index(prefix) + len(prefix):]
    assert command == shlex.join(["rostrack", "train", *ARGS, "--resume"])
    saved = ckpt.latest_checkpoint(checkpoints)
    assert f"checkpoint {saved.relative_to(tmp_path)}" in line
    provenance = json.loads((checkpoints.parent / "provenance.json").read_text())
    assert provenance["stopped_by"] == "SIGTERM" and provenance["checkpoint"] == f"checkpoints/{saved.name}"
    assert provenance["episodes"] == ckpt.checkpoint_episodes(saved) < 160
    assert not (checkpoints / "final.pt").exists()

    words = shlex.split(command)
    resumed = subprocess.run(_cli(*words[1:]), cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=240)
    assert resumed.returncode == 0, resumed.stderr
    _assert_same_run(checkpoints.parent, reference)


def test_a_second_trainer_on_the_folder_is_refused_naming_the_holder_then_sigint_stops_the_holder(tmp_path):
    holder = _start(tmp_path, *ARGS, "--set", "run.episodes=100000")
    run = tmp_path / "runs" / "quick"
    _wait_for(lambda: ckpt.list_checkpoints(run / "checkpoints") or holder.poll() is not None)
    assert holder.poll() is None
    assert (run / ".lock").read_text().strip() == str(holder.pid)
    others = [_start(tmp_path, *ARGS, "--set", "run.episodes=100000", flag, "--quiet") for flag in ("--resume", "--overwrite")]
    for other in others:
        _, stderr = other.communicate(timeout=120)
        assert other.returncode == 2
        _one_line_error(stderr, f"run folder runs/quick is in use by process {holder.pid} (it holds runs/quick/.lock)")
    assert holder.poll() is None and ckpt.list_checkpoints(run / "checkpoints")  # --overwrite deleted nothing

    holder.send_signal(signal.SIGINT)
    _, stderr = holder.communicate(timeout=60)
    assert holder.returncode == 128 + signal.SIGINT, stderr
    assert _one_line_error(stderr, "stopped by SIGINT").endswith(" --set run.episodes=100000 --resume")
    assert json.loads((run / "provenance.json").read_text())["stopped_by"] == "SIGINT"


# --------------------------------------------------------------------------- SIGKILL
def _signature(path):
    try:
        stat = path.stat()
    except FileNotFoundError:
        return None
    return stat.st_ino, stat.st_mtime_ns


def _kill_at_random_moments(cwds, rngs, window_s):
    """Start a trainer in each folder (``--resume`` where one ran before) and SIGKILL each at its
    own moment, drawn from its ``rng`` uniformly over ``window_s`` after its training loop began
    (it opened metrics.jsonl): anywhere in training, a checkpoint write, or the final evaluation."""
    logs = [cwd / "runs" / "quick" / "metrics.jsonl" for cwd in cwds]
    before = [_signature(log) for log in logs]
    children = [_start(cwd, *ARGS, "--quiet", *(["--resume"] if (cwd / "runs").exists() else [])) for cwd in cwds]
    moments = []
    for log, old, child, rng in zip(logs, before, children, rngs):
        _wait_for(lambda: _signature(log) not in (None, old) or child.poll() is not None)
        moments.append(time.monotonic() + rng.uniform(0.0, window_s))
    for moment, child in sorted(zip(moments, children), key=lambda pair: pair[0]):
        time.sleep(max(0.0, moment - time.monotonic()))
        child.kill()
    for cwd, child in zip(cwds, children):
        _, stderr = child.communicate(timeout=60)
        assert child.returncode in (0, -signal.SIGKILL), stderr
        run = cwd / "runs" / "quick"
        if (run / "provenance.json").exists():  # written atomically at each checkpoint: never torn, never ahead
            provenance = json.loads((run / "provenance.json").read_text())
            assert provenance["episodes"] <= ckpt.checkpoint_episodes(ckpt.latest_checkpoint(run / "checkpoints"))


def _resume_and_compare(cwds, reference):
    children = [_start(cwd, *ARGS, "--quiet", "--resume") for cwd in cwds]
    for child in children:
        _, stderr = child.communicate(timeout=240)
        assert child.returncode == 0, stderr
    for cwd in cwds:
        _assert_same_run(cwd / "runs" / "quick", reference)


def _window(reference, side_by_side):
    """How long a trainer trains: the reference's time, longer when trainers share the 2 cores."""
    return (1.5 if side_by_side > 1 else 1.0) * json.loads((reference / "provenance.json").read_text())["wall_s"]


def test_sigkill_at_random_moments_then_resume_equals_an_uninterrupted_run(tmp_path, reference):
    """Three kills, at moments drawn from seeds 0, 1 and 2: of the first session, then of each resume."""
    for seed in (0, 1, 2):
        _kill_at_random_moments([tmp_path], [np.random.default_rng(seed)], _window(reference, 1))
    _resume_and_compare([tmp_path], reference)


@pytest.mark.slow
def test_many_sigkills_then_resume_equals_an_uninterrupted_run(tmp_path, reference):
    """Three trainers side by side (seeds 10, 11, 12), each killed eight times at random moments."""
    cwds = [tmp_path / f"seed{seed}" for seed in (10, 11, 12)]
    for cwd in cwds:
        cwd.mkdir()
    rngs = [np.random.default_rng(seed) for seed in (10, 11, 12)]
    for _ in range(8):
        _kill_at_random_moments(cwds, rngs, _window(reference, len(cwds)))
    _resume_and_compare(cwds, reference)


# --------------------------------------------------------------------------- in process
def _tiny(out, *extra):
    return load_config("quick", [*SETS, f"run.out_dir={out}", *extra])


def test_the_budget_stops_within_a_step_and_provenance_follows_every_checkpoint(tmp_path, monkeypatch):
    written = []
    write = training._write_provenance
    monkeypatch.setattr(training, "_write_provenance", lambda run_dir, provenance: (written.append(provenance), write(run_dir, provenance)))
    budget_s = 2.4
    cfg = _tiny(tmp_path, "run.episodes=1000000", f"run.max_minutes={budget_s / 60}")
    provenance = training.train_run(cfg, progress=None, final_eval=False)["provenance"]
    assert provenance["stopped_by"] == "wall-time budget"
    assert budget_s <= provenance["wall_s"] < budget_s + 1.0  # the budget is checked before every env step
    assert json.loads((tmp_path / "quick" / "provenance.json").read_text()) == provenance == written[-1]
    during = written[:-1]  # one per checkpoint: the scheduled ones, then the one where the budget stopped it
    assert len(during) >= provenance["episodes"] // 20 and provenance["checkpoint"] == "checkpoints/final.pt"
    assert all(p["stopped_by"] is None and p["finished_at"] is None for p in during)
    assert [p["episodes"] for p in during] == sorted({p["episodes"] for p in during})
    assert during[-1]["checkpoint"] == f"checkpoints/{ckpt.checkpoint_path('', provenance['episodes']).name}"
    assert all(a["wall_s"] <= b["wall_s"] for a, b in zip(during, during[1:]))


def _dead_pid():
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


@pytest.mark.parametrize("kept", [1, 0], ids=["from a checkpoint", "without a checkpoint"])
def test_a_resume_rolls_both_logs_back_and_removes_what_dead_writers_left(tmp_path, reference, kept):
    """A kill is simulated on a copy of the finished reference run: its newest checkpoints (all,
    for a kill before the first) and final.pt are removed, a torn row ends periodic.jsonl, and a
    dead and a live process's temporary files lie in checkpoints/."""
    run = tmp_path / "quick"
    shutil.copytree(reference, run)
    (run / "config.toml").unlink()  # it names the reference's out_dir
    (run / "checkpoints" / "final.pt").unlink()
    for path in ckpt.list_checkpoints(run / "checkpoints")[kept:]:
        path.unlink()
    with open(run / "eval" / "periodic.jsonl", "a") as f:
        f.write('{"episodes": 1')
    stale = run / "checkpoints" / f".checkpoint_000000000180.pt.tmp-{_dead_pid()}"
    live = run / "checkpoints" / f".checkpoint_000000000180.pt.tmp-{os.getpid()}"
    stale.write_bytes(b"torn")
    live.write_bytes(b"being written")
    messages = []
    training.train_run(_tiny(tmp_path), resume=True, progress=messages.append)
    assert not stale.exists() and live.exists()
    live.unlink()
    _assert_same_run(run, reference)
    assert any(m.startswith("removed 1 temporary file(s) that killed processes left in") for m in messages), messages
    assert any("periodic.jsonl: dropped 1 line(s) that are not log rows" in m for m in messages), messages


def test_ship_validates_provenance_first_and_never_leaves_a_half_shipped_policy(tmp_path, reference, monkeypatch):
    shipped = tmp_path / "shipped"
    monkeypatch.setattr(reproduce, "SHIPPED_DIR", shipped)
    monkeypatch.setattr(policies, "SHIPPED_DIR", shipped)
    run = tmp_path / "run"
    shutil.copytree(reference, run)
    good = json.loads((run / "provenance.json").read_text())
    for change, fragment in [
        ({"stopped_by": None}, "the run has not finished (stopped_by=None); resume it with `"),
        ({"stopped_by": "SIGTERM"}, "stopped_by='SIGTERM'"),
        ({"episodes": 150}, "final.pt holds 160 episodes, but"),
        ({"seed": 7}, "says seed=7, but"),
    ]:
        (run / "provenance.json").write_text(json.dumps({**good, **change}))
        with pytest.raises(UserError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
            reproduce.ship_run(run, "tiny")
    (run / "provenance.json").write_text('{"command": "rostrack train quick", "run"')
    with pytest.raises(UserError, match="provenance.json is not readable JSON"):
        reproduce.ship_run(run, "tiny")
    (run / "provenance.json").write_text(json.dumps(good))
    final = run / "checkpoints" / "final.pt"
    data = bytearray(final.read_bytes())
    data[-3] ^= 1
    final.write_bytes(bytes(data))
    with pytest.raises(UserError, match="final.pt is corrupt"):
        reproduce.ship_run(run, "tiny")
    assert not shipped.exists()  # refused before anything was copied

    copy = shutil.copy2
    calls = []

    def disk_full_on_the_third_file(src, dst):
        calls.append(src)
        if len(calls) == 3:
            raise OSError(28, "No space left on device")
        return copy(src, dst)

    monkeypatch.setattr(shutil, "copy2", disk_full_on_the_third_file)
    with pytest.raises(OSError, match="No space left"):
        reproduce.ship_run(reference, "tiny")
    assert list(shipped.iterdir()) == [] and policies.shipped_policies() == []
    monkeypatch.setattr(shutil, "copy2", copy)
    dest = reproduce.ship_run(reference, "tiny")
    assert policies.shipped_policies() == ["tiny"] and (dest / "TRAINED.md").is_file()
    assert (dest / "checkpoints" / "final.pt").read_bytes() == (reference / "checkpoints" / "final.pt").read_bytes()
    with pytest.raises(UserError, match="already exists; pass --overwrite"):
        reproduce.ship_run(reference, "tiny")
    (dest / "stale").write_text("from the shipped copy it replaces")
    reproduce.ship_run(reference, "tiny", overwrite=True)
    assert sorted(p.name for p in shipped.iterdir()) == ["tiny"] and not (dest / "stale").exists()
