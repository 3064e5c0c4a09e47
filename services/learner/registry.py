"""A named registry: the one list of the values a config field may take.

Each registry lives in the module that owns its entries (strategies, agents, epsilon schedules)
and is filled there, by a decorator such as ``@register`` or at definition; the config validates
against it, so a new entry is valid as soon as its module registers it.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import TypeVar

T = TypeVar("T")


class Registry(Mapping[str, T]):
    """name -> entry, refusing a name registered twice.

    :param kind: what the entries are (for messages), e.g. "method".
    :param entries: the initial entries.
    """

    def __init__(self, kind: str, entries: Mapping[str, T] | None = None) -> None:
        self.kind = kind
        self._entries: dict[str, T] = {}
        for name, entry in (entries or {}).items():
            self.add(name, entry)

    def add(self, name: str, entry: T) -> None:
        """Register ``entry`` under ``name``.

        :raises ValueError: if ``name`` is taken.
        """
        if name in self._entries:
            raise ValueError(f"{self.kind} {name!r} is registered twice")
        self._entries[name] = entry

    def remove(self, name: str) -> None:
        """Forget ``name`` (for tests that register a temporary entry)."""
        del self._entries[name]

    def known(self) -> str:
        """The names, comma-separated (for error messages)."""
        return ", ".join(self._entries)

    def __getitem__(self, name: str) -> T:
        return self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)
