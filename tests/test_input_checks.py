"""Bad input is refused with one line naming the field, exit 2, before anything starts.

`trackshift up` is run in process where the refusal comes before any service would start (a
regression would start services, which the run directory's ``logs/`` and the timeout catch), and
once as a real process; the services run alone are called through their ``main``, which refuses
before any Zenoh session opens.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import re
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from protocol.session import (
    EndpointInUseError,
    check_endpoints,
    check_listen_free,
    open_session,
    split_endpoint,
    zenoh_config,
)
from services.common.config_file import (
    EVALUATOR_KEYS,
    EXPERIMENT_KEYS,
    MAX_SEED,
    MAX_STEPS,
    ConfigError,
    load_document,
)
from services.learner.config import INT_RANGES, LearnerConfig
from services.learner.strategies import STRATEGIES
from services.simulator.tracks import (
    MAX_FILE_BYTES,
    MAX_LENGTH,
    MAX_POINTS,
    MAX_REPEAT,
    TrackError,
    load_track,
    parse_track,
)
from trackshift.experiment import resolve_experiment

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[1]


def one_line(text: str) -> str:
    """The only line of ``text`` (an error message must be one line)."""
    lines = text.strip().splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def refused(doc: dict) -> str:  # type: ignore[type-arg]
    with pytest.raises(ConfigError) as info:
        resolve_experiment(doc)
    return one_line(str(info.value))


# -- unknown keys ---------------------------------------------------------------------------


def test_unknown_experiment_key_is_refused_naming_it_and_the_known_ones(tmp_path: Path) -> None:
    path = tmp_path / "exp.toml"
    path.write_text('[experiment]\npreset = "qtable"\ntrain_step = 100\n')
    with pytest.raises(ConfigError) as info:
        load_document(path)
    message = one_line(str(info.value))
    assert message.startswith(f"{path}: [experiment].train_step: unknown key; known: ")
    assert all(key in message for key in EXPERIMENT_KEYS)


@pytest.mark.parametrize(
    ("doc", "field", "known"),
    [
        ({"experiment": {"sead": 1}}, "[experiment].sead", "seed"),
        ({"evaluator": {"matrx": True}}, "[evaluator].matrx", "matrix"),
        ({"schedules": {"s": {"subtasks": [{"track": "zero"}], "step": 3}}}, "[schedules.s].step",
         "subtasks"),
        ({"schedules": {"s": {"subtask": [{"track": "zero"}]}}}, "[schedules.s].subtask",
         "subtasks"),
        ({"schedules": {"s": [{"track": "zero", "stepz": 3}]}}, "[schedules.s]", "known: track"),
        ({"world": {"camera_nois": 1.0}}, "[world]", "known: latency_steps"),
        ({"learner": {"lrr": 0.1}}, "[learner].lrr", "known: algorithm"),
    ],
)  # fmt: skip
def test_unknown_keys_of_every_section_are_refused(doc: dict, field: str, known: str) -> None:  # type: ignore[type-arg]
    message = refused(doc)
    assert field in message and known in message


def test_an_unknown_world_is_named_as_the_experiment_key() -> None:
    message = refused({"experiment": {"world": "moon"}})
    assert message == "[experiment].world: unknown world 'moon'; known worlds: default, ideal"


def test_an_unused_user_schedule_is_checked_too() -> None:
    message = refused({"schedules": {"spare": [{"track": "nowhere"}]}})
    assert "[schedules.spare]" in message and "unknown track 'nowhere'" in message


def test_the_resolved_document_has_only_known_experiment_keys() -> None:
    exp = resolve_experiment({"experiment": {"train_steps": 10, "train_envs": 2}})
    assert set(exp.document["experiment"]) <= set(EXPERIMENT_KEYS)
    resolve_experiment(exp.document)  # config.json reads back


def test_the_resolved_document_carries_every_evaluator_setting() -> None:
    evaluator = {"eval_blocks": 4, "eval_start_offset": 0.002, "eval_start_heading_deg": 5,
                 "curve_window": 64, "matrix": False, "curve_steps": 0,
                 "record": False}  # fmt: skip
    exp = resolve_experiment({"experiment": {"eval_steps": 40}, "evaluator": evaluator})
    assert set(exp.document["evaluator"]) == set(EVALUATOR_KEYS)
    assert resolve_experiment(exp.document).evaluator == exp.evaluator


# -- integers -------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [1.5, 1.0, True, -1, MAX_SEED + 1, "1"])
def test_seed_is_checked_as_itself_before_the_run_id(seed: object) -> None:
    message = refused({"experiment": {"seed": seed}})
    assert message == f"[experiment].seed: an integer in 0..{MAX_SEED}, got {seed!r}"


@pytest.mark.parametrize(
    ("section", "key", "low", "high"),
    [
        ("experiment", "train_steps", 1, MAX_STEPS),
        ("experiment", "eval_steps", 1, MAX_STEPS),
        ("experiment", "checkpoint_every", 1, MAX_STEPS),
        ("experiment", "train_envs", 1, 64),
        ("evaluator", "curve_steps", 0, MAX_STEPS),
        ("evaluator", "eval_blocks", 1, MAX_STEPS),
        ("evaluator", "curve_window", 1, MAX_STEPS),
    ],
)
@pytest.mark.parametrize("kind", ["float", "bool", "below", "above", "huge"])
def test_integer_fields_are_integers_in_their_range(
    section: str, key: str, low: int, high: int, kind: str
) -> None:
    value = {"float": 2.0, "bool": True, "below": low - 1, "above": high + 1, "huge": 10**20}[kind]
    message = refused({section: {key: value}})
    assert message == f"[{section}].{key}: an integer in {low}..{high}, got {value!r}"


def test_sim_processes_is_bounded_by_train_envs() -> None:
    message = refused({"experiment": {"train_envs": 2, "sim_processes": 3}})
    assert message == "[experiment].sim_processes: an integer in 1..2, got 3"
    assert "got 1.0" in refused({"experiment": {"sim_processes": 1.0}})


def test_a_schedules_steps_are_bounded() -> None:
    message = refused({"experiment": {"schedule": [{"track": "zero", "steps": MAX_STEPS + 1}]}})
    assert f"sub-task 0 steps: expected an integer in 1..{MAX_STEPS}" in message


def test_every_learner_integer_field_has_a_range() -> None:
    """The config's range, or that of the method the field belongs to (its strategy checks it)."""
    ints = {f for f, v in LearnerConfig().to_dict().items() if type(v) is int}
    assert set(INT_RANGES) <= ints
    for name in sorted(ints - set(INT_RANGES)):
        refused_by = []
        for method, strategy in STRATEGIES.items():
            config = dataclasses.replace(LearnerConfig(method=method), **{name: 10**12})
            try:
                strategy.check_config(config)
            except ConfigError as error:
                if error.field == name:
                    refused_by.append(method)
        assert refused_by, f"{name}: no range"


