"""``trackshift bench``: the benchmark suite, one table of targets and one JSON document.

Each piece is a script in ``bench/`` that prints one JSON object; this command runs them one after
another as separate processes (so one piece's threads, memory or crash do not disturb the next),
collects their output, checks each performance target and prints a table. ``--quick`` uses tiny
budgets (about a minute; what CI may run as a smoke test: figures are printed, never asserted).
Figures on a shared machine move with its load: each piece records the load average next to it,
and the comparisons are ratios of figures measured in the same run.

Exit status: 0 when every piece ran (whether or not its targets were met: a missed target is a
figure, not a failure), 1 when a piece failed (crashed, timed out, printed no JSON), 2 for a
missing ``bench/``. So CI can run ``--quick`` as a smoke of the whole suite.

The scripts live in the source tree (``bench/`` beside this package), not in an installed wheel.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from services.common.options import add_list, add_log_level, add_out
from services.common.runtime import setup_logging
from services.learner.presets import PRESETS as LEARNER_PRESETS

BENCH_DIR = Path(__file__).resolve().parents[2] / "bench"
PRESETS = tuple(LEARNER_PRESETS)
QTABLE_PRESETS = tuple(n for n, c in LEARNER_PRESETS.items() if c.algorithm == "qtable")
CL_PRESETS = tuple(n for n, c in LEARNER_PRESETS.items() if c.method not in ("none", "er"))
"""The continual-learning methods' presets (not plain replay)."""


@dataclass(frozen=True)
class Budgets:
    """How long each piece runs."""

    sim_steps: int
    """Steps per track of the in-process simulator benchmark."""
    rtt_n: int
    """Zenoh round trips per variant."""
    codec_number: int
    """Calls per codec timing."""
    qtable_steps: int
    """Training steps a sub-task of the Q-table presets' end-to-end runs."""
    deep_steps: int
    """Training steps a sub-task of the deep presets' end-to-end runs."""
    eval_steps: int
    """Evaluation steps per frozen policy of the end-to-end runs."""
    realtime_steps: int
    """Training steps a sub-task of the realtime run (5 per second of wall time)."""
    sb3_steps: int
    """Steps of the Stable-Baselines3 run."""
    profile: bool
    """Profile the services with py-spy."""
    paper: bool
    """Run the paper protocol (150,000 + 15,000 steps) with the Q-table."""
    scaling_envs: tuple[int, ...] = (1, 2, 4, 8)
    """Training envs N of the scaling piece (dqn-er; the first is the ratios' base)."""
    scaling_steps: int = 1000
    """Training steps a sub-task of each scaling run, over all its envs."""


QUICK = Budgets(1000, 300, 1000, 300, 100, 100, 5, 300, profile=False, paper=False,
                scaling_envs=(1, 2), scaling_steps=100)  # fmt: skip
FULL = Budgets(10_000, 2000, 20_000, 5000, 1000, 500, 100, 3000, profile=True, paper=True)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trackshift bench",
        description="Benchmarks: simulator, Zenoh round trip, codec, end to end per preset, "
        "in-process ratio, realtime clock, Stable-Baselines3, profiles.",
    )
    p.add_argument("--quick", action="store_true", help="tiny budgets: about a minute")
    add_out(p, type=Path, metavar="FILE", help="write the JSON document here (else print it)")
    add_list(
        p,
        "--presets",
        choices=PRESETS,
        help="presets of the end-to-end piece (default: all; --quick: qtable,dqn-er)",
    )
    p.add_argument("--no-profile", action="store_true", help="skip the py-spy profiles")
    p.add_argument("--no-paper", action="store_true", help="skip the paper-protocol Q-table run")
    add_log_level(p)
    return p


def run_piece(script: str, args: Sequence[str], timeout_s: float = 7200) -> dict[str, Any]:
    """Run ``bench/<script>`` and parse the JSON it prints; ``{"error": ...}`` if it fails."""
    argv = [sys.executable, str(BENCH_DIR / script), *args]
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return {"error": f"{script}: timed out after {timeout_s:.0f} s"}
    took = round(time.perf_counter() - t0, 1)
    if proc.returncode != 0:
        return {"error": f"{script} exited {proc.returncode}", "stderr": proc.stderr[-2000:]}
    try:
        data = json.loads(proc.stdout)
    except ValueError:
        data = None
    if not isinstance(data, dict):
        return {"error": f"{script}: no JSON object on stdout", "stdout": proc.stdout[-2000:]}
    data["piece_wall_s"] = took
    data["command"] = " ".join([".venv/bin/python", f"bench/{script}", *args])
    return data


