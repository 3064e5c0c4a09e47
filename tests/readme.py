"""The README's code blocks, found by the heading they follow, for the tests that run them."""

from __future__ import annotations

from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def python_blocks(heading: str) -> list[str]:
    """The ```python blocks of README.md's section ``heading`` (up to the next ``## `` heading).

    :param heading: the section's heading line, e.g. ``"## Use a trained policy"``.
    :raises AssertionError: no such heading, or no Python block under it.
    """
    lines = README.read_text(encoding="utf-8").splitlines()
    assert heading in lines, f"README.md has no heading {heading!r}"
    section = lines[lines.index(heading) + 1 :]
    end = next((i for i, line in enumerate(section) if line.startswith("## ")), len(section))
    blocks: list[str] = []
    current: list[str] | None = None
    for line in section[:end]:
        if current is None and line.strip() == "```python":
            current = []
        elif current is not None and line.strip() == "```":
            blocks.append("\n".join(current) + "\n")
            current = None
        elif current is not None:
            current.append(line)
    assert blocks, f"README.md's {heading!r} holds no python code block"
    return blocks
