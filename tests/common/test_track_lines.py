"""Track centre lines in the run directory: written by the simulator, read back by the evaluator
as data (checked, never trusted)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.common.track_lines import line_path, read_line, write_line


def test_a_line_reads_back_as_written_to_a_tenth_of_a_millimetre(tmp_path: Path) -> None:
    xy = np.column_stack([np.linspace(0.0, 3.0, 601), np.sin(np.linspace(0.0, 3.0, 601))])
    path = write_line(tmp_path, "zero", xy)
    assert path == tmp_path / "tracks" / "zero.json"
    back = read_line(tmp_path, "zero")
    assert back is not None and back.shape == xy.shape
    assert np.abs(back - xy).max() <= 5e-5
    assert read_line(tmp_path, "slalom") is None  # no file: nothing to draw


def test_a_track_named_by_a_path_gets_a_file_of_its_own(tmp_path: Path) -> None:
    a, b = line_path(tmp_path, "my/tracks/loop.json"), line_path(tmp_path, "my_tracks/loop.json")
    assert a.parent == tmp_path / "tracks" and a != b
    write_line(tmp_path, "my/tracks/loop.json", np.zeros((3, 2)))
    assert read_line(tmp_path, "my/tracks/loop.json") is not None


@pytest.mark.parametrize(
    ("text", "problem"),
    [
        ("{not json", "not valid JSON"),
        ('{"track": "other", "points": [[0, 0], [1, 1]]}', "not the line of track 'zero'"),
        ('{"track": "zero", "points": [[0, 0], [1, "x"]]}', "points"),
        ('{"track": "zero", "points": [[0, 0]]}', "2..100000 points"),
        ('{"track": "zero", "points": [[0, 0], [NaN, 1]]}', "not all finite"),
        ("[1, 2]", "not the line of track"),
    ],
)
def test_a_malformed_line_file_is_refused_with_what_is_wrong(
    tmp_path: Path, text: str, problem: str
) -> None:
    path = line_path(tmp_path, "zero")
    path.parent.mkdir(parents=True)
    path.write_text(text)
    with pytest.raises(ValueError, match=problem.replace(".", r"\.")):
        read_line(tmp_path, "zero")