@pytest.mark.parametrize(
    ("key", "value"), [("buffer_size", 10**7), ("frame_stack", 1000), ("target_update_period", 0),
                       ("batch_size", 16.0), ("torch_threads", True)]
)  # fmt: skip
def test_learner_integers_are_bounded(key: str, value: object) -> None:
    message = refused({"experiment": {"preset": "dqn-er"}, "learner": {key: value}})
    assert message.startswith(f"[learner].{key}: ")
    assert repr(value) in message


@pytest.mark.parametrize(("key", "value"), [("substeps", 10**6), ("latency_steps", 101)])
def test_world_integers_are_bounded(key: str, value: int) -> None:
    assert f"'{key}': expected an integer in" in refused({"world": {key: value}})


def test_resend_after_is_a_number_not_a_bool() -> None:
    assert refused({"experiment": {"resend_after": True}}).startswith("[experiment].resend_after")


# -- endpoints ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "good",
    ["tcp/127.0.0.1:7447", "tcp/router:7447", "tcp/my_router:7447", "tls/localhost:7447",
     "udp/10.0.0.1:7447", "quic/example.org:7447", "ws/127.0.0.1:8000", "tcp/[::1]:7447",
     "tcp/[::]:7447", "unixsock-stream//tmp/zenoh.sock", "tcp/127.0.0.1:7447#iface=lo"],
)  # fmt: skip
def test_endpoint_forms_trackshift_uses_are_accepted(good: str) -> None:
    assert check_endpoints([good], "--connect") == [good]
    assert check_endpoints([good], "--listen", listen=True) == [good]


