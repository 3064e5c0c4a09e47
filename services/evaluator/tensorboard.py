"""TensorBoard event files of a run (``[evaluator].tensorboard = true``): the rows of
``metrics.csv`` as scalars, in ``RUN/tensorboard/``. Needs the optional ``tensorboard`` package
(``pip install 'trackshift[tensorboard]'``); file I/O only."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

from services.common.config_file import ConfigError
from services.evaluator.metrics_csv import Row

TENSORBOARD = "tensorboard"
"""The folder's name in the run directory."""
MISSING = (
    "[evaluator].tensorboard: the tensorboard package is not installed "
    "(pip install 'trackshift[tensorboard]', or set tensorboard = false)"
)

SCALARS: dict[str, tuple[str, ...]] = {
    "train": ("reward_per_step", "line_losses"),
    "learner": ("epsilon", "loss", "steps_per_s"),
    "episode": ("episode_return", "episode_length"),
    "curve": ("reward_per_step",),
}
"""The columns of each row kind that become scalars (tag ``<kind>/<column>``); a matrix cell's
tag is ``matrix/setting<j>-<track>`` (its x is the policy's training step)."""


def check_available() -> None:
    """Whether event files can be written.

    :raises ConfigError: the ``tensorboard`` package is missing (the field named).
    """
    if importlib.util.find_spec("tensorboard") is None:
        raise ConfigError(MISSING)


class TensorBoardLog:
    """Event files in ``folder`` (``torch.utils.tensorboard.SummaryWriter``).

    :param folder: where they go.
    :param purge_step: events of earlier writers at this step or after it, which the run writes
        again, are hidden by TensorBoard (a resumed run's next training step; 0 for a start).
    :raises ConfigError: the ``tensorboard`` package is missing.
    """

    def __init__(self, folder: Path, purge_step: int = 0) -> None:
        check_available()
        from torch.utils.tensorboard import SummaryWriter

        self._writer: Any = SummaryWriter(str(folder), purge_step=purge_step)

    def write(self, row: Row) -> None:
        """The row's scalars (None and empty values are left out)."""
        kind, step = str(row["kind"]), int(row["step"])
        if kind == "matrix":
            tag = f"matrix/setting{row['setting']}-{row['track']}"
            self._writer.add_scalar(tag, float(row["reward_per_step"]), step)
            return
        for column in SCALARS[kind]:
            value = row.get(column)
            if value is not None:
                self._writer.add_scalar(f"{kind}/{column}", float(value), step)

    def flush(self) -> None:
        self._writer.flush()

    def close(self) -> None:
        self._writer.close()
