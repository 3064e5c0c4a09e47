"""Rerun recordings of a run: what the evaluator logs while the run goes.

`RunRecorder` writes one ``.rrd`` file through its own `rerun.RecordingStream` (never the global
one, so several recordings can live in one process). Entity paths and the default layout are in
`services.evaluator.blueprint`; `docs/RECORDINGS.md` is the user's guide. Reading, verifying and
repairing a written file is `trackshift.tools.rrd`'s.

Cost. A row-wise ``rr.log`` of a scalar costs about 40 us here (two ``set_time`` calls included),
too much for a reward at every training step at thousands of steps/s. So every per-step series is
buffered in Python (plain list appends) and sent as columns (`send_columns`, ~0.5 us a row) when
the recorder flushes. Camera images are decimated (``camera_every``) and batched the same way.

Durability (measured with rerun-sdk 0.41 on Linux, see the SIGKILL test):
- Rerun batches rows in a background thread and writes them on its own 200 ms tick; rows logged
  less than a tick before a SIGKILL are lost unless `RecordingStream.flush` ran.
- After ``flush()`` the bytes are in the kernel: a SIGKILL loses nothing flushed.
- The RRD footer (chunk manifest) is written only when the file sink is finalized (``close``).
  A killed run's file has none: ``rerun rrd verify`` reports "Missing RRD footer" and fails, while
  ``rerun rrd verify --check-footers=false`` (the loadability check) passes, ``RrdReader.stream()``
  reads it by a full scan, and `repair_recording` (``rerun rrd merge``) rewrites it with a footer.
  (The native viewer was not tried here: no display.)
- A kill during a background write could leave a partial last message (simulated by truncating a
  file): the Python reader then refuses the whole file, ``rerun rrd merge --continue-on-error``
  (`repair_recording`) keeps every message before it.
- A normal interpreter exit without ``close()`` is covered by an ``atexit`` hook; a SIGTERM with
  the default handler ends the process like a SIGKILL (no Python cleanup runs).
Hence the flush policy: the Python buffers are sent and the stream flushed every ``flush_every``
logging calls and at least every ``flush_interval`` seconds (checked on each call), so a SIGKILL
loses at most that much.
"""

from __future__ import annotations

import atexit
import logging
import math
import threading
import time
import weakref
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import numpy as np
import rerun as rr

from protocol.actions import N_ACTIONS
from protocol.deviation import normalised_deviation
from services.evaluator import blueprint as bp
from services.evaluator.settings import viewer_listening

log = logging.getLogger(__name__)

# A robot moves at most 0.1 m/s * 0.2 s = 2 cm a control step; a larger jump between two
# evaluation steps is a reset to the start pose, which must not be drawn as a trajectory segment.
_RESET_JUMP_M = 0.1

_ROBOT_RADIUS_M = 0.0475  # half the 9.5 cm chassis
_LINE_RADIUS_M = 0.0125  # half the 2.5 cm line
_TRAJECTORY_RADIUS_M = 0.004
_TRACK_COLOUR = (40, 40, 40)
_ROBOT_COLOUR = (255, 140, 0)
_TRAJECTORY_COLOUR = (30, 110, 230)

ColumnMaker = Callable[[list[Any]], Iterable[Any]]


def _scalar_columns(values: list[Any]) -> Iterable[Any]:
    return rr.Scalars.columns(scalars=np.asarray(values, dtype=np.float64))


def _point_columns(values: list[Any]) -> Iterable[Any]:
    return rr.Points2D.columns(positions=np.asarray(values, dtype=np.float32).reshape(-1, 2))


def _segment_columns(values: list[Any]) -> Iterable[Any]:
    return rr.LineStrips2D.columns(strips=np.asarray(values, dtype=np.float32).reshape(-1, 2, 2))


def _image_columns(values: list[Any]) -> Iterable[Any]:
    return rr.Image.columns(buffer=np.stack(values).reshape(len(values), -1))