@pytest.mark.parametrize(
    ("bad", "reason"),
    [
        ("notanendpoint", "not a Zenoh endpoint"),
        ("127.0.0.1:7447", "not a Zenoh endpoint"),
        ("tcp/", "not a Zenoh endpoint"),
        ("http/127.0.0.1:80", "unknown protocol 'http'"),
        ("tcp/127.0.0.1", "ADDRESS:PORT needed"),
        ("tcp/127.0.0.1:99999", "port '99999'"),
        ("tcp/127.0.0.1:http", "port 'http'"),
        ("tcp/[nope]:7447", "[nope] is not an IPv6 address"),
        ("tcp/bad host:7447", "not a host name"),
    ],
)
def test_bad_endpoints_name_the_flag_and_the_forms(bad: str, reason: str) -> None:
    for flag, listen in (("--connect", False), ("--listen", True)):
        with pytest.raises(ValueError) as info:
            check_endpoints([bad], flag, listen=listen)
        message = one_line(str(info.value))
        assert message.startswith(f"{flag} {bad!r}: ") and reason in message
        assert "expected PROTOCOL/ADDRESS:PORT" in message


def test_port_zero_only_to_listen() -> None:
    assert split_endpoint("tcp/127.0.0.1:0", "--listen", listen=True) == ("tcp", "127.0.0.1", 0)
    with pytest.raises(ValueError, match="--connect"):
        split_endpoint("tcp/127.0.0.1:0", "--connect")


@pytest.fixture
def taken_port() -> Iterator[int]:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        yield sock.getsockname()[1]


def in_use(flag: str, endpoint: str) -> str:
    return (
        f"{flag} {endpoint}: address already in use (another process listens there); "
        "choose another port"
    )


def test_a_taken_listen_port_is_reported_by_name(taken_port: int) -> None:
    for endpoint in (f"tcp/127.0.0.1:{taken_port}", f"tls/localhost:{taken_port}"):
        with pytest.raises(EndpointInUseError) as info:
            check_listen_free([endpoint])
        assert str(info.value) == in_use("--listen", endpoint)
    check_listen_free([f"udp/127.0.0.1:{taken_port}", "tcp/127.0.0.1:0"])  # other socket kinds


def test_a_free_port_passes_and_stays_free() -> None:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    check_listen_free([f"tcp/127.0.0.1:{port}"])
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", port))  # the probe released it


@pytest.mark.timeout(30)
def test_open_session_gives_up_at_once_on_a_taken_listen_port(
    taken_port: int, caplog: pytest.LogCaptureFixture
) -> None:
    endpoint = f"tcp/127.0.0.1:{taken_port}"
    with (
        caplog.at_level(logging.INFO, logger="trackshift.protocol.session"),
        pytest.raises(EndpointInUseError, match="address already in use"),
    ):
        open_session(zenoh_config(listen=[endpoint]), retries=50, backoff=1.0)
    assert not any("retrying" in r.getMessage() for r in caplog.records)


# -- trackshift up --------------------------------------------------------------------------


def run_up(tmp_path: Path, capsys: pytest.CaptureFixture[str], *args: str) -> tuple[str, Path]:
    """`trackshift up` in process; returns (its one-line error, the run directory)."""
    from trackshift.run.up import main

    run_dir = tmp_path / "run"
    code = main(["--out", str(run_dir), "--quiet", *args])
    err = capsys.readouterr().err
    assert code == 2, err
    assert not run_dir.exists()  # nothing started: no config.json, no logs/
    message = one_line(err)
    assert message.startswith("trackshift up: ")
    return message.removeprefix("trackshift up: "), run_dir


