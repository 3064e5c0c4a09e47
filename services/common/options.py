"""Command-line conventions every ``trackshift`` command shares, so they are spelled one way.

- A list option takes a comma-separated list (``--presets qtable,dqn-er``, ``--seeds 1,2,3``);
  the option may also be repeated, each value adding to the list (``--listen A --listen B``).
- ``--log-level`` sets the logging threshold, one of `LOG_LEVELS` (any case).
- ``--out DIR`` names what a command writes (a run, a sweep, a report, a benchmark document);
  the older ``--run-dir`` of ``up`` still works, with a one-line deprecation note.
- ``--set SECTION.KEY=VALUE`` overrides one key of the experiment file
  (`services.common.config_file.set_overrides` parses it).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from typing import Any

LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL")
"""The values of ``--log-level``."""


class ListAction(argparse.Action):
    """Appends the comma-separated items of each occurrence, converted by ``item_type``;
    empty items (``a,,b``, a trailing comma) are dropped, an item outside ``choices`` is
    refused as argparse refuses a choice (exit 2, the option named)."""

    def __init__(
        self,
        option_strings: Sequence[str],
        dest: str,
        item_type: Callable[[str], Any] = str,
        item_choices: Sequence[Any] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(option_strings, dest, **kwargs)
        self.item_type = item_type
        self.item_choices = item_choices

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: str | Sequence[Any] | None,
        option_string: str | None = None,
    ) -> None:
        items: list[Any] = list(getattr(namespace, self.dest, None) or [])
        for text in str(values).split(","):
            text = text.strip()
            if not text:
                continue
            try:
                item = self.item_type(text)
            except ValueError:
                parser.error(f"{option_string}: not a valid item: {text!r}")
            if self.item_choices is not None and item not in self.item_choices:
                known = ", ".join(map(str, self.item_choices))
                parser.error(f"{option_string}: unknown {text!r}; choose from {known}")
            items.append(item)
        setattr(namespace, self.dest, items)


def add_list(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    flag: str,
    *,
    help: str,
    metavar: str = "A,B",
    item_type: Callable[[str], Any] = str,
    choices: Sequence[Any] | None = None,
    required: bool = False,
) -> None:
    """A list option (`ListAction`): comma-separated, repeatable; ``[]`` when not given.

    :param flag: the option, e.g. ``--presets``.
    :param help: its help text (the list convention is added).
    """
    parser.add_argument(
        flag,
        action=ListAction,
        item_type=item_type,
        item_choices=choices,
        required=required,
        default=[],
        metavar=metavar,
        help=f"{help} (comma-separated; repeatable)",
    )


def add_log_level(parser: argparse.ArgumentParser) -> None:
    """``--log-level`` (default INFO), upper-cased, one of `LOG_LEVELS`."""
    parser.add_argument(
        "--log-level",
        type=str.upper,
        choices=LOG_LEVELS,
        default="INFO",
        metavar="LEVEL",
        help=f"logging threshold: {', '.join(LOG_LEVELS)} (default INFO)",
    )


class _DeprecatedAlias(argparse.Action):
    """Stores into the new option's dest and says once, on stderr, which spelling to use."""

    def __init__(self, option_strings: Sequence[str], dest: str, new: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, **kwargs)
        self.new = new

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: str | Sequence[Any] | None,
        option_string: str | None = None,
    ) -> None:
        print(
            f"{parser.prog}: {option_string} is deprecated; use {self.new}",
            file=sys.stderr,
            flush=True,
        )
        setattr(namespace, self.dest, values)


def add_out(
    parser: argparse.ArgumentParser,
    *,
    help: str,
    required: bool = False,
    deprecated: Sequence[str] = (),
    metavar: str = "DIR",
    **kwargs: Any,
) -> None:
    """``--out`` (dest ``out``) and the older spellings in ``deprecated``, which still work and
    print a one-line deprecation note.

    :param kwargs: more `add_argument` keywords for ``--out`` (``type``).
    """
    parser.add_argument("--out", required=required, metavar=metavar, help=help, **kwargs)
    for old in deprecated:
        parser.add_argument(
            old,
            dest="out",
            action=_DeprecatedAlias,
            new="--out",
            metavar=metavar,
            help="deprecated spelling of --out",
            **kwargs,
        )


def add_set(parser: argparse.ArgumentParser) -> None:
    """``--set SECTION.KEY=VALUE``, repeatable: one key of the experiment file each."""
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        dest="sets",
        metavar="SECTION.KEY=VALUE",
        help="override one key of the experiment file, e.g. learner.lr=0.01 or "
        "experiment.schedule=appearance; VALUE is a TOML value (a bare word is a string); "
        "checked like the file; repeatable",
    )