def _episode_columns(values: list[Any]) -> Iterable[Any]:
    # (return, marker size): the paper's figure sizes each episode's point by its length.
    arr = np.asarray(values, dtype=np.float64).reshape(-1, 2)
    return [
        *rr.Scalars.columns(scalars=arr[:, 0]),
        *rr.SeriesPoints.columns(marker_sizes=arr[:, 1].astype(np.float32)),
    ]


@dataclass
class _Series:
    """Rows of one entity waiting to be sent as columns."""

    entity: str
    make_columns: ColumnMaker
    with_sim_time: bool = True
    with_episode: bool = False
    timeline: str = bp.STEP_TIMELINE
    """The sequence timeline of its rows (``eval_step`` for an evaluation's)."""
    steps: list[int] = field(default_factory=list)
    sim_times: list[float] = field(default_factory=list)
    episodes: list[int] = field(default_factory=list)
    values: list[Any] = field(default_factory=list)

    def append(self, step: int, value: Any, sim_time: float = 0.0, episode: int = 0) -> None:
        self.steps.append(step)
        self.values.append(value)
        if self.with_sim_time:
            self.sim_times.append(sim_time)
        if self.with_episode:
            self.episodes.append(episode)

    def send(self, streams: Sequence[rr.RecordingStream]) -> None:
        if not self.steps:
            return
        indexes = [rr.TimeColumn(self.timeline, sequence=np.asarray(self.steps, np.int64))]
        if self.with_sim_time:
            indexes.append(
                rr.TimeColumn(bp.SIM_TIME_TIMELINE, duration=np.asarray(self.sim_times, np.float64))
            )
        if self.with_episode:
            episodes = np.asarray(self.episodes, np.int64)
            indexes.append(rr.TimeColumn(bp.EPISODE_TIMELINE, sequence=episodes))
        columns = list(self.make_columns(self.values))
        for stream in streams:
            stream.send_columns(self.entity, indexes=indexes, columns=columns)
        self.steps.clear()
        self.sim_times.clear()
        self.episodes.clear()
        self.values.clear()


@dataclass
class _EvalState:
    """What the recorder remembers about one evaluation."""

    track: str | None
    calls: int = 0
    last_xy: tuple[float, float] | None = None
    image_shape: tuple[int, ...] | None = None
    track_logged: bool = False


def _check_int(name: str, value: int, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value


def _check_image(field_name: str, image: Any) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise ValueError(f"{field_name}: expected a uint8 numpy array, got {type(image).__name__}")
    if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)) or image.size == 0:
        raise ValueError(f"{field_name}: expected shape (H, W, 3) or (H, W), got {image.shape}")
    return image


def topdown(x: float, y: float) -> tuple[float, float]:
    """A world point (metres) as a top-down view stores it."""
    # Rerun's 2D views have y pointing down; storing -y shows the map with y up, so the zero
    # track's counter-clockwise lap also looks counter-clockwise.
    return (float(x), -float(y))


def topdown_strip(xy: np.ndarray) -> np.ndarray:
    """A world polyline, shape (N, 2) metres, as a top-down view stores it (see `topdown`)."""
    return np.column_stack([xy[:, 0], -xy[:, 1]]).astype(np.float32)