def write(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


CROSSING = {"points": [[0, 0], [1, 1], [1, 0], [0, 1]]}
"""An open track whose centre line crosses itself (a bow tie)."""


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--train-steps", "100000000000000000000"],
         f"--train-steps: an integer in 1..{MAX_STEPS}, got 100000000000000000000"),
        (["--eval-steps", "0"], f"--eval-steps: an integer in 1..{MAX_STEPS}, got 0"),
        (["--seed", str(2**31)], f"--seed: an integer in 0..{MAX_SEED}, got {2**31}"),
        (["--restarts", "-1"], "--restarts: a count in 0..1000 (0 = never restart), got -1"),
        (["--listen", "notanendpoint"], "--listen 'notanendpoint': not a Zenoh endpoint; "),
        (["--listen", "tcp/127.0.0.1:70000"], "--listen 'tcp/127.0.0.1:70000': port '70000'"),
    ],
)  # fmt: skip
def test_up_refuses_bad_options(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], expected: str
) -> None:
    message, _ = run_up(tmp_path, capsys, *args)
    assert message.startswith(expected)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[experiment]\nseed = 1.5\n", f"[experiment].seed: an integer in 0..{MAX_SEED}, got 1.5"),
        ("[experiment]\ntrain_steps = 100000000000000000000\n",
         f"[experiment].train_steps: an integer in 1..{MAX_STEPS}, got 100000000000000000000"),
        ("[experiment]\nrealtim = true\n", "[experiment].realtim: unknown key; known: run_id"),
        ("[evaluator]\ncurve_steps = 1e3\n", "[evaluator].curve_steps: an integer in 0.."),
    ],
)  # fmt: skip
def test_up_refuses_a_bad_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str, expected: str
) -> None:
    message, _ = run_up(tmp_path, capsys, "--config", write(tmp_path, "exp.toml", text))
    assert expected in message


def test_up_refuses_a_taken_listen_port(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], taken_port: int
) -> None:
    endpoint = f"tcp/127.0.0.1:{taken_port}"
    message, _ = run_up(tmp_path, capsys, "--listen", endpoint)
    assert message == in_use("--listen", endpoint)


def test_up_refuses_a_self_crossing_track(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    track = write(tmp_path, "bowtie.json", json.dumps(CROSSING))
    doc = f'[experiment]\nschedule = [{{ track = "{track}", steps = 10 }}]\n'
    message, _ = run_up(tmp_path, capsys, "--config", write(tmp_path, "exp.toml", doc))
    assert f"track {track}: field 'points': the centre line crosses itself" in message


@pytest.mark.slow
def test_up_as_a_process_refuses_at_once(tmp_path: Path) -> None:
    run_dir = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "trackshift", "up", "--out", str(run_dir), "--seed", "-1"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert one_line(proc.stderr) == f"trackshift up: --seed: an integer in 0..{MAX_SEED}, got -1"
    assert not run_dir.exists()


# -- the services alone ---------------------------------------------------------------------


def service_main(name: str):  # type: ignore[no-untyped-def]
    import importlib

    return importlib.import_module(f"services.{name}.node").main


@pytest.mark.parametrize("service", ["simulator", "learner", "evaluator"])
def test_services_refuse_bad_input_before_opening_a_session(
    service: str, tmp_path: Path, capsys: pytest.CaptureFixture[str], taken_port: int
) -> None:
    main = service_main(service)
    head = f"trackshift {service}: "
    taken = f"tcp/127.0.0.1:{taken_port}"
    config = write(tmp_path, "exp.toml", "[experiment]\nrun_id = 'r'\nbogus = 1\n")
    cases = [
        (["--run-id", "r", "--listen", "notanendpoint"], "--listen 'notanendpoint': "),
        (["--run-id", "r", "--connect", "tcp/localhost"], "--connect 'tcp/localhost': "),
        (["--run-id", "r", "--listen", taken], in_use("--listen", taken)),
        (["--config", config], f"{config}: [experiment].bogus: unknown key; known: run_id"),
    ]
    for args, expected in cases:
        assert main(args) == 2
        assert one_line(capsys.readouterr().err).startswith(head + expected)


# -- the router and the sweep ---------------------------------------------------------------


def test_router_refuses_a_bad_endpoint(capsys: pytest.CaptureFixture[str]) -> None:
    from trackshift.tools.router import main

    assert main(["--listen", "tcp/127.0.0.1"]) == 2
    assert one_line(capsys.readouterr().err).startswith(
        "trackshift router: --listen 'tcp/127.0.0.1': ADDRESS:PORT needed"
    )


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["--train-steps", "100000000000000000000"], f"train-steps: an integer in 1..{MAX_STEPS}"),
        (["--eval-steps", "0"], f"eval-steps: an integer in 1..{MAX_STEPS}"),
        (["--num-seeds", "1000000"], "num-seeds: an integer in 1..1000"),
        (["--num-seeds", "2", "--seed-base", "-1"], "seed-base: the seeds"),
        (["--num-seeds", "2", "--seed-base", str(MAX_SEED)], "seed-base: the seeds"),
        (["--seeds", "1,1"], "seeds: need distinct seeds, got [1, 1]"),
        (["--seeds", f"1,{MAX_SEED + 1}"], f"seeds: each an integer in 0..{MAX_SEED}"),
        (["--jobs", "100000"], "jobs: an integer in 1..256"),
    ],
)
def test_sweep_refuses_bad_options(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], expected: str
) -> None:
    from trackshift.run.sweep import main

    out = tmp_path / "out"
    argv = ["--presets", "qtable", "--out", str(out), "--no-report"]
    if not any(a.endswith("seeds") for a in args):
        argv += ["--seeds", "1,2"]
    assert main([*argv, *args]) == 2
    assert one_line(capsys.readouterr().err).startswith(f"trackshift sweep: {expected}")
    assert not out.exists()


