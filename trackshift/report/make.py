"""``trackshift report RUN_DIR... [--out DIR]``: tables and figures from finished runs.

Each argument is a run directory or a directory holding run directories at any depth. Runs are
grouped by preset (``results["preset"]``, not the path), schedule and the ``[learner]`` values
that differ among them (config.json); the report writes
``tables.md`` and ``tables.csv`` (the paper's history / last-policy tables as mean and standard
deviation over runs, plus forgetting and transfer where the runs hold a task x policy matrix) and
PNG figures under ``figures/``. Paths it cannot report (partial runs, foreign or broken files)
are listed with the reason, and the rest is reported. Exit status: 0 when at least one run was
reported, 1 when none was (the reasons are printed), 2 for bad options.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from services.common.options import add_log_level, add_out
from services.common.runtime import setup_logging
from trackshift.report.runs import Run, Skipped, load_runs
from trackshift.report.tables import Group, group_runs, interval_summary, markdown, write_csv


@dataclass
class Report:
    """What one report wrote and left out."""

    out_dir: Path
    runs: list[Run]
    groups: list[Group]
    skipped: list[Skipped]
    figures: list[str] = field(default_factory=list)
    figure_notes: list[str] = field(default_factory=list)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="trackshift report",
        description="Tables (tables.md, tables.csv) and PNG figures from run directories, "
        "grouped by preset, schedule and the learner settings that differ: mean and standard "
        "deviation over runs.",
    )
    p.add_argument(
        "paths", nargs="+", metavar="RUN_DIR", help="a run directory or a folder of them"
    )
    add_out(
        p,
        help="report directory (default: <first path>/report for a folder of runs, "
        "<run dir>/report for one run)",
    )
    p.add_argument("--no-figures", action="store_true", help="tables only (faster)")
    add_log_level(p)
    return p


def make_report(paths: Sequence[str | Path], out_dir: Path, figures: bool = True) -> Report:
    """Load, group, and write tables and figures.

    :param paths: run directories or folders of them.
    :param out_dir: where ``tables.md``, ``tables.csv`` and ``figures/`` go (created).
    :param figures: also draw the PNG figures.
    :returns: what was written and skipped; nothing is written when no run could be loaded.
    """
    runs, skipped = load_runs(paths)
    groups = group_runs(runs)
    report = Report(out_dir, runs, groups, skipped)
    if not runs:
        return report
    out_dir.mkdir(parents=True, exist_ok=True)
    if figures:
        from trackshift.report.figures import write_figures

        log = write_figures(groups, out_dir)
        report.figures, report.figure_notes = log.written, log.notes
    md = markdown(groups, skipped, report.figures)
    if report.figure_notes:
        md += "\n## Figures left out\n\n" + "".join(f"- {n}\n" for n in report.figure_notes)
    (out_dir / "tables.md").write_text(md)
    write_csv(groups, out_dir / "tables.csv")
    return report


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(None if argv is None else list(argv))
    setup_logging("report", args.log_level)
    out = Path(args.out) if args.out else Path(args.paths[0]) / "report"
    report = make_report(args.paths, out, figures=not args.no_figures)
    for s in report.skipped:
        print(f"trackshift report: skipped {s.path}: {s.reason}", file=sys.stderr)
    if not report.runs:
        print("trackshift report: no run could be reported", file=sys.stderr)
        return 1
    for note in report.figure_notes:
        print(f"trackshift report: {note}", file=sys.stderr)
    print(
        f"reported {len(report.runs)} run(s) in {len(report.groups)} group(s) "
        f"({', '.join(g.label for g in report.groups)}); skipped {len(report.skipped)}"
    )
    print(f"tables: {out / 'tables.md'}, {out / 'tables.csv'}; figures: {len(report.figures)}")
    summary = interval_summary(report.groups)
    if summary:
        print("\n" + summary, end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
