"""``trackshift describe``: a preset's resolved learner config and, for deep ones, the network."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from services.common.config_file import ConfigError, check_document, load_document, merge
from services.common.options import add_log_level
from services.common.runtime import setup_logging
from services.learner.agents import deep_algorithms
from services.learner.describe import describe
from services.learner.presets import PRESETS
from services.learner.settings import resolve


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="trackshift describe",
        description="Print a preset's resolved learner configuration and its network.",
    )
    p.add_argument("--preset", default=None, help=f"one of: {', '.join(PRESETS)}")
    p.add_argument("--config", help="experiment file whose [learner] overrides apply")
    deep = deep_algorithms()
    p.add_argument("--algorithm", choices=deep, help="switch a deep preset's algorithm")
    add_log_level(p)
    args = p.parse_args(None if argv is None else list(argv))
    setup_logging("describe", args.log_level)
    try:
        doc = load_document(args.config) if args.config else check_document({})
        if args.preset:
            doc = merge(doc, {"experiment": {"preset": args.preset}})
        if args.algorithm:
            doc = merge(doc, {"learner": {"algorithm": args.algorithm}})
        settings = resolve(doc)
    except ConfigError as exc:
        print(f"trackshift describe: {exc}", file=sys.stderr)
        return 2
    print(f"preset: {settings.preset}")
    print(describe(settings.config))
    return 0