def test_sweep_resolves_its_config_before_the_first_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trackshift.run.sweep import main

    out = tmp_path / "out"
    config = write(tmp_path, "exp.toml", "[experiment]\nchekpoint_every = 10\n")
    argv = ["--presets", "qtable", "--seeds", "1", "--out", str(out), "--config", config]
    assert main(argv) == 2
    message = one_line(capsys.readouterr().err)
    assert message.startswith(f"trackshift sweep: {config}: [experiment].chekpoint_every:")
    assert not out.exists()


# -- tracks ---------------------------------------------------------------------------------


def straight(length: float) -> dict:  # type: ignore[type-arg]
    return {"type": "straight", "length": length}


def left(radius: float, angle: float) -> dict:  # type: ignore[type-arg]
    return {"type": "arc", "radius": radius, "angle_deg": angle, "direction": "left"}


def track_error(data: object) -> str:
    with pytest.raises(TrackError) as info:
        parse_track(data, source="t.json")
    return one_line(str(info.value))


@pytest.mark.parametrize(
    "data",
    [
        CROSSING,
        {**CROSSING, "closed": True},
        # A figure of eight closed by segments: 3 m, 270 degrees, crossing back over the straight.
        {"segments": [straight(3), left(1, 270), straight(3)]},
        # A lap and on: the straight after a full circle runs over the circle's start.
        {"segments": [left(1, 360), straight(1)]},
        # Back over itself.
        {"points": [[0, 0], [1, 0], [0.5, 0]]},
        # A T: the last edge ends on the first.
        {"points": [[0, 0], [2, 0], [1, 1], [1, 0]]},
        # Closed, crossing between its first and last edges' neighbours.
        {"closed": True, "points": [[0, 0], [2, 0], [2, 1], [1, -1], [0, 1]]},
    ],
)
def test_self_crossing_tracks_are_refused(data: object) -> None:
    message = track_error(data)
    assert message.startswith("track t.json: field ")
    assert "the centre line crosses itself" in message


@pytest.mark.parametrize(
    "data",
    [
        {"closed": True, "segments": [left(1, 360)]},
        {"closed": True, "segments": [straight(3), left(1, 180), straight(3), left(1, 180)]},
        {"points": [[0, 0], [1, 0], [1, 1], [0, 1], [0, 0.01]]},  # a near miss
        {"segments": [straight(0.5), left(0.0125, 180), straight(0.5)]},  # a hairpin, 2.5 cm
    ],
)
def test_tracks_that_keep_apart_from_themselves_are_accepted(data: object) -> None:
    parse_track(data, source="t.json")


