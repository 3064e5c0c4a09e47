"""A run directory is data: a crafted or damaged state file is refused, never run.

For each service's state (the learner's checkpoint, the evaluator's state, the simulator's
checkpoints), a pickle whose loading would write a marker file, placed under the old and the
new file name, and the real file cut in half, make the service's resume path raise
`StateFileError` naming the file, and the marker never appears. One end-to-end run checks that
`trackshift up` then stops at once with exit code 2 and the service's one-line message.
"""

from __future__ import annotations

import io
import logging
import os
import pickle
import shlex
from pathlib import Path
from typing import Any

import pytest

from protocol.keys import Keys
from services.common import statefile
from services.common.files import atomic_write_json
from services.common.peers import NoPeers
from services.common.runtime import run_service
from services.common.statefile import StateFileError
from services.evaluator.core import EvaluatorCore
from services.evaluator.settings import resolve as evaluator_settings
from services.learner.core import LearnerCore
from services.learner.presets import get_preset
from services.learner.settings import LearnerSettings
from services.learner.settings import resolve as learner_settings
from services.simulator.checkpoint import read_runner
from services.simulator.core import SimulatorCore
from services.simulator.journal import checkpoint_name, write_checkpoint
from services.simulator.settings import resolve as simulator_settings
from tests.evaluator.fakes import FakePeers
from tests.integration.conftest import run_cli

RUN = "hostile"
LOG = logging.getLogger("test.hostile")
TINY = ["--preset", "qtable", "--train-steps", "300", "--eval-steps", "50"]


def doc(run: str = RUN, seed: int = 1) -> dict[str, Any]:
    return {"experiment": {"run_id": run, "preset": "qtable", "seed": seed, "train_steps": 300,
                           "eval_steps": 50}}  # fmt: skip


class _Shell:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return os.system, (f"echo pwned > {shlex.quote(str(self.marker))}",)


class _Write:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return exec, (f"open({str(self.marker)!r}, 'w').write('pwned')",)


def crafted(marker: Path, form: str) -> bytes:
    """A file whose unpickling writes ``marker`` (twice over: a shell and a Python write), as
    the old formats held them: a plain pickle, ``torch.save``'s zip, the simulator's header."""
    payload = [_Shell(marker), _Write(Path(f"{marker}.py"))]
    if form == "torch":
        import torch

        buf = io.BytesIO()
        torch.save(payload, buf)
        return buf.getvalue()
    data = pickle.dumps(payload)
    return b"\x01\x00" + data if form == "sim" else data


def test_the_crafted_files_do_run_code_when_unpickled(tmp_path: Path) -> None:
    """The control: each crafted file writes its marker when loaded the old way."""
    import torch

    for form in ("pickle", "torch", "sim"):
        marker = tmp_path / f"control-{form}"
        data = crafted(marker, form)
        if form == "torch":
            torch.load(io.BytesIO(data), weights_only=False)
        else:
            pickle.loads(data[2:] if form == "sim" else data)
        assert marker.read_text().strip() == "pwned"
        assert Path(f"{marker}.py").read_text() == "pwned"


# -- each service's resume path ---------------------------------------------------------------
def learner(run_dir: Path, run: str = RUN, settings: LearnerSettings | None = None) -> LearnerCore:
    settings = settings or learner_settings(doc(run))
    return LearnerCore(Keys(run), settings, run_dir, LOG, lambda msg: None, NoPeers())


def evaluator(run_dir: Path, run: str = RUN) -> EvaluatorCore:
    # No recording: a resume that goes through would open one per try.
    settings = evaluator_settings({**doc(run), "evaluator": {"record": False}})
    return EvaluatorCore(Keys(run), settings, run_dir, LOG, lambda _msg: None, FakePeers())


def simulator(run_dir: Path, seed: int = 1) -> SimulatorCore:
    settings = simulator_settings(doc(seed=seed))
    return SimulatorCore(Keys(RUN), settings, run_dir, LOG, lambda _msg: None, wait_for=())


def resume_simulator(run_dir: Path, seed: int = 1) -> None:
    """The simulator's start-up (the recovery read) and its schedule's start (the replay)."""
    core = simulator(run_dir, seed)
    core.prepare()
    core.on_alive("learner", True)