def _get(data: Any, *path: str | int) -> Any:
    for key in path:
        if isinstance(data, dict) and key in data:
            data = data[key]
        else:
            return None
    return data


def _row(
    target: str, measured: Any, met: bool | None, command: str, note: str = ""
) -> dict[str, Any]:
    return {"target": target, "measured": measured, "met": met, "command": command, "note": note}


def targets(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """Each performance target against the figures in ``doc`` (``met`` None: not measured)."""
    rows: list[dict[str, Any]] = []
    sim = doc.get("simulator", {})
    per_track = {t: _get(sim, "default", t) for t in ("straight", "zero", "slalom")}
    if all(v is not None for v in per_track.values()):
        # bench/sim.py reports {"wall": .., "cpu": ..} per track (older versions: one number).
        def fig(v: Any, k: str) -> float:
            return float(v[k] if isinstance(v, dict) else v)

        wall = {t: fig(v, "wall") for t, v in per_track.items()}
        cpu = {t: fig(v, "cpu") for t, v in per_track.items()}
        rows.append(
            _row(
                "simulator >= 10,000 steps/s per track (default world)",
                "wall "
                + ", ".join(f"{t} {v:.0f}" for t, v in wall.items())
                + "; CPU "
                + ", ".join(f"{t} {v:.0f}" for t, v in cpu.items()),
                min(wall.values()) >= 10_000,
                sim.get("command", ""),
                "wall clock is the target; CPU-time rate shown for the machine's load",
            )
        )
    e2e = _get(doc, "end_to_end", "presets") or {}
    cmd = _get(doc, "end_to_end", "command") or ""

    def rate(p: str) -> float | None:
        value = _get(e2e, p, "end_to_end", "timing", "train_steps_per_s")
        return float(value) if isinstance(value, (int, float)) else None

    def in_process_rate(p: str) -> float | None:
        r = _get(e2e, p, "in_process", "steps_per_s")
        return None if r is None else float(r)

    for preset, floor_rate, floor_ratio in (("qtable", 3000, 0.6), ("dqn-er", 350, 0.85)):
        if preset not in e2e:
            continue
        r, ratio = rate(preset), _get(e2e, preset, "ratio")
        rows.append(
            _row(
                f"{preset} end to end >= {floor_rate} steps/s",
                None if r is None else round(r, 1),
                None if r is None else r >= floor_rate,
                cmd,
            )
        )
        rows.append(
            _row(
                f"{preset} end to end / in process >= {floor_ratio}",
                ratio,
                None if ratio is None else ratio >= floor_ratio,
                cmd,
                "both results.json's training rate, the same experiment",
            )
        )
    ip_qtable = in_process_rate("qtable")
    if "qtable" in e2e:
        rows.append(
            _row(
                "qtable in process >= 8,000 steps/s",
                None if ip_qtable is None else round(ip_qtable, 1),
                None if ip_qtable is None else ip_qtable >= 8000,
                cmd,
                "first training frame to the schedule's end, evaluations included; one core",
            )
        )
    for preset in CL_PRESETS:
        if preset in e2e:
            r = rate(preset)
            rows.append(
                _row(
                    f"{preset} end to end >= 250 steps/s",
                    None if r is None else round(r, 1),
                    None if r is None else r >= 250,
                    cmd,
                )
            )
    paper = doc.get("paper_protocol")
    if paper:
        wall = paper.get("total_wall_s")
        rows.append(
            _row(
                "paper protocol (150k + 15k) Q-table < 90 s",
                wall,
                None if wall is None or "error" in paper.get("up", {}) else wall < 90,
                paper.get("command", ""),
                "whole `trackshift up` command, start-up included",
            )
        )
    dqn_t = _get(e2e, "dqn-er", "end_to_end", "timing") or {}
    if dqn_t.get("train_steps_per_s") and dqn_t.get("eval_steps_per_s"):
        est = 150_000 / dqn_t["train_steps_per_s"] + 15_000 / dqn_t["eval_steps_per_s"]
        rows.append(
            _row(
                "paper protocol dqn-er < 10 min",
                f"~{est:.0f} s (extrapolated)",
                est < 600,
                cmd,
                "not run: 150k / measured train rate + 15k / measured eval rate (an upper "
                "bound: evaluations overlap training)",
            )
        )
    rt = doc.get("realtime", {})
    if "rate_error_pct" in rt:
        rows.append(
            _row(
                "realtime 5 Hz within 1%",
                f"{rt['clock']['rate_hz']:.4f} Hz ({rt['rate_error_pct']}% off)",
                rt["rate_error_pct"] <= 1.0,
                rt.get("command", ""),
            )
        )
        rows.append(
            _row(
                "realtime jitter p99 < 5 ms",
                f"p50 {rt['lateness_p50_ms']} ms, p99 {rt['lateness_p99_ms']} ms",
                rt["lateness_p99_ms"] < 5.0,
                rt.get("command", ""),
            )
        )
    sb3 = doc.get("sb3", {})
    dqn_rate, ip_dqn = rate("dqn-er"), in_process_rate("dqn-er")
    if sb3.get("steps_per_s") and ip_dqn:
        ratio = ip_dqn / sb3["steps_per_s"]
        doc["sb3_ratio_in_process"] = round(ratio, 3)
        rows.append(
            _row(
                "dqn-er in process / SB3 DQN in process >= 1.0",
                f"{ratio:.2f} ({ip_dqn:.0f} vs {sb3['steps_per_s']:.0f} steps/s)",
                ratio >= 1.0,
                sb3.get("command", ""),
                "same network and batch; the in-process run evaluates too",
            )
        )
    if sb3.get("steps_per_s") and dqn_rate:
        ratio = dqn_rate / sb3["steps_per_s"]
        doc["sb3_ratio"] = round(ratio, 3)
        rows.append(
            _row(
                "dqn-er over Zenoh / SB3 DQN in process >= 1.0",
                f"{ratio:.2f} ({dqn_rate:.0f} vs {sb3['steps_per_s']:.0f} steps/s)",
                ratio >= 1.0,
                sb3.get("command", ""),
            )
        )
    scaling = {r.get("train_envs"): r for r in _get(doc, "scaling", "runs") or []}
    base, four = _get(scaling, 1, "steps_per_s"), _get(scaling, 4, "steps_per_s")
    figures = ", ".join(
        f"N={n} {r['steps_per_s']:.0f}" for n, r in scaling.items() if r.get("steps_per_s")
    )
    rows.append(
        _row(
            "N = 4 envs >= 2x N = 1 (dqn-er)",
            f"{four / base:.2f}x ({figures} steps/s)" if base and four else figures or None,
            four / base >= 2.0 if base and four else None,
            _get(doc, "scaling", "command") or "",
            "all envs' steps a second; the simulators one process per env",
        )
    )
    return rows


def format_table(doc: dict[str, Any]) -> str:
    """The human-readable summary: targets, then the other figures."""
    lines = [f"machine: {json.dumps(doc.get('machine', {}))}", ""]
    width = max(len(r["target"]) for r in doc["targets"])
    for r in doc["targets"]:
        mark = {True: "ok  ", False: "MISS", None: "--  "}[r["met"]]
        lines.append(f"{mark} {r['target']:<{width}}  {r['measured']}")
    lines.append("")
    zr = doc.get("zenoh_rtt", {})
    for variant in ("batched", "express"):
        if variant in zr:
            v = zr[variant]
            lines.append(
                f"zenoh round trip 2 KB + cmd ({variant}): median {v['median_ms']} ms, "
                f"p99 {v['p99_ms']} ms"
            )
    codec = doc.get("codec", {})
    if "frame_encode_us" in codec:
        lines.append(
            f"codec: frame encode {codec['frame_encode_us']:.1f} us, decode "
            f"{codec['frame_decode_us']:.1f} us; command encode {codec['command_encode_us']:.1f}"
            f" us, decode {codec['command_decode_us']:.1f} us; per step {codec['per_step_us']} us"
        )
    e2e = _get(doc, "end_to_end", "presets") or {}
    if e2e:
        lines.append("")
        lines.append(
            f"{'preset':<14}{'e2e st/s':>10}{'in-proc':>10}{'ratio':>8}"
            f"{'eval st/s':>11}{'RSS sim/learn/eval MiB':>26}"
        )
        for p, d in e2e.items():
            t = _get(d, "end_to_end", "timing") or {}
            ip = d.get("in_process", {})
            rss = [
                _get(d, "end_to_end", "services", s, "peak_rss_mib")
                for s in ("simulator", "learner", "evaluator")
            ]
            rss_s = "/".join("?" if x is None else f"{x:.0f}" for x in rss)

            def num(x: Any) -> str:
                return "?" if x is None else f"{x:.0f}"

            lines.append(
                f"{p:<14}{num(t.get('train_steps_per_s')):>10}"
                f"{num(ip.get('steps_per_s')):>10}"
                f"{d.get('ratio', '?')!s:>8}{num(t.get('eval_steps_per_s')):>11}{rss_s:>26}"
            )
    errors = failed_pieces(doc)
    if errors:
        lines.append("")
        lines.append("pieces that failed: " + ", ".join(errors))
    return "\n".join(lines)


def failed_pieces(doc: dict[str, Any]) -> list[str]:
    """The pieces of ``doc`` that did not produce their figures."""
    return [
        k
        for k, v in doc.items()
        if isinstance(v, dict)
        and ("error" in v or (k in ("end_to_end", "scaling") and v.get("errors")))
    ]


def run_all(b: Budgets, presets: Sequence[str]) -> dict[str, Any]:
    """Every piece in turn; the collected document with its targets."""
    sys.path.insert(0, str(BENCH_DIR.parent))
    from bench.machine import describe

    doc: dict[str, Any] = {"bench": "trackshift", "machine": describe(), "budgets": b.__dict__}
    doc["simulator"] = run_piece("sim.py", ["--steps", str(b.sim_steps), "--repeat", "1"])
    doc["zenoh_rtt"] = run_piece("zenoh_rtt.py", ["--n", str(b.rtt_n)])
    doc["codec"] = run_piece("codec.py", ["--number", str(b.codec_number)])
    # Q-table and deep presets get different budgets: one e2e call per group.
    groups = [
        [p for p in presets if p in QTABLE_PRESETS],
        [p for p in presets if p not in QTABLE_PRESETS],
    ]
    merged: dict[str, Any] = {"bench": "end_to_end", "presets": {}, "commands": []}
    for group, steps in zip(groups, (b.qtable_steps, b.deep_steps), strict=True):
        if not group:
            continue
        args = ["--presets", *group, "--train-steps", str(steps), "--eval-steps"]
        res = run_piece("end_to_end.py", [*args, str(b.eval_steps)])
        if "error" in res:
            merged.setdefault("errors", []).append(res)
        merged["presets"].update(res.get("presets", {}))
        merged["commands"].append(res.get("command", ""))
    merged["command"] = " ; ".join(merged["commands"])
    doc["end_to_end"] = merged
    doc["realtime"] = run_piece(
        "realtime.py", ["--train-steps", str(b.realtime_steps), "--eval-steps", "5"]
    )
    doc["sb3"] = run_piece("sb3_compare.py", ["--steps", str(b.sb3_steps)])
    envs = [str(n) for n in b.scaling_envs]
    doc["scaling"] = run_piece(
        "scaling.py",
        ["--envs", *envs, "--train-steps", str(b.scaling_steps), "--eval-steps", str(b.eval_steps)],
    )
    if b.profile:
        doc["profile"] = run_piece("profile_services.py", ["--presets", "qtable", "dqn-er"])
    if b.paper:
        doc["paper_protocol"] = run_piece("paper_protocol.py", ["--preset", "qtable"])
    end = describe()
    doc["machine"]["load_avg_end"] = end["load_avg"]
    # Other work may commit while a long run goes on: the tree at the end tells.
    doc["machine"]["git_end"] = end["git"]
    doc["targets"] = targets(doc)
    return doc


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging("bench", args.log_level)
    if not BENCH_DIR.is_dir():
        print(
            f"trackshift bench: no bench/ directory at {BENCH_DIR} (a source checkout is needed)",
            file=sys.stderr,
        )
        return 2
    b = QUICK if args.quick else FULL
    if args.no_profile or args.no_paper:
        b = Budgets(
            **{
                **b.__dict__,
                "profile": b.profile and not args.no_profile,
                "paper": b.paper and not args.no_paper,
            }
        )
    presets = args.presets or (["qtable", "dqn-er"] if args.quick else list(PRESETS))
    doc = run_all(b, presets)
    print(format_table(doc))
    text = json.dumps(doc, indent=1)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")
        print(f"\nJSON: {args.out}")
    else:
        print(text)
    failed = failed_pieces(doc)
    if failed:
        print(f"trackshift bench: pieces failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0