@pytest.mark.parametrize("name", ["straight", "zero", "slalom"])
def test_builtin_tracks_pass_every_check(name: str) -> None:
    load_track(name)


@pytest.mark.parametrize(
    ("data", "field", "problem"),
    [
        ({"segments": [{"repeat": 100_000_000, "segments": [straight(1)]}]},
         "segments[0].repeat", f"an integer in 1..{MAX_REPEAT}"),
        ({"segments": [{"repeat": 1e8, "segments": [straight(1)]}]},
         "segments[0].repeat", "got 100000000.0"),
        ({"segments": [{"repeat": 100, "segments": [{"repeat": 100, "segments": [straight(1)]}]}]},
         "segments[0]", f"longer than {MAX_LENGTH:g} m"),
        ({"segments": [straight(MAX_LENGTH + 1)]}, "segments[0].length", "must lie in 0.."),
        ({"segments": [straight(math.nan)]}, "segments[0].length", "finite"),
        ({"segments": [straight(math.inf)]}, "segments[0].length", "finite"),
        ({"segments": [left(1, 720)]}, "segments[0].angle_deg", "0..360"),
        ({"segments": [left(1e6, 1)]}, "segments[0].radius", "must lie in 0.."),
        ({"segments": [{**straight(1), "radius": 2}]}, "segments[0].radius", "unknown field"),
        ({"segments": [straight(1)], "width": 2.0}, "width", "must lie in 0..0.5"),
        ({"segments": [straight(1)], "width": math.nan}, "width", "finite"),
        ({"segments": [straight(1)], "start": {"x": 1e9}}, "start.x", "must lie in"),
        ({"segments": [straight(1)], "start": {"heading": 90}}, "start.heading", "unknown"),
        ({"segments": [straight(1)], "start_s": math.inf}, "start_s", "finite"),
        ({"points": [[0, 0]] * (MAX_POINTS + 1)}, "points", f"2..{MAX_POINTS}"),
        ({"points": [[0, 0], [1, "a"]]}, "points", "pairs of numbers"),
        ({"points": [[0, 0], [1, math.nan]]}, "points", "finite"),
        ({"points": [[0, 0], [600, 0], [0, 0.5]]}, "points", f"longer than {MAX_LENGTH:g} m"),
        ({"points": [[0, 0], [20, 0], [20, 20]]}, "points", "floor image would be"),
        ({"segments": [straight(1)], "description": 3}, "description", "a string"),
    ],
)  # fmt: skip
def test_track_sizes_and_types_are_bounded(data: object, field: str, problem: str) -> None:
    message = track_error(data)
    assert message.startswith(f"track t.json: field {field!r}: ") and problem in message


def test_an_oversized_track_file_is_not_read(tmp_path: Path) -> None:
    path = tmp_path / "big.json"
    with path.open("wb") as f:
        f.truncate(MAX_FILE_BYTES + 1)
    with pytest.raises(TrackError, match=r"big\.json: the file is \d+ bytes"):
        load_track(str(path))


def test_algorithm_choices_are_the_deep_agents_of_the_registry(
    capsys: pytest.CaptureFixture[str],
) -> None:
    from services.learner.agents import AGENTS, AgentSpec, deep_algorithms
    from trackshift.run.up import build_parser
    from trackshift.tools import describe

    assert deep_algorithms() == ("dqn", "double")
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--algorithm", "qtable"])  # takes no method: not a choice
    AGENTS.add("probe", AgentSpec(AGENTS["dqn"].make, strategies=True))
    try:
        assert build_parser().parse_args(["--algorithm", "probe"]).algorithm == "probe"
        assert describe.main(["--preset", "dqn-er", "--algorithm", "probe"]) == 0
        assert re.search(r"^  algorithm +probe$", capsys.readouterr().out, re.MULTILINE)
    finally:
        AGENTS.remove("probe")