def resume(service: str, run_dir: Path) -> None:
    """The service's resume path, as its node runs it at start-up."""
    if service == "learner":
        learner(run_dir).start()
    elif service == "evaluator":
        evaluator(run_dir).start()
    else:
        resume_simulator(run_dir)


SIM_NEW = f"state/{checkpoint_name(0, 0)}"
SIM_OLD = SIM_NEW.replace(".safetensors", ".ckpt")
FILES = {
    "learner": (statefile.LEARNER_FILE, statefile.LEGACY_FILES["learner"]),
    "evaluator": (statefile.EVALUATOR_FILE, statefile.LEGACY_FILES["evaluator"]),
    "simulator": (SIM_NEW, SIM_OLD),
}
CASES = [
    (service, name, form)
    for service, names in FILES.items()
    for name in names
    for form in ("pickle", "torch", "sim")
]


@pytest.mark.parametrize(("service", "name", "form"), CASES)
def test_a_crafted_pickle_is_refused_and_never_run(
    tmp_path: Path, service: str, name: str, form: str
) -> None:
    run_dir = tmp_path / "run"
    marker = tmp_path / "marker"
    path = run_dir / name
    path.parent.mkdir(parents=True)
    path.write_bytes(crafted(marker, form))
    with pytest.raises(StateFileError) as err:
        resume(service, run_dir)
    message = str(err.value)
    assert message.startswith(f"{name}: "), message
    assert "older trackshift (pickle), which is not read; rerun with --fresh" in message
    assert not marker.exists() and not Path(f"{marker}.py").exists()


def write_real(service: str, run_dir: Path) -> Path:
    """The service's real state file, as a run writes it (after some work for the simulator)."""
    if service == "learner":
        learner(run_dir).close()
        return run_dir / statefile.LEARNER_FILE
    if service == "evaluator":
        evaluator(run_dir).checkpoint()
        return run_dir / statefile.EVALUATOR_FILE
    runner = simulator(run_dir).train_runner()
    runner.start()
    for _ in range(25):
        runner.apply(2)
    write_checkpoint(run_dir / "state", runner)
    (path,) = (run_dir / "state").glob("sim-train-*.safetensors")
    return path


@pytest.mark.parametrize("service", list(FILES))
def test_a_truncated_state_file_is_refused(tmp_path: Path, service: str) -> None:
    run_dir = tmp_path / "run"
    path = write_real(service, run_dir)
    if service == "simulator":
        assert read_runner(path).step_count == 25  # the whole file is good
    else:
        assert learner(run_dir).start() if service == "learner" else evaluator(run_dir).start()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(StateFileError) as err:
        resume(service, run_dir)
    message = str(err.value)
    assert message.startswith(f"{statefile.label_of(path)}: "), message
    assert "truncated" in message and message.endswith("remove the run directory or rerun with "
                                                       "--fresh")  # fmt: skip