class RunRecorder:
    """Log one run (training stream and frozen-policy evaluations) to one ``.rrd`` file.

    All methods are thread-safe (one lock; the evaluator may log training frames and evaluation
    steps from different threads). Per-step data is buffered and written on each flush; see the
    module docstring for what survives a SIGKILL.

    :param path: the ``.rrd`` file to create (parent directories are created). It is written in
        place from the start, so a live viewer or a killed run sees every flushed row.
    :param run_id: the run's id, used as the Rerun recording id; files sharing it merge in the
        viewer (e.g. a resumed run writing a second file).
    :param application_id: the Rerun application id; blueprints are keyed by it.
    :param camera_every: log the training camera every this many calls of `log_train_frame`.
    :param flush_every: send buffered rows and flush the file every this many logging calls.
    :param flush_interval: also flush when this many seconds passed since the last flush (checked
        on each logging call; ``None`` disables the time trigger).
    :param eval_camera_every: log an evaluation's camera every this many of its steps.
    :param tabs: the evaluation tabs of the layout (`blueprint.schedule_tabs`), known before
        the run: the blueprint is sent once, with the file's first bytes. An evaluation not in
        them is recorded all the same (the entity tree shows it) but has no tab of its own.
    :param curve: the layout has the learning-curve tab.
    :param live_url: also stream to the Rerun viewer at this gRPC URL (e.g.
        ``rerun+http://127.0.0.1:9876/proxy``); the file is written either way.
    :param overwrite: replace an existing file at ``path`` instead of refusing.
    :param flush_timeout: seconds a flush may wait for Rerun's writer before giving up (logged).
    """

    def __init__(
        self,
        path: Path,
        run_id: str,
        *,
        application_id: str = "trackshift",
        camera_every: int = 10,
        flush_every: int = 500,
        flush_interval: float | None = 2.0,
        eval_camera_every: int = 1,
        tabs: Sequence[bp.PolicyTab] = (),
        curve: bool = True,
        live_url: str | None = None,
        overwrite: bool = False,
        flush_timeout: float = 10.0,
    ) -> None:
        self.path = Path(path)
        if not isinstance(run_id, str) or not run_id:
            raise ValueError(f"run_id must be a non-empty string, got {run_id!r}")
        if not isinstance(application_id, str) or not application_id:
            raise ValueError(f"application_id must be a non-empty string, got {application_id!r}")
        self.camera_every = _check_int("camera_every", camera_every, 1)
        self.flush_every = _check_int("flush_every", flush_every, 1)
        self.eval_camera_every = _check_int("eval_camera_every", eval_camera_every, 1)
        if flush_interval is not None and not flush_interval > 0:
            raise ValueError(f"flush_interval must be > 0 seconds or None, got {flush_interval!r}")
        self.flush_interval = flush_interval
        self.flush_timeout = flush_timeout
        self.run_id = run_id
        if self.path.is_dir():
            raise IsADirectoryError(f"recording path {self.path} is a directory, not a .rrd file")
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"recording {self.path} exists (pass overwrite=True to replace)")
        self.path.parent.mkdir(parents=True, exist_ok=True)

        self._lock = threading.Lock()
        self._closed = False
        self._calls_since_flush = 0
        self._last_flush = time.monotonic()
        self._train_frames = 0
        self._train_image_shape: tuple[int, ...] | None = None
        self._tracks: dict[str, np.ndarray] = {}
        self._evals: dict[str, _EvalState] = {}
        self._views = {view.name: view for tab in tabs for view in tab.views}
        self._series: dict[str, _Series] = {}

        self._stream = rr.RecordingStream(application_id, recording_id=run_id)
        # Only our two timelines: the wall-clock `log_time` would make row-wise and columnar
        # entities differ and adds nothing a run's own timelines do not say.
        self._stream.set_log_time_enabled(False)
        # The layout is known before any data, so it is sent once, with the file's first bytes.
        blueprint = bp.default_blueprint(tabs, curve=curve)
        self._stream.save(self.path, default_blueprint=blueprint)
        self._streams = [self._stream]
        # A live viewer gets a stream of its own, never flushed: a flush waits for every sink,
        # and a viewer closed (or never started) would hold each one up by seconds.
        self._live: rr.RecordingStream | None = None
        if live_url is not None and not viewer_listening(live_url):
            # Attaching a gRPC sink to a URL nobody serves blocks for seconds, then every later
            # call logs an error: the run goes on with the file only.
            log.warning("no Rerun viewer at %s: recording to %s only", live_url, self.path)
        elif live_url is not None:
            self._live = rr.RecordingStream(application_id, recording_id=run_id)
            self._live.set_log_time_enabled(False)
            self._live.connect_grpc(live_url, default_blueprint=blueprint)
            self._streams.append(self._live)
        for stream in self._streams:
            stream.send_recording_name(f"{run_id} ({self.path.stem})")
        self._log_static_styles()
        self._log(
            bp.ACTIONS_LEGEND,
            rr.TextDocument(bp.actions_legend(), media_type=rr.MediaType.MARKDOWN),
            static=True,
        )

        # A normal interpreter exit (sys.exit, end of main, an exception) must not drop the rows
        # still buffered in Python; the closure holds only a weak reference, so no leak.
        ref = weakref.ref(self)

        def close_at_exit() -> None:
            recorder = ref()
            if recorder is not None:
                recorder.close()

        self._close_at_exit = close_at_exit
        atexit.register(close_at_exit)

    # ----------------------------------------------------------------------------- public API

    def log_track(self, name: str, centre_xy: np.ndarray) -> None:
        """Draw a track's centre line in the top-down view of every evaluation on it (static):
        those of the layout at once, later ones when they start.

        :param name: the track as the schedule names it (e.g. ``"zero"``); an evaluation draws
            its layout view's track, else the one given as ``track=`` to `log_eval_step`.
        :param centre_xy: the centre polyline, shape (N, 2), metres.
        """
        xy = np.asarray(centre_xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or xy.shape[0] < 2 or not np.isfinite(xy).all():
            raise ValueError(
                f"centre_xy of track {name!r}: expected finite (N >= 2, 2) metres, got {xy.shape}"
            )
        with self._lock:
            self._check_open()
            self._tracks[name] = xy
            for view in self._views.values():
                if view.track == name:
                    self._eval_state(view.name, None)
            for eval_name, state in self._evals.items():
                if state.track == name and not state.track_logged:
                    self._log_eval_track(eval_name, state)
            self._count_call()

    def has_track(self, name: str) -> bool:
        """Whether `log_track` was called for ``name``."""
        with self._lock:
            return name in self._tracks

    def log_train_frame(
        self, step: int, sim_time: float, reward: float, image: np.ndarray | None
    ) -> None:
        """Log one training step: the reward always, the camera every ``camera_every`` calls.

        :param step: the training env step (the ``step`` timeline).
        :param sim_time: the training env's simulated time, seconds (the ``sim_time`` timeline).
        :param reward: the step's reward.
        :param image: the camera frame (H, W, 3) uint8, or ``None`` when the caller skips it.
        """
        with self._lock:
            self._check_open()
            self._get_series(bp.TRAIN_REWARD, _scalar_columns).append(step, reward, sim_time)
            if image is not None and self._train_frames % self.camera_every == 0:
                img = _check_image("image", image)
                if self._train_image_shape is None:
                    self._log_image_format(bp.TRAIN_CAMERA, img)
                    self._train_image_shape = img.shape
                elif img.shape != self._train_image_shape:
                    raise ValueError(
                        f"image: shape {img.shape} differs from the first training frame's "
                        f"{self._train_image_shape}"
                    )
                series = self._get_series(bp.TRAIN_CAMERA, _image_columns)
                series.append(step, img.copy(), sim_time)
            self._train_frames += 1
            self._count_call()

    def log_episode(self, step: int, episode: int, episode_return: float, length: int) -> None:
        """Log the end of one training episode (also on an ``episode`` timeline).

        :param step: the training step at which the episode ended.
        :param episode: the episode's index.
        :param episode_return: the sum of its rewards.
        :param length: its number of steps; sizes the point in the return plot.
        """
        size = 1.0 + 2.0 * math.log10(max(1, int(length)))
        with self._lock:
            self._check_open()
            ret = self._get_series(
                bp.TRAIN_EPISODE_RETURN, _episode_columns, with_sim_time=False, with_episode=True
            )
            ret.append(step, (episode_return, size), episode=episode)
            self._get_series(
                bp.TRAIN_EPISODE_LENGTH, _scalar_columns, with_sim_time=False, with_episode=True
            ).append(step, length, episode=episode)
            self._count_call()

    def log_learner_stats(self, step: int, epsilon: float, loss: float | None) -> None:
        """Log the learner's exploration rate and loss at a training step.

        :param step: the training step.
        :param epsilon: the current epsilon.
        :param loss: the update's loss, or ``None`` when no update happened (no row then).
        """
        with self._lock:
            self._check_open()
            self._get_series(bp.TRAIN_EPSILON, _scalar_columns, with_sim_time=False).append(
                step, epsilon
            )
            if loss is not None:
                self._get_series(bp.TRAIN_LOSS, _scalar_columns, with_sim_time=False).append(
                    step, loss
                )
            self._count_call()

    def log_subtask_boundary(self, step: int, index: int, label: str) -> None:
        """Mark the start of a sub-task: a text row and a step in the ``subtask_index`` plot.

        :param step: the first training step of the sub-task.
        :param index: the sub-task's index (0-based).
        :param label: a human label, e.g. ``"zero"``.
        """
        with self._lock:
            self._check_open()
            for stream in self._streams:
                stream.reset_time()
                stream.set_time(bp.STEP_TIMELINE, sequence=step)
                stream.log(bp.TRAIN_SUBTASK, rr.TextLog(f"sub-task {index}: {label}"))
                stream.reset_time()
            self._get_series(bp.TRAIN_SUBTASK_INDEX, _scalar_columns, with_sim_time=False).append(
                step, index
            )
            self._count_call()

    def log_eval_step(
        self,
        name: str,
        step: int,
        sim_time: float,
        image: np.ndarray,
        pose: tuple[float, float, float],
        deviation: float | None,
        action: int,
        reward: float,
        *,
        track: str | None = None,
    ) -> None:
        """Log one step of a frozen-policy evaluation (on the ``eval_step`` timeline).

        :param name: the evaluation, e.g. ``"after_s2/s3_slalom"`` (entities under
            ``eval/<name>``, `blueprint.matrix_eval_name`).
        :param step: the evaluation's step (a cell's later blocks continue its count).
        :param sim_time: the evaluation env's simulated time, seconds (not recorded: ``eval_step``
            says it, 0.2 s a step; kept so the caller passes the frame as it is).
        :param image: the camera frame the policy saw, (H, W, 3) uint8.
        :param pose: (x, y, heading) of the robot, metres and radians.
        :param deviation: the line's left-edge column d in pixels, or ``None`` when the line was
            lost; recorded normalised, (d - W/2)/(W/2), as the report shows it.
        :param action: the chosen action index, 0..8; recorded as the paper's 1..9.
        :param reward: the step's reward.
        :param track: the track drawn in the top-down view; by default the layout's.
        """
        if not isinstance(name, str) or not name or name.startswith("/"):
            raise ValueError(f"name: expected a non-empty relative entity name, got {name!r}")
        if not 0 <= int(action) < N_ACTIONS:
            raise ValueError(f"action: expected an index in 0..{N_ACTIONS - 1}, got {action!r}")
        if len(pose) != 3:
            raise ValueError(f"pose: expected (x, y, heading), got {pose!r}")
        with self._lock:
            self._check_open()
            state = self._eval_state(name, track)
            if state.calls % self.eval_camera_every == 0:
                img = _check_image("image", image)
                if state.image_shape is None:
                    self._log_image_format(bp.eval_path(name, "camera"), img)
                    state.image_shape = img.shape
                elif img.shape != state.image_shape:
                    raise ValueError(
                        f"image: shape {img.shape} differs from evaluation {name!r}'s first frame "
                        f"{state.image_shape}"
                    )
                self._eval_series(name, "camera", _image_columns).append(step, img.copy())
            xy = topdown(pose[0], pose[1])
            self._eval_series(name, "topdown/robot", _point_columns).append(step, xy)
            last = state.last_xy
            if last is not None and math.dist(last, xy) <= _RESET_JUMP_M:
                self._eval_series(name, "topdown/trajectory", _segment_columns).append(
                    step, (last, xy)
                )
            state.last_xy = xy
            if deviation is not None:
                self._eval_series(name, "deviation", _scalar_columns).append(
                    step, normalised_deviation(deviation)
                )
            self._eval_series(name, "action", _scalar_columns).append(step, int(action) + 1)
            self._eval_series(name, "reward", _scalar_columns).append(step, reward)
            state.calls += 1
            self._count_call()

    def log_curve_step(
        self, version: int, step: int, deviation: float | None, reward: float
    ) -> None:
        """Log one step of a learning-curve evaluation (a periodic snapshot's short run): its
        deviation (normalised) and reward, on ``eval_step``; no camera or map.

        :param version: the snapshot's policy version.
        :param step: the evaluation's step.
        :param deviation: d in pixels, or ``None`` when the line was lost.
        :param reward: the step's reward.
        """
        with self._lock:
            self._check_open()
            if deviation is not None:
                self._curve_series(bp.CURVE_DEVIATION, version).append(
                    step, normalised_deviation(deviation)
                )
            self._curve_series(bp.CURVE_REWARD, version).append(step, reward)
            self._count_call()

    def log_curve_point(self, at_step: int, reward_per_step: float) -> None:
        """Log a learning-curve point: a snapshot's reward per evaluation step, at the training
        step it was taken (the ``step`` timeline).

        :param at_step: the training step of the snapshot.
        :param reward_per_step: its evaluation's mean reward per step.
        """
        with self._lock:
            self._check_open()
            self._get_series(bp.CURVE_REWARD_PER_STEP, _scalar_columns, with_sim_time=False).append(
                at_step, reward_per_step
            )
            self._count_call()

    def log_eval_summary(self, name: str, action_counts: list[int]) -> None:
        """Log an evaluation's action histogram (static: the latest summary wins).

        :param name: the evaluation, as given to `log_eval_step`.
        :param action_counts: how often each of the 9 actions was chosen.
        """
        counts = np.asarray(action_counts)
        if counts.shape != (N_ACTIONS,) or (counts < 0).any():
            raise ValueError(
                f"action_counts of {name!r}: expected {N_ACTIONS} non-negative counts, "
                f"got {action_counts!r}"
            )
        with self._lock:
            self._check_open()
            self._eval_state(name, None)
            self._log(
                bp.eval_path(name, "action_histogram"),
                rr.BarChart(counts.astype(np.int64), abscissa=np.arange(1, N_ACTIONS + 1)),
                static=True,
            )
            self._count_call()

    def flush(self) -> None:
        """Send every buffered row and wait until Rerun has written it to the file."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    def close(self) -> None:
        """Flush, then finalize the file (writes the RRD footer). Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._flush_locked()
            # Replacing the file sink by the buffered one finalizes it (footer written).
            self._stream.disconnect()
            if self._live is not None:
                self._live.disconnect()
            self._closed = True
        atexit.unregister(self._close_at_exit)

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ------------------------------------------------------------------------------- internals

    def _log(self, entity: str, data: Any, *, static: bool = False) -> None:
        for stream in self._streams:
            stream.log(entity, data, static=static)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"recorder for {self.path} is closed")

    def _count_call(self) -> None:
        self._calls_since_flush += 1
        if self._calls_since_flush >= self.flush_every or (
            self.flush_interval is not None
            and time.monotonic() - self._last_flush >= self.flush_interval
        ):
            self._flush_locked()

    def _flush_locked(self) -> None:
        for series in self._series.values():
            series.send(self._streams)
        try:
            self._stream.flush(timeout_sec=self.flush_timeout)
        except Exception as err:  # a slow disk must not stop the run; the rows stay queued
            log.warning("rerun flush of %s did not finish: %s", self.path, err)
        self._calls_since_flush = 0
        self._last_flush = time.monotonic()

    def _get_series(
        self,
        entity: str,
        make_columns: ColumnMaker,
        *,
        with_sim_time: bool = True,
        with_episode: bool = False,
        timeline: str = bp.STEP_TIMELINE,
    ) -> _Series:
        series = self._series.get(entity)
        if series is None:
            series = _Series(entity, make_columns, with_sim_time, with_episode, timeline)
            self._series[entity] = series
        return series

    def _eval_series(self, name: str, leaf: str, make_columns: ColumnMaker) -> _Series:
        return self._get_series(
            bp.eval_path(name, leaf),
            make_columns,
            with_sim_time=False,
            timeline=bp.EVAL_STEP_TIMELINE,
        )

    def _curve_series(self, root: str, version: int) -> _Series:
        entity = bp.curve_path(root, version)
        if entity not in self._series:
            label = "deviation" if root == bp.CURVE_DEVIATION else "reward"
            self._log(entity, rr.SeriesLines(names=f"{label} v{version}"), static=True)
        return self._get_series(
            entity, _scalar_columns, with_sim_time=False, timeline=bp.EVAL_STEP_TIMELINE
        )

    def _eval_state(self, name: str, track: str | None) -> _EvalState:
        state = self._evals.get(name)
        if state is not None:
            return state
        view = self._views.get(name)
        state = _EvalState(track=view.track if view is not None else track)
        self._evals[name] = state
        if state.track in self._tracks:
            self._log_eval_track(name, state)
        self._log_eval_styles(name)
        return state

    def _log_eval_track(self, name: str, state: _EvalState) -> None:
        assert state.track is not None
        self._log_strip(bp.eval_path(name, "topdown/track"), self._tracks[state.track])
        state.track_logged = True

    def _log_strip(self, entity: str, xy: np.ndarray) -> None:
        self._log(
            entity,
            rr.LineStrips2D(
                [topdown_strip(xy)], radii=_LINE_RADIUS_M, colors=[_TRACK_COLOUR], draw_order=0.0
            ),
            static=True,
        )

    def _log_image_format(self, entity: str, image: np.ndarray) -> None:
        height, width = image.shape[:2]
        fmt = rr.components.ImageFormat(
            width=width,
            height=height,
            color_model="RGB" if image.ndim == 3 else "L",
            channel_datatype="U8",
        )
        self._log(entity, rr.Image.from_fields(format=fmt), static=True)

    def _log_static_styles(self) -> None:
        styles: list[tuple[str, Any]] = [
            (bp.TRAIN_REWARD, rr.SeriesLines(names="reward", widths=1.0)),
            (bp.TRAIN_EPISODE_RETURN, rr.SeriesPoints(names="episode return")),
            (bp.TRAIN_EPISODE_LENGTH, rr.SeriesLines(names="episode length")),
            (bp.TRAIN_EPSILON, rr.SeriesLines(names="epsilon")),
            (bp.TRAIN_LOSS, rr.SeriesLines(names="loss", widths=1.0)),
            (
                bp.TRAIN_SUBTASK_INDEX,
                rr.SeriesLines(names="sub-task", interpolation_mode="StepAfter"),
            ),
            (bp.CURVE_REWARD_PER_STEP, rr.SeriesPoints(names="reward per step", marker_sizes=4.0)),
        ]
        for entity, style in styles:
            self._log(entity, style, static=True)

    def _log_eval_styles(self, name: str) -> None:
        styles: list[tuple[str, Any]] = [
            (bp.eval_path(name, "deviation"), rr.SeriesLines(names=bp.DEVIATION_LABEL)),
            (bp.eval_path(name, "action"), rr.SeriesPoints(names="action 1-9", marker_sizes=2.0)),
            (bp.eval_path(name, "reward"), rr.SeriesLines(names="reward")),
            (
                bp.eval_path(name, "topdown/robot"),
                rr.Points2D.from_fields(
                    radii=_ROBOT_RADIUS_M, colors=[_ROBOT_COLOUR], draw_order=2.0
                ),
            ),
            (
                bp.eval_path(name, "topdown/trajectory"),
                rr.LineStrips2D.from_fields(
                    radii=_TRAJECTORY_RADIUS_M, colors=[_TRAJECTORY_COLOUR], draw_order=1.0
                ),
            ),
        ]
        for entity, style in styles:
            self._log(entity, style, static=True)
