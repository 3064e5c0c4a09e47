"""The conventions every ``trackshift`` command shares: ``--version``, ``--log-level``, lists,
``--out`` (``up --run-dir`` still works), seeds as a list, and ``--set`` overrides."""

from __future__ import annotations

import importlib
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import pytest

from trackshift.cli import COMMANDS
from trackshift.cli import main as cli_main

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parents[1]


def test_version_is_the_installed_distributions(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli_main(["--version"]) == 0
    assert capsys.readouterr().out == f"trackshift {metadata.version('trackshift')}\n"


@pytest.mark.slow
def test_version_as_a_process() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "trackshift", "--version"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"trackshift {metadata.version('trackshift')}"


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_takes_log_level(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    module, func, _ = COMMANDS[name]
    with pytest.raises(SystemExit) as done:
        getattr(importlib.import_module(module), func)(["--help"])
    assert done.value.code == 0
    assert "--log-level LEVEL" in capsys.readouterr().out


@pytest.mark.parametrize("name", ["up", "sweep", "report", "bench"])
def test_output_directory_is_out_everywhere(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    module, func, _ = COMMANDS[name]
    with pytest.raises(SystemExit):
        getattr(importlib.import_module(module), func)(["--help"])
    assert "--out " in capsys.readouterr().out


def test_a_bad_log_level_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    from trackshift.report.make import build_parser

    assert build_parser().parse_args(["r", "--log-level", "debug"]).log_level == "DEBUG"
    with pytest.raises(SystemExit) as refused:
        build_parser().parse_args(["r", "--log-level", "chatty"])
    assert refused.value.code == 2
    assert "--log-level" in capsys.readouterr().err


# -- lists ----------------------------------------------------------------------------------


def test_lists_take_commas_and_repeats_alike(capsys: pytest.CaptureFixture[str]) -> None:
    from trackshift.run.up import build_parser as up_parser
    from trackshift.tools.bench import build_parser as bench_parser

    bench = bench_parser()
    assert bench.parse_args(["--presets", "qtable,dqn-er"]).presets == ["qtable", "dqn-er"]
    assert bench.parse_args(["--presets", "qtable", "--presets", "dqn-er"]).presets == [
        "qtable",
        "dqn-er",
    ]
    assert bench.parse_args([]).presets == []  # not given: the default set
    with pytest.raises(SystemExit) as refused:
        bench.parse_args(["--presets", "qtable,nope"])
    assert refused.value.code == 2
    assert "--presets: unknown 'nope'" in capsys.readouterr().err
    a, b = "tcp/127.0.0.1:7501", "tcp/127.0.0.1:7502"
    assert up_parser().parse_args(["--listen", f"{a},{b}"]).listen == [a, b]
    assert up_parser().parse_args(["--listen", a, "--listen", b]).listen == [a, b]


def test_service_endpoints_take_commas_too() -> None:
    from services.common.runtime import service_parser

    a, b = "tcp/127.0.0.1:7501", "tcp/127.0.0.1:7502"
    args = service_parser("learner", "").parse_args(["--connect", f"{a},{b}", "--listen", a])
    assert args.connect == [a, b] and args.listen == [a]


# -- seeds ----------------------------------------------------------------------------------


def _sweep(*argv: str):  # type: ignore[no-untyped-def]
    from trackshift.run.sweep import build_parser, config_from_args

    return config_from_args(build_parser().parse_args(["--presets", "qtable", *argv]))


def test_sweep_seeds_are_a_list_and_num_seeds_a_count(tmp_path: Path) -> None:
    out = ["--out", str(tmp_path / "s")]
    assert _sweep("--seeds", "3,5", *out).seeds == (3, 5)
    assert _sweep("--seeds", "3", "--seeds", "5", *out).seeds == (3, 5)
    assert _sweep("--seeds", "7", *out).seeds == (7,)
    assert _sweep("--num-seeds", "3", *out).seeds == (1, 2, 3)
    assert _sweep("--num-seeds", "2", "--seed-base", "10", *out).seeds == (10, 11)


def test_sweep_takes_seeds_one_way_at_a_time(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trackshift.run.sweep import main

    out = tmp_path / "s"
    for argv in (["--seeds", "1", "--num-seeds", "2"], []):
        with pytest.raises(SystemExit) as refused:
            main(["--presets", "qtable", "--out", str(out), *argv])
        assert refused.value.code == 2
        assert "--seeds" in capsys.readouterr().err
    assert not out.exists()


# -- --out and the old --run-dir ------------------------------------------------------------


def test_up_run_dir_still_works_with_a_note(capsys: pytest.CaptureFixture[str]) -> None:
    from trackshift.run.up import build_parser

    assert build_parser().parse_args(["--out", "r1"]).out == "r1"
    assert capsys.readouterr().err == ""
    assert build_parser().parse_args(["--run-dir", "r2"]).out == "r2"
    assert capsys.readouterr().err.splitlines() == [
        "trackshift up: --run-dir is deprecated; use --out"
    ]


# -- --set ----------------------------------------------------------------------------------


def test_set_overrides_the_file_and_is_checked_like_it(tmp_path: Path) -> None:
    from trackshift.experiment import resolve_experiment
    from trackshift.run.up import build_parser, experiment_document

    cfg = tmp_path / "exp.toml"
    cfg.write_text('[learner]\nlr = 0.5\n[experiment]\nschedule = "paper"\n')
    argv = ["--config", str(cfg), "--preset", "dqn-er", "--set", "learner.lr=0.01"]
    argv += ["--set", "experiment.schedule=appearance", "--set", "learner.batch_size=8"]
    exp = resolve_experiment(experiment_document(build_parser().parse_args(argv)))
    assert exp.learner.config.lr == 0.01
    assert exp.learner.config.batch_size == 8
    assert exp.document["experiment"]["schedule"]["name"] == "appearance"
    # a later --set wins, and a named option wins over --set
    argv = ["--set", "experiment.seed=4", "--set", "experiment.seed=5"]
    assert resolve_experiment(experiment_document(build_parser().parse_args(argv))).sim.seed == 5
    argv += ["--seed", "6"]
    assert resolve_experiment(experiment_document(build_parser().parse_args(argv))).sim.seed == 6


@pytest.mark.parametrize(
    ("item", "expected"),
    [
        ("learner.nope=1", "[learner].nope: unknown learner field"),
        ("experiment.bogus=1", "--set: [experiment].bogus: unknown key"),
        ("nope.x=1", "--set: unknown section [nope]"),
        ("lr=0.01", "--set 'lr=0.01': SECTION.KEY=VALUE needed"),
        ("learner.lr", "--set 'learner.lr': SECTION.KEY=VALUE needed"),
        ("learner.lr=fast", "[learner].lr: expected float, got str 'fast'"),
    ],
)
def test_up_refuses_a_bad_set_naming_the_key(
    item: str, expected: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trackshift.run.up import main

    run_dir = tmp_path / "run"
    assert main(["--out", str(run_dir), "--preset", "dqn-er", "--set", item, "--quiet"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"trackshift up: {expected}"), line
    assert not run_dir.exists()


def test_sweep_passes_set_to_every_run_and_checks_it_first(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from trackshift.run.sweep import main

    cfg = _sweep("--seeds", "1", "--out", str(tmp_path / "s"), "--set", "learner.lr=0.01")
    assert cfg.overrides()[-2:] == ["--set", "learner.lr=0.01"]
    out = tmp_path / "refused"
    argv = ["--presets", "dqn-er", "--seeds", "1", "--out", str(out), "--set", "learner.lrr=1"]
    assert main(argv) == 2
    assert "[learner].lrr: unknown learner field" in capsys.readouterr().err
    assert not out.exists()


# -- the docs list the options ---------------------------------------------------------------


@pytest.mark.parametrize("name", ["up", "sweep", "health"])
def test_every_option_is_documented(name: str) -> None:
    import re

    module = importlib.import_module(COMMANDS[name][0])
    parser = module.build_parser()
    options = set(re.findall(r"(?<![\w-])--[a-z][a-z-]+", parser.format_help())) - {"--help"}
    assert "--log-level" in options
    docs = (ROOT / "README.md").read_text() + "".join(
        p.read_text() for p in sorted((ROOT / "docs").glob("*.md"))
    )
    missing = sorted(o for o in options if not re.search(re.escape(o) + r"(?![\w-])", docs))
    assert missing == [], f"trackshift {name}: options in no doc: {missing}"


def test_up_and_sweep_pass_the_log_level_on(tmp_path: Path) -> None:
    from trackshift.run.up import service_commands

    cmds, _ = service_commands(tmp_path / "config.json", tmp_path, [], log_level="DEBUG")
    for argv in cmds.values():
        assert argv[argv.index("--log-level") + 1] == "DEBUG"
    cmds, _ = service_commands(tmp_path / "config.json", tmp_path, [])
    assert all("--log-level" not in argv for argv in cmds.values())  # INFO: the default
    cfg = _sweep("--seeds", "1", "--out", str(tmp_path / "s"), "--log-level", "warning")
    assert cfg.overrides()[-2:] == ["--log-level", "WARNING"]