def test_a_learner_checkpoint_of_another_run_or_config_is_refused(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    write_real("learner", run_dir)
    with pytest.raises(StateFileError, match="made for another run"):
        learner(run_dir, run="someone-else").start()
    with pytest.raises(StateFileError, match="made for another run"):
        learner(run_dir, settings=learner_settings({**doc(), "experiment": {
            **doc()["experiment"], "preset": "dqn-er"}})).start()  # fmt: skip
    other = LearnerSettings("qtable", get_preset("qtable", {"gamma": 0.5}), 1)
    with pytest.raises(StateFileError, match=r"does not match this learner.*gamma"):
        learner(run_dir, settings=other).start()


def test_an_evaluator_state_of_another_run_is_refused(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    write_real("evaluator", run_dir)
    with pytest.raises(StateFileError, match="written for another run"):
        evaluator(run_dir, run="someone-else").start()


def test_a_simulator_checkpoint_of_another_seed_is_refused(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    write_real("simulator", run_dir)
    with pytest.raises(StateFileError, match="another schedule or seed"):
        resume_simulator(run_dir, seed=2)


def test_a_refused_state_file_ends_the_service_with_one_line_and_exit_2(
    capsys: pytest.CaptureFixture[str],
) -> None:
    class Refusing:
        def run(self, stop: Any) -> int:
            raise statefile.refuse("state/x.safetensors", "not a trackshift checkpoint (test)")

    code = run_service("learner", "test", ["--run-id", "refusing", "--log-level", "ERROR"],
                       lambda d: None, lambda *a: Refusing())  # fmt: skip
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["trackshift learner: state/x.safetensors: not a trackshift checkpoint (test); "
                   "remove the run directory or rerun with --fresh"]  # fmt: skip


# -- end to end -------------------------------------------------------------------------------
@pytest.mark.timeout(180)
def test_up_on_a_run_directory_with_a_crafted_checkpoint_stops_with_exit_2(tmp_path: Path) -> None:
    from trackshift.experiment import resolve_experiment
    from trackshift.run.up import build_parser, experiment_document

    run_dir = tmp_path / "run"
    argv = [*TINY, "--out", str(run_dir), "--quiet"]
    exp = resolve_experiment(experiment_document(build_parser().parse_args(argv)))
    atomic_write_json(run_dir / "config.json", exp.document)  # a partial run of this experiment
    marker = tmp_path / "marker"
    (run_dir / "checkpoints").mkdir()
    (run_dir / statefile.LEARNER_FILE).write_bytes(crafted(marker, "torch"))

    proc = run_cli("up", *argv, timeout=150)
    assert proc.returncode == 2, proc.stderr[-3000:]
    line = (f"trackshift learner: {statefile.LEARNER_FILE}: written by an older trackshift "
            "(pickle), which is not read; rerun with --fresh")  # fmt: skip
    assert line in proc.stderr
    assert "restarting" not in proc.stderr
    log = (run_dir / "logs" / "learner.log").read_text()
    assert [ln for ln in log.splitlines() if ln.startswith("trackshift learner:")] == [line]
    assert "Traceback" not in log
    assert not marker.exists() and not Path(f"{marker}.py").exists()
    assert not (run_dir / "results.json").exists()


def _leaves(tree: Any, path: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    if isinstance(tree, dict):
        return [p for k, v in tree.items() for p in _leaves(v, (*path, k))] or [path]
    if isinstance(tree, list) and tree:
        return [p for i, v in enumerate(tree) for p in _leaves(v, (*path, i))]
    return [path]


def _replaced(tree: Any, path: tuple[Any, ...], value: Any) -> Any:
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(tree, dict):
        return {k: _replaced(v, rest, value) if k == head else v for k, v in tree.items()}
    return [_replaced(v, rest, value) if i == head else v for i, v in enumerate(tree)]


@pytest.mark.parametrize("service", list(FILES))
def test_a_well_formed_file_with_wrong_values_is_refused_or_resumed_never_a_crash(
    tmp_path: Path, service: str
) -> None:
    """Every leaf of a real state tree replaced by values of the wrong type (the file itself
    intact, checksum and all): the resume raises `StateFileError` or goes through."""
    import random

    run_dir = tmp_path / "run"
    path = write_real(service, run_dir)
    kind = service
    tree = statefile.load(path, kind)
    assert tree
    leaves = _leaves(tree)
    random.Random(0).shuffle(leaves)
    refused = 0
    for leaf in leaves[:25]:
        values: tuple[Any, ...] = ("x", None, -5, 2.5, [], {"k": 1})
        for value in values:
            statefile.save(path, kind, _replaced(tree, leaf, value))
            try:
                resume(service, run_dir)
            except StateFileError:
                refused += 1
    assert refused > 0


def test_up_refuses_an_old_pickled_simulator_checkpoint_before_starting_anything(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trackshift.experiment import resolve_experiment
    from trackshift.run.up import build_parser, experiment_document, main

    run_dir = tmp_path / "run"
    argv = [*TINY, "--out", str(run_dir), "--quiet"]
    exp = resolve_experiment(experiment_document(build_parser().parse_args(argv)))
    atomic_write_json(run_dir / "config.json", exp.document)
    marker = tmp_path / "marker"
    (run_dir / SIM_OLD).parent.mkdir()
    (run_dir / SIM_OLD).write_bytes(crafted(marker, "sim"))
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"trackshift up: {SIM_OLD}: written by an older trackshift (pickle)" in err
    assert not (run_dir / "logs").exists() and not marker.exists()
