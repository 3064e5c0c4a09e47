"""`trackshift up` on a partial run directory: same experiment resumes, another is refused.

A run stopped with SIGINT midway (after checkpoints of all three services) and started again
with the same options must keep its run id and end with the results of an uninterrupted run of
the same seed, every field equal except the wall-clock timing. The run is stopped over Zenoh and
resumed in process (``--transport inproc``): the state files are the cores', whichever runner
drove them, so either resumes the other's run.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from protocol.codec import encode
from protocol.messages import PolicySnapshot
from services.common import statefile
from services.common.config_file import ConfigError
from services.common.statefile import EVALUATOR_FILE, LEARNER_FILE
from services.policy.snapshot import SNAPSHOT_FORMAT
from services.simulator.journal import ACTION_LOG, CHECKPOINT_GLOB, ActionLog
from tests.integration.conftest import ROOT, load_results, run_cli
from trackshift.experiment import resolve_experiment
from trackshift.run.rundir import clear_run_dir, document_differences, resume_experiment

TRAIN_STEPS = 1000
INPROC = ("--transport", "inproc")
CONFIG = """
[experiment]
checkpoint_every = 250

[learner]
checkpoint_period = 250
"""


def _args(cfg: Path, seed: int, steps: int = TRAIN_STEPS, evals: int = 100) -> list[str]:
    return ["--config", str(cfg), "--preset", "qtable", "--seed", str(seed),
            "--train-steps", str(steps), "--eval-steps", str(evals)]  # fmt: skip


def _sim_checkpoint_steps(run_dir: Path) -> list[int]:
    return [int(p.stem.split("-")[2]) for p in (run_dir / "state").glob(CHECKPOINT_GLOB)]


def _without_timing(results: dict[str, Any]) -> dict[str, Any]:
    """Everything but the wall-clock figures and the run id (two runs, two ids)."""
    return {k: v for k, v in results.items() if k not in ("timing", "run_id")}


def _read(path: Path) -> str:
    try:
        return path.read_text()
    except OSError:
        return ""


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_interrupted_run_resumes_to_the_results_of_an_uninterrupted_one(tmp_path: Path) -> None:
    cfg = tmp_path / "exp.toml"
    cfg.write_text(CONFIG)
    clean = run_cli("up", *_args(cfg, 5), "--out", str(tmp_path / "clean"), "--quiet",
                    *INPROC, timeout=400)  # fmt: skip
    assert clean.returncode == 0, clean.stderr[-3000:]

    # Stop `up` with SIGINT inside the second sub-task, once every service has checkpointed.
    run_dir = tmp_path / "stopped"
    up = subprocess.Popen(
        [sys.executable, "-m", "trackshift", "up", *_args(cfg, 5), "--out", str(run_dir),
         "--quiet"],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 300
        while not (
            (run_dir / LEARNER_FILE).is_file()
            and (run_dir / EVALUATOR_FILE).is_file()
            and max(_sim_checkpoint_steps(run_dir), default=0) > TRAIN_STEPS
        ):
            assert up.poll() is None, f"the run ended before the interrupt: {up.stderr.read()}"
            assert time.monotonic() < deadline, "no checkpoints within the deadline"
            time.sleep(0.05)
        up.send_signal(signal.SIGINT)
        _out, err = up.communicate(timeout=120)
    finally:
        if up.poll() is None:
            up.kill()
            up.wait()
    assert up.returncode == 130, err[-3000:]
    assert not (run_dir / "results.json").exists(), "the run finished before the interrupt"
    wall_before = statefile.load(run_dir / EVALUATOR_FILE, "evaluator")["train_wall_s"]
    assert wall_before > 0
    config_before = (run_dir / "config.json").read_text()
    logs_before = {p.name: p.read_bytes() for p in (run_dir / "logs").iterdir()}
    run_id = json.loads(config_before)["experiment"]["run_id"]
    partial_copy = tmp_path / "other"
    shutil.copytree(run_dir, partial_copy)

    # Another experiment in the same directory is refused, naming the difference; nothing runs.
    other = run_cli("up", *_args(cfg, 6), "--out", str(run_dir), "--quiet")
    assert other.returncode == 2, other.stderr[-3000:]
    assert "experiment.seed: 5 in the run directory, 6 now" in other.stderr
    assert "--fresh" in other.stderr
    assert (run_dir / "config.json").read_text() == config_before
    assert {p.name: p.read_bytes() for p in (run_dir / "logs").iterdir()} == logs_before

    # The same options again: resumed from the checkpoints, under the same run id.
    resumed = run_cli("up", *_args(cfg, 5), "--out", str(run_dir), "--quiet", *INPROC,
                      timeout=400)  # fmt: skip
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    assert f"resuming run {run_id} in {run_dir}: training from step " in resumed.stderr
    log = _read(run_dir / "logs" / "inproc.log")
    assert "trackshift.inproc.simulator: resumed the training env at step" in log
    assert "trackshift.inproc.learner: resumed from the checkpoint at step" in log
    assert "trackshift.inproc.evaluator: resumed: training frame" in log
    a, b = load_results(tmp_path / "clean"), load_results(run_dir)
    assert b["run_id"] == run_id
    assert json.loads((run_dir / "config.json").read_text())["experiment"]["run_id"] == run_id
    assert _without_timing(b) == _without_timing(a)
    # The training wall time adds both invocations' (the rate is not the last invocation's alone).
    assert b["timing"]["train_wall_s"] > wall_before
    assert b["timing"]["train_steps_timed"] == b["timing"]["train_steps"]
    # Both invocations' recordings carry the run's one recording id.
    from trackshift.tools.rrd import read_contents

    rrds = sorted((run_dir / "recordings").glob("*.rrd"))
    assert len(rrds) == 2
    assert {read_contents(p).recording_id for p in rrds} == {run_id}

    # --fresh clears a partial run of another experiment and starts that one from scratch.
    fresh = run_cli("up", *_args(cfg, 6, steps=300, evals=50), "--out", str(partial_copy),
                    "--fresh", "--quiet", *INPROC)  # fmt: skip
    assert fresh.returncode == 0, fresh.stderr[-3000:]
    assert "--fresh: cleared" in fresh.stderr and "resuming" not in fresh.stderr
    c = load_results(partial_copy)
    assert c["seed"] == 6 and c["run_id"] != run_id
    assert [s["train_steps"] for s in c["subtasks"]] == [300, 300, 300]
    assert "resumed" not in _read(partial_copy / "logs" / "inproc.log")


def _experiment(**overrides: Any) -> Any:
    exp = {"preset": "qtable", "seed": 1, "train_steps": 300, "eval_steps": 50, **overrides}
    return resolve_experiment({"experiment": exp})


def test_differences_name_every_field_but_the_run_id() -> None:
    a, b = _experiment(), _experiment()
    assert a.run_id != b.run_id
    assert document_differences(a.document, b.document) == []
    c = _experiment(seed=2, eval_steps=60)
    assert document_differences(a.document, c.document) == [
        "experiment.eval_steps: 50 in the run directory, 60 now",
        "experiment.seed: 1 in the run directory, 2 now",
    ]
    d = resolve_experiment({"experiment": a.document["experiment"] | {"run_id": "x"},
                            "learner": {"lr": 0.25}})  # fmt: skip
    assert document_differences(a.document, d.document) == [
        "learner.lr: 0.5 in the run directory, 0.25 now"
    ]


def test_partial_run_dir_reuses_its_config_or_refuses(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    first = _experiment()
    # an empty or absent directory: a new run, as given
    assert resume_experiment(run_dir, first) == (first, False)
    run_dir.mkdir()
    (run_dir / "config.json").write_text(json.dumps(first.document))
    again = _experiment()
    exp, resumed = resume_experiment(run_dir, again)
    assert resumed and exp.run_id == first.run_id and exp.document == first.document
    with pytest.raises(ConfigError, match=r"experiment\.seed: 1 in the run directory, 2 now"):
        resume_experiment(run_dir, _experiment(seed=2))
    with pytest.raises(ConfigError, match="run id: "):
        resume_experiment(run_dir, again, run_id_given="someone-else")
    assert resume_experiment(run_dir, again, run_id_given=first.run_id)[1]
    # state without a config.json: whose it is cannot be told
    (run_dir / "config.json").unlink()
    (run_dir / "state").mkdir()
    with pytest.raises(ConfigError, match=r"no config\.json"):
        resume_experiment(run_dir, again)
    # a realtime run has no checkpoints to resume from
    rt = _experiment(realtime=True)
    (run_dir / "config.json").write_text(json.dumps(rt.document))
    with pytest.raises(ConfigError, match="realtime"):
        resume_experiment(run_dir, _experiment(realtime=True))


def test_a_partial_run_with_snapshots_of_an_older_format_is_refused(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    (run_dir / "snapshots").mkdir(parents=True)
    first = _experiment()
    (run_dir / "config.json").write_text(json.dumps(first.document))
    snap = PolicySnapshot(0, "qtable", 0, -1, "initial", {"format": SNAPSHOT_FORMAT}, b"")
    (run_dir / "snapshots" / "v00000.snap").write_bytes(encode(snap))
    assert resume_experiment(run_dir, _experiment())[1]
    old = dataclasses.replace(snap, metadata={"format": 1, "arrays": []})
    (run_dir / "snapshots" / "v00000.snap").write_bytes(encode(old))
    with pytest.raises(ConfigError, match=r"v00000\.snap .*snapshot format 1, this") as e:
        resume_experiment(run_dir, _experiment())
    assert str(e.value).endswith("(written by an older build); rerun with --fresh")
    (run_dir / "snapshots" / "v00000.snap").write_bytes(b"garbage")  # the learner's to count
    assert resume_experiment(run_dir, _experiment())[1]


def test_a_partial_run_whose_learner_cannot_catch_up_is_refused(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    (run_dir / "state").mkdir(parents=True)
    (run_dir / "config.json").write_text(json.dumps(_experiment().document))
    # only the names are read: the simulator at step 500, the learner's checkpoint gone
    (run_dir / "state" / "sim-train-000000000-000000000.safetensors").write_bytes(b"")
    (run_dir / "state" / "sim-train-000000500-000000517.safetensors").write_bytes(b"")
    with pytest.raises(ConfigError, match=r"learner's checkpoint .* missing") as e:
        resume_experiment(run_dir, _experiment())
    assert "step 500 and its action log (state/sim-actions.log) holds 0 actions" in str(e.value)
    log = ActionLog(run_dir / "state" / ACTION_LOG)
    for seq in range(499):
        log.append(seq, 4)
    with pytest.raises(ConfigError, match="holds 499 actions"):
        resume_experiment(run_dir, _experiment())
    log.append(499, 4)  # the whole log: every frame since step 0 can be made again
    log.close()
    assert resume_experiment(run_dir, _experiment())[1]
    (run_dir / "state" / ACTION_LOG).unlink()
    (run_dir / LEARNER_FILE).parent.mkdir()
    (run_dir / LEARNER_FILE).write_bytes(b"")  # the learner resumes near the simulator
    assert resume_experiment(run_dir, _experiment())[1]


def test_fresh_clears_only_what_a_run_writes(tmp_path: Path) -> None:
    assert clear_run_dir(tmp_path / "absent") is False
    run_dir = tmp_path / "run"
    for name in ("logs", "state", "checkpoints"):
        (run_dir / name).mkdir(parents=True)
    (run_dir / "config.json").write_text("{}")
    (run_dir / ".results.json.x1.tmp").write_text("")
    assert clear_run_dir(run_dir) is True and not run_dir.exists()
    mine = tmp_path / "home"
    (mine / "logs").mkdir(parents=True)
    (mine / "thesis.tex").write_text("precious")
    with pytest.raises(ConfigError, match=r"thesis\.tex"):
        clear_run_dir(mine)
    assert (mine / "thesis.tex").read_text() == "precious"
