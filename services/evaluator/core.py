"""The evaluator's logic, free of the transport: history from the training stream, frozen-policy
benchmarks, results.

The caller hands it decoded messages one at a time from one thread (:meth:`EvaluatorCore.on_frame`
and the other ``on_*`` methods), calls :meth:`EvaluatorCore.start_next` every turn and
:meth:`EvaluatorCore.idle` when nothing came; the core publishes through ``emit`` and asks the
simulator and the learner through ``peers``. It never waits: what is to be done later it says
(:attr:`EvaluatorCore.retry_at`, :attr:`EvaluatorCore.finished`). It writes the run directory's
evaluator files: the state file, traces, the recording, ``metrics.csv`` (and TensorBoard's event
files when asked for), ``results.json``, ``episodes.csv`` and its stats file.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

from protocol.actions import ACTIONS
from protocol.codec import RejectCounter
from protocol.keys import TRAIN_ENV, Keys
from protocol.messages import (
    Command,
    EnvControl,
    EvalResult,
    Frame,
    LearnerStats,
    PolicyAnnounce,
    PolicySnapshot,
    RunDone,
    SubtaskEvent,
)
from services.common import statefile
from services.common.config_file import CHECKPOINT_EVERY
from services.common.files import atomic_write_bytes, atomic_write_json
from services.common.ordering import InOrder
from services.common.peers import Emit, Peers
from services.common.runtime import write_service_stats
from services.common.track_lines import read_line
from services.evaluator.blueprint import PolicyTab, matrix_eval_name, schedule_tabs
from services.evaluator.boundaries import boundary_scores
from services.evaluator.consistency import (
    check_announce,
    check_event,
    snapshot_fits_cell,
    snapshot_problem,
)
from services.evaluator.jobs import EvalJob
from services.evaluator.metrics import EpisodeTracker, TrainCurve, episodes_csv
from services.evaluator.metrics_csv import (
    METRICS,
    MetricsCsv,
    Row,
    episode_row,
    eval_row,
    learner_row,
    train_row,
)
from services.evaluator.plan import Cell, CellResult, EvalPlan, eval_env, eval_seed, job_name
from services.evaluator.recording import RunRecorder
from services.evaluator.results import (
    SubtaskResult,
    assemble_results,
    curve_point,
    results_table,
    trace_document,
)
from services.evaluator.settings import EvaluatorSettings
from services.evaluator.tensorboard import TENSORBOARD, TensorBoardLog
from services.evaluator.timing import timing_fields, train_wall_s
from services.policy.greedy import GreedyPolicy
from services.policy.observation import Observation

TRAIN = TRAIN_ENV

OPEN_RETRY_S = 0.5
"""After the simulator refused an evaluation env or did not answer: seconds before the next
try (it is restarting, or will not have it sooner)."""


class EvaluatorCore:
    """Evaluates each sub-task's frozen policy and writes ``results.json``.

    :param keys: the run's keys (its id, and the keys rejections are counted under).
    :param settings: the resolved evaluator settings.
    :param run_dir: where state, traces, recordings and results go (None: only published).
    :param log: the service's logger.
    :param emit: publishes a message (`Command`, `EvalResult`, `RunDone`).
    :param peers: asks the simulator (env open, close, replay) and the learner (snapshots).
    :param clock: seconds, for the timing figures only (its origin does not matter).
    :param checkpoint_every: training steps between state files.
    :param rejects: where refused input is counted (shared with the node's decoding and peers).
    """

    def __init__(
        self,
        keys: Keys,
        settings: EvaluatorSettings,
        run_dir: Path | None,
        log: logging.Logger,
        emit: Emit,
        peers: Peers,
        clock: Callable[[], float] = time.perf_counter,
        checkpoint_every: int = CHECKPOINT_EVERY,
        rejects: RejectCounter | None = None,
    ) -> None:
        self.keys = keys
        self.settings = settings
        self.run_dir = run_dir
        self.log = log
        self.emit = emit
        self.peers = peers
        self.clock = clock
        self.checkpoint_every = checkpoint_every
        self.rejects = rejects if rejects is not None else RejectCounter()
        """Messages refused, per reason (the node counts its decoding and key errors here)."""
        self.subtasks: dict[int, SubtaskResult] = {}
        self.schedule_count: int | None = None
        self.schedule_done = False
        self.train_last_seq = -1
        """The last training frame taken (in seq order)."""
        self.train_episodes = EpisodeTracker()
        self.plan = self._new_plan()
        self.plan.add_policy(0, 0)  # version 0 is the untrained policy, announced at start
        self.snapshot_cache: dict[int, PolicySnapshot] = {}
        """Snapshots fetched and found to be the announced ones (not checkpointed: a restarted
        evaluator gets the announcements again, the learner repeats them for a new token)."""
        self.announced: dict[int, PolicyAnnounce] = {}
        """Announcements accepted (their snapshot verified), by version."""
        self.waiting_for: set[int] = set()
        self.curve: list[dict[str, Any]] = []
        """The learning curve's points evaluated so far (``results.json`` rows)."""
        self.job: EvalJob | None = None
        """The evaluation running, if any."""
        self.detections: set[int] = set()
        """The learner's detected shifts (``LearnerStats.detections``), every one reported."""
        self.revisits: set[tuple[int, int, int]] | None = None
        """The learner's recognised returns (``LearnerStats.revisits``), None until a learner
        that recognises tasks reports."""
        self.cell: Cell | None = None
        self.recorder: RunRecorder | None = None
        self.unreadable_tracks: set[str] = set()
        """Tracks whose centre-line file was refused (warned about once, not read again)."""
        self.train_order: InOrder[Frame] = InOrder()
        self.train_t0: float | None = None
        self.train_t1: float | None = None
        # Training wall time of earlier invocations of this run (a resumed run adds them), and
        # the training steps those invocations' wall time does not cover (an old checkpoint
        # without the figure): the rate then counts only this invocation's steps.
        self.train_wall_prior_s = 0.0
        self.untimed_train_steps = 0
        self.train_steps = 0
        self.eval_steps_done = 0
        self.eval_wall_s = 0.0
        self.eval_frames_ahead = 0
        self.job_t0 = 0.0
        self.retry_at: float | None = None
        """The clock time before which no evaluation env is asked for again (the simulator
        refused one or did not answer); None: no such wait."""
        self.metrics: MetricsCsv | None = None
        """``metrics.csv``, open from :meth:`start` to :meth:`close` (None without a run dir)."""
        self.metrics_at: int | None = 0
        """Where ``metrics.csv`` goes on from: 0 afresh, a resumed state file's offset, None
        to keep it whole (a state file that kept no offset)."""
        self.tensorboard: TensorBoardLog | None = None

    # -- life -------------------------------------------------------------------------------
    def start(self) -> bool:
        """Resume from the run's state file, if it has one, and open the recording.

        :returns: whether it resumed.
        :raises StateFileError: the state file is unreadable, pickled, or not this run's.
        """
        resumed = self._resume()
        self.recorder = self._open_recorder()
        if self.run_dir is not None:
            self.metrics = MetricsCsv(self.run_dir / METRICS, self.metrics_at)
            if self.settings.tensorboard:
                # Events from after the state file (or from a start that kept none) are hidden:
                # the rows of those steps come again.
                purge = self.train_steps + 1 if resumed else 0
                self.tensorboard = TensorBoardLog(self.run_dir / TENSORBOARD, purge)
        return resumed

    @property
    def finished(self) -> bool:
        """Every evaluation the run needs is done and the schedule is over: :meth:`finish`."""
        if not self.schedule_done or self.schedule_count is None or self.job is not None:
            return False
        return self.plan.complete(self.schedule_count)

    def finish(self) -> str:
        """Write ``results.json`` and ``episodes.csv`` and emit the `RunDone`; call it once
        :attr:`finished`.

        :returns: the path of ``results.json`` ("" without a run directory).
        """
        path = self._write_results()
        self.emit(RunDone(ok=True, reason="complete", results_path=path))
        return path

    def close(self) -> None:
        """Close the recording and write the stats file (at the end, finished or not)."""
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        for sink in (self.metrics, self.tensorboard):
            if sink is not None:
                sink.close()
        self.metrics = self.tensorboard = None
        write_service_stats(
            self.run_dir,
            "evaluator",
            self.rejects.as_dict(),
            self.log,
            eval_steps=self.eval_steps_done,
            eval_wall_s=self.eval_wall_s,
            **self.train_order.stats(),
            eval_frames_ahead=self.eval_frames_ahead,
        )

    # -- messages ---------------------------------------------------------------------------
    def on_frame(self, env: str, frame: Frame, digest: bytes = b"") -> None:
        """A frame published on env ``env``'s key: a training frame is counted when it is the
        next in seq order (one ahead asks the simulator for a replay); a frame of the running
        evaluation is answered with a `Command`. Others are dropped.

        :param env: the env of the key it came on (a frame naming another is refused).
        :param frame: the decoded frame.
        :param digest: ``digest_of`` its payload, to tell a forged duplicate from a re-send
            (b"": not known, duplicates are not compared).
        """
        if frame.env != env:
            self.rejects.reject(self.keys.frame(env), "env_mismatch")
            return
        if env == TRAIN:
            self._offer_train_frame(frame, digest)
        elif self.job is not None and env == self.job.env:
            self._on_eval_frame(frame)

    def on_subtask_event(self, event: SubtaskEvent) -> None:
        """A training env's sub-task boundary: taken when it fits the schedule."""
        facts = self.settings.schedule
        problem = check_event(facts, event) if facts is not None else None
        if problem is not None:
            self.rejects.reject(self.keys.subtask(TRAIN), "schedule_mismatch")
            self.log.warning("sub-task event %s %d refused: %s", event.kind, event.index,
                             problem)  # fmt: skip
            return
        self.schedule_count = event.count
        if event.kind == "schedule_done":
            self.schedule_done = True
            self.train_t1 = self.clock()
            return
        sub = self._subtask(event.index)
        sub.track = event.track
        sub.train_steps = event.steps
        sub.overrides = dict(event.overrides)
        self.plan.add_setting(event.index, {"track": event.track, "overrides": sub.overrides})
        if event.kind == "start" and self.recorder is not None:
            self.recorder.log_subtask_boundary(event.at_step, event.index, event.track)
            # The simulator wrote every scheduled track's line before starting the schedule.
            facts = self.settings.schedule
            tracks = [sub.track for sub in facts.subtasks] if facts is not None else []
            self._record_tracks([event.track, *tracks])

    def on_announce(self, ann: PolicyAnnounce) -> None:
        """Accept an announcement that fits the schedule and whose snapshot, fetched now
        through ``peers``, is the one announced; a repeated one (the learner re-announces) is
        taken once."""
        if ann.reason not in ("initial", "subtask_end", "periodic"):
            return
        known = self.announced.get(ann.version)
        if known == ann:
            return
        key = self.keys.policy_announce()
        facts = self.settings.schedule
        problem = None
        if known is not None:
            problem = f"version {ann.version} was announced as {known}"
        elif facts is not None:
            problem = check_announce(facts, ann, self.plan.rows)
        if problem is not None:
            self.rejects.reject(key, "announce_mismatch")
            self.log.warning("announcement of v%d (%s) refused: %s", ann.version, ann.reason,
                             problem)  # fmt: skip
            return
        snap = self.peers.snapshot(ann.version)
        problem = "no snapshot" if snap is None else snapshot_problem(ann, snap)
        if snap is None or problem is not None:
            self.rejects.reject(key, "announce_unverified" if snap is None
                                else "snapshot_mismatch")  # fmt: skip
            self.log.warning("announcement of v%d (%s) refused: %s", ann.version, ann.reason,
                             problem)  # fmt: skip
            return
        self.announced[ann.version] = ann
        self.snapshot_cache[ann.version] = snap
        if ann.reason == "subtask_end":
            self.plan.add_policy(ann.subtask + 1, ann.version)
        elif ann.reason == "periodic" and ann.version not in self._curve_versions():
            self.plan.add_curve_point(ann.version, ann.subtask, ann.step)

    def on_stats(self, stats: LearnerStats) -> None:
        """The learner's periodic figures, for the recording and ``metrics.csv``."""
        if stats.detections is not None:
            self.detections.update(stats.detections)
        if stats.revisits is not None:
            if self.revisits is None:
                self.revisits = set()
            self.revisits.update((r[0], r[1], r[2]) for r in stats.revisits)
        if self.recorder is not None:
            self.recorder.log_learner_stats(stats.step, stats.epsilon, stats.loss)
        self._metrics_row(learner_row(stats, self._track_of(stats.subtask)))

    def on_alive(self, service: str, present: bool) -> None:
        """Another service's liveliness: the simulator gone during an evaluation takes its env
        with it, so that evaluation runs again when it is back."""
        if service != "simulator" or present or self.job is None or self.cell is None:
            return
        self.log.warning("simulator gone during %s; it will be run again", self.job.name)
        self.plan.requeue(self.cell)
        self.job = self.cell = None

    def idle(self) -> None:
        """Nothing came for a while: training frames missing before those seen ahead are asked
        for again (at most every few seconds, ``InOrder.should_ask``)."""
        if self.train_order.gap:
            self._request_replay()

    # -- evaluations ------------------------------------------------------------------------
    def start_next(self) -> float | None:
        """Start the next evaluation the plan has, when none runs: open its env through
        ``peers``. An env refused or not answered for goes back to the plan, and none is asked
        for again before ``clock() + OPEN_RETRY_S``.

        :returns: :attr:`retry_at`: None, or the clock time before which calling again does
            nothing (a caller with nothing else to do may wait until then).
        """
        if self.job is not None:
            return None
        if self.retry_at is not None:
            if self.clock() < self.retry_at:
                return self.retry_at
            self.retry_at = None
        cell = self.plan.next()
        if cell is None:
            return None
        setting = self.plan.settings[cell.column]
        snapshot = self.snapshot_cache.get(cell.version)
        if snapshot is None or not snapshot_fits_cell(cell, snapshot):
            # Waits: a policy is evaluated once its announcement has been verified (a
            # restarted evaluator gets the announcements again from the learner).
            if snapshot is not None:
                self.rejects.reject(self.keys.snapshot(cell.version), "snapshot_mismatch")
            if cell.version not in self.waiting_for:
                self.waiting_for.add(cell.version)
                self.log.warning("policy v%d not verified yet; waiting for its announcement",
                                 cell.version)  # fmt: skip
            self.plan.requeue(cell)
            return None
        policy = GreedyPolicy.from_snapshot(
            snapshot.kind, snapshot.metadata, snapshot.weights, seed=self.settings.seed
        )
        env = eval_env(cell)
        overrides = {**setting["overrides"], **self.plan.eval_overrides}
        job = EvalJob(
            name=job_name(cell, setting["track"]),
            subtask=cell.column,
            version=cell.version,
            setting=setting,
            steps=cell.steps,
            env=env,
            policy=policy,
            make_obs=Observation,
        )
        self.job, self.cell = job, cell
        reply = self.peers.control(
            EnvControl(
                op="open",
                env=env,
                track=setting["track"],
                overrides=overrides,
                seed=eval_seed(self.settings.seed, cell),
            )
        )
        if reply is None or not reply.ok:
            if reply is None:  # the simulator not up yet (a restart): retried, a warning
                self.log.warning("simulator did not answer for env %s; will retry", env)
            else:  # a refusal is the simulator saying no: an error, retried all the same
                self.log.error("simulator refused env %s: %s; will retry", env, reply.error)
            self.job = self.cell = None
            self.plan.requeue(cell)
            self.retry_at = self.clock() + OPEN_RETRY_S
            return self.retry_at
        self.job_t0 = self.clock()
        self._record_tracks([setting["track"]])
        self.log.info("evaluating %s on %s for %d steps", job.name, env, job.steps)
        return None

    def _on_eval_frame(self, frame: Frame) -> None:
        job = self.job
        assert job is not None
        fresh = frame.seq > job.last_seq
        action = job.on_frame(frame)
        if fresh and action is not None and self.recorder is not None:
            self._record_eval_step(job, frame, action)
        if action is not None:
            left, right = ACTIONS[action]
            self.emit(
                Command(
                    env=job.env,
                    frame_seq=frame.seq,
                    action=action,
                    left=left,
                    right=right,
                    policy_version=job.version,
                )
            )
        if job.done:
            self._finish_job(job)

    def _finish_job(self, job: EvalJob) -> None:
        cell = self.cell
        assert cell is not None
        self.peers.control(EnvControl(op="close", env=job.env, track="", overrides={}, seed=0))
        self.eval_wall_s += self.clock() - self.job_t0
        self.eval_steps_done += job.stats.steps
        self.eval_frames_ahead += job.ahead
        policy = self.announced.get(cell.version)
        track = job.setting["track"]
        if cell.row < 0:
            point = curve_point(cell, job.stats)
            self.curve.append(point)
            if self.recorder is not None:
                self.recorder.log_curve_point(cell.at_step, float(point["reward_per_step"]))
            if policy is not None:
                self._metrics_row(eval_row("curve", policy, cell.column, track, job.stats))
        else:
            result = self.plan.record(cell, job.stats, list(job.actions.counts))
            if self.run_dir is not None and cell.block == 0:
                trace = trace_document(cell, job.setting, job.deviation_trace, job.action_trace)
                path = self.run_dir / "traces" / f"r{cell.row}-s{cell.column}.json"
                atomic_write_json(path, trace)
            if result is not None:
                self._cell_finished(cell, result)
                if policy is not None:
                    row = eval_row("matrix", policy, cell.column, track, result.stats)
                    self._metrics_row(row)
        self.job = self.cell = None
        self.checkpoint()

    def _cell_finished(self, cell: Cell, result: CellResult) -> None:
        """A matrix cell's last block is in: its summary, and the last-policy result of the
        sub-task it is the own cell of (a revisited setting's is its first column's cell)."""
        if self.recorder is not None:
            name = matrix_eval_name(cell.row, cell.column, self.plan.settings[cell.column]["track"])
            self.recorder.log_eval_summary(name, list(result.action_counts))
        if self.plan.own(cell.row, cell.column):
            self._publish_last_policy(cell.row - 1, result)

    def _publish_last_policy(self, subtask: int, cell: CellResult) -> None:
        s = cell.stats.as_dict()
        result = EvalResult(
            subtask=subtask,
            policy_version=cell.version,
            setting=self.plan.settings[subtask],
            eval_steps=cell.steps,
            sum_reward=float(s["sum_reward"]),
            episodes=int(s["episodes"]),
            mean_episode_return=float(s["mean_episode_return"]),
            reward_per_step=float(s["reward_per_step"]),
            action_counts=list(cell.action_counts),
        )
        self.emit(result)
        self.log.info(
            "sub-task %d last policy: sum %.2f, %.4f per step",
            subtask,
            result.sum_reward,
            result.reward_per_step,
        )

    # -- the training stream ----------------------------------------------------------------
    def _offer_train_frame(self, frame: Frame, digest: bytes) -> None:
        """A training frame, counted only if it is the next in seq order (``InOrder``)."""
        verdict = self.train_order.offer(frame.seq, digest or None, final=frame.final)
        if verdict == "conflict":
            self.rejects.reject(self.keys.frame(TRAIN), "conflicting_duplicate")
        elif verdict == "ahead":
            self._request_replay()
        elif verdict in ("taken", "resynced"):
            if verdict == "resynced":
                self.log.warning("went on at training frame %d: the history misses the frames "
                                 "before it", frame.seq)  # fmt: skip
            self._on_train_frame(frame)

    def _on_train_frame(self, frame: Frame) -> None:
        """Count the next training frame in seq order (history, episodes, recording)."""
        self.train_last_seq = frame.seq
        if self.train_t0 is None:
            self.train_t0 = self.clock()
        if not frame.first:
            self.train_steps += 1
        sub = self._subtask(frame.subtask)
        sub.history.add(frame)
        windows = len(sub.curve.points)
        sub.curve.add(frame)
        episode = self.train_episodes.add(frame)
        # A window closed, or the sub-task's last one cut short by its end.
        if len(sub.curve.points) > windows or (frame.subtask_end and sub.curve.current.steps):
            point = sub.curve.as_list()[-1]
            self._metrics_row(train_row(frame.step, frame.subtask, sub.track, point))
        if episode is not None:
            self._metrics_row(episode_row(episode, self._track_of(episode.subtask)))
        rec = self.recorder
        if rec is not None:
            if not frame.first:
                image = frame.image if self.train_steps % rec.camera_every == 1 else None
                rec.log_train_frame(frame.step, frame.sim_time, frame.reward, image)
            if episode is not None:
                rec.log_episode(frame.step, episode.episode, episode.episode_return,
                                episode.length)  # fmt: skip
        if not frame.first and frame.step % self.checkpoint_every == 0:
            self.checkpoint()

    def _request_replay(self) -> None:
        """Training frames are missing before the ones held: ask for the simulator's journal
        from the first missing one (``InOrder.should_ask``)."""
        if not self.train_order.should_ask():
            return
        first = self.train_order.next_seq
        reply = self.peers.control(
            EnvControl(op="replay", env=TRAIN, track="", overrides={}, seed=0, from_seq=first)
        )
        if reply is None:
            return
        if reply.ok:
            self.train_order.filled()  # the frames come in order now
        else:
            self.log.error("the simulator cannot replay from seq %d: %s; going on at its next "
                           "pending frame, the history will miss those before", first,
                           reply.error)  # fmt: skip
            self.train_order.resync()

    def _metrics_row(self, row: Row) -> None:
        """A row of ``metrics.csv`` (and of the event files)."""
        if self.metrics is not None:
            self.metrics.write(row)
        if self.tensorboard is not None:
            self.tensorboard.write(row)

    def _track_of(self, subtask: int) -> str:
        """The track of a sub-task seen ("" before its start event)."""
        sub = self.subtasks.get(subtask)
        return "" if sub is None or sub.track == "?" else sub.track

    def _subtask(self, index: int) -> SubtaskResult:
        if index not in self.subtasks:
            curve = TrainCurve(self.settings.curve_window)
            self.subtasks[index] = SubtaskResult(index=index, track="?", train_steps=0,
                                                 curve=curve)  # fmt: skip
        return self.subtasks[index]

    def _new_plan(self) -> EvalPlan:
        """The plan of this run's evaluator settings, none of it known yet."""
        s = self.settings
        return EvalPlan(s.eval_steps, s.matrix, s.curve_steps, s.eval_blocks, s.eval_overrides())

    def _settings_problem(self, plan: EvalPlan, subtasks: dict[int, SubtaskResult]) -> str | None:
        """What a loaded plan and sub-tasks were made with that these settings would not make:
        evaluations or windows of another size would mix in the results."""
        mine = self._new_plan()
        fields = ("eval_steps", "matrix", "curve_steps", "eval_blocks", "eval_overrides")
        for name in fields:
            theirs, ours = getattr(plan, name), getattr(mine, name)
            if theirs != ours:
                return f"its {name} is {theirs!r}, this evaluator's {ours!r}"
        for i, sub in subtasks.items():
            if sub.curve.window != self.settings.curve_window:
                return (f"sub-task {i}'s training curve has windows of {sub.curve.window} "
                        f"steps, this evaluator's {self.settings.curve_window}")  # fmt: skip
        return None

    def _curve_versions(self) -> set[int]:
        """Versions with a learning-curve point, waiting or done (derived from checkpointed
        state, so a re-announcement after a restart adds none twice)."""
        return {c.version for c in self.plan.curve} | {p["policy_version"] for p in self.curve}

    def _open_recorder(self) -> RunRecorder | None:
        """The run's Rerun recording; a restarted evaluator writes a new file (same recording
        id, so the viewer shows them as one run)."""
        if self.run_dir is None or not self.settings.record:
            return None
        folder = self.run_dir / "recordings"
        n = 1
        while (folder / f"evaluator-{n}.rrd").exists():
            n += 1
        return RunRecorder(
            folder / f"evaluator-{n}.rrd",
            self.keys.run_id,
            tabs=self.recording_tabs(),
            curve=self.settings.curve_steps > 0,
            live_url=self.settings.rerun_connect,
        )

    def recording_tabs(self) -> list[PolicyTab]:
        """The recording's evaluation tabs, from the schedule the run will follow (none when it
        is not known in advance)."""
        facts = self.settings.schedule
        if facts is None:
            return []
        plan = self._new_plan()
        for i, sub in enumerate(facts.subtasks):
            plan.add_setting(i, {"track": sub.track, "overrides": dict(sub.overrides)})
        return schedule_tabs(plan, facts.count)

    def _record_tracks(self, tracks: list[str]) -> None:
        """Draw the centre lines the simulator left in the run directory (written before it
        starts the schedule or opens an env) of the tracks not drawn yet."""
        rec = self.recorder
        if rec is None or self.run_dir is None:
            return
        for track in tracks:
            if rec.has_track(track) or track in self.unreadable_tracks:
                continue
            try:
                line = read_line(self.run_dir, track)
            except ValueError as exc:
                self.unreadable_tracks.add(track)
                self.log.warning("track %s not drawn in the recording: %s", track, exc)
                continue
            if line is not None:
                rec.log_track(track, line)

    def _record_eval_step(self, job: EvalJob, frame: Frame, action: int) -> None:
        """One evaluation step into the recording: a matrix cell's blocks one after the other
        on its ``eval_step``, a learning-curve point's deviation and reward."""
        rec, cell = self.recorder, self.cell
        assert rec is not None and cell is not None
        if cell.row < 0:
            rec.log_curve_step(cell.version, frame.step, frame.deviation, frame.reward)
            return
        track = job.setting["track"]
        rec.log_eval_step(
            matrix_eval_name(cell.row, cell.column, track),
            cell.block * self.plan.block_steps + frame.step,
            frame.sim_time,
            frame.image,
            frame.pose,
            frame.deviation,
            action,
            frame.reward,
            track=track,
        )

    # -- crash recovery ---------------------------------------------------------------------
    def checkpoint(self) -> None:
        """Write the state file (also done every ``checkpoint_every`` training steps and after
        each evaluation); nothing without a run directory."""
        if self.run_dir is None:
            return
        state = {
            "run": self._fingerprint(),
            "subtasks": {i: sub.to_data() for i, sub in self.subtasks.items()},
            "schedule_count": self.schedule_count,
            "schedule_done": self.schedule_done,
            "train_last_seq": self.train_last_seq,
            "train_episodes": self.train_episodes.to_data(),
            "plan": self.plan.to_data(),
            "curve": self.curve,
            "train_steps": self.train_steps,
            "eval_steps_done": self.eval_steps_done,
            "eval_wall_s": self.eval_wall_s,
            "train_wall_s": self._train_wall_s(),
            "untimed_train_steps": self.untimed_train_steps,
            "metrics_bytes": None if self.metrics is None else self.metrics.offset(),
        }
        if self.tensorboard is not None:
            self.tensorboard.flush()
        statefile.save(self.run_dir / statefile.EVALUATOR_FILE, "evaluator", state)

    def _fingerprint(self) -> dict[str, str]:
        """What a state file must have been written for: this run and this preset."""
        return {"run_id": self.keys.run_id, "preset": self.settings.preset}

    def _resume(self) -> bool:
        """Load the state file, if this run has one.

        :raises StateFileError: it is unreadable, pickled, or not this run's.
        """
        if self.run_dir is None:
            return False
        legacy = self.run_dir / statefile.LEGACY_FILES["evaluator"]
        if legacy.exists():
            statefile.refuse_legacy(legacy)
        path = self.run_dir / statefile.EVALUATOR_FILE
        if not path.exists():
            return False
        self._restore(statefile.load(path, "evaluator"), statefile.label_of(path))
        self.plan.restored()
        self.train_order.next_seq = self.train_last_seq + 1
        self.log.info(
            "resumed: training frame %d, %d evaluations done",
            self.train_last_seq,
            len(self.plan.done),
        )
        return True

    def _restore(self, state: Any, label: str) -> None:
        """Take the evaluator's state from a state file's tree.

        :raises StateFileError: it is malformed or was written for another run.
        """
        expect = statefile.expect
        names = (*self._STATE_TYPES, "run", "subtasks", "train_episodes", "plan")
        try:
            d = statefile.expect_dict(state, names, "state")
            values = {n: expect(d[n], k, n) for n, k in self._STATE_TYPES.items()}
            subtasks = {
                expect(i, int, "subtasks key"): SubtaskResult.from_data(sub)
                for i, sub in expect(d["subtasks"], dict, "subtasks").items()
            }
            episodes = EpisodeTracker.from_data(d["train_episodes"])
            plan = EvalPlan.from_data(d["plan"])
            for point in values["curve"]:
                expect(point, dict, "curve[]")
            # Absent from a state file of a build before metrics.csv: the file is kept whole.
            metrics_at = expect(d.get("metrics_bytes"), (int, type(None)), "metrics_bytes")
        except statefile.RESTORE_ERRORS as exc:
            raise statefile.refuse(label, f"not an evaluator state ({exc})") from None
        if d["run"] != self._fingerprint():
            raise statefile.refuse(label, f"written for another run ({d['run']}, this is "
                                          f"{self._fingerprint()})")  # fmt: skip
        problem = self._settings_problem(plan, subtasks)
        if problem is not None:
            raise statefile.refuse(label, f"written with other evaluator settings: {problem}")
        self.train_wall_prior_s = values.pop("train_wall_s")
        for name, value in values.items():
            setattr(self, name, value)
        self.subtasks, self.train_episodes, self.plan = subtasks, episodes, plan
        self.metrics_at = metrics_at

    _STATE_TYPES: ClassVar[dict[str, type | tuple[type, ...]]] = {
        "schedule_count": (int, type(None)), "schedule_done": bool, "train_last_seq": int,
        "curve": list, "train_steps": int, "eval_steps_done": int, "eval_wall_s": float,
        "train_wall_s": float, "untimed_train_steps": int,
    }  # fmt: skip
    """The plain fields of the state file, with their types (the run, the sub-tasks, the
    episodes and the plan have their own checks)."""

    # -- the end ----------------------------------------------------------------------------
    def _write_results(self) -> str:
        n = self.schedule_count
        assert n is not None
        results = assemble_results(
            self.keys.run_id,
            self.settings.preset,
            self.settings.seed,
            self.subtasks,
            self.plan,
            n,
            learning_curve=self.curve,
            timing=self.timing(),
            rejected={"evaluator": self.rejects.as_dict()},
            **self._boundaries(),
        )
        self.log.info("results:\n%s", results_table(results))
        if self.run_dir is None:
            return ""
        path = self.run_dir / "results.json"
        atomic_write_json(path, results)
        atomic_write_bytes(
            self.run_dir / "episodes.csv", episodes_csv(self.train_episodes.episodes)
        )
        return str(path)

    def _boundaries(self) -> dict[str, Any]:
        """``boundaries`` for results.json when the learner was not told the sub-tasks: its
        detections (as its stats reported them) against the schedule's true shifts."""
        if self.settings.boundaries == "announced":
            return {}
        facts = self.settings.schedule
        if facts is not None:
            ends = [facts.end_step(k) for k in range(facts.count)]
        else:  # the sub-task events' steps
            total, ends = 0, []
            for index in sorted(self.subtasks):
                total += self.subtasks[index].train_steps * self.settings.train_envs
                ends.append(total)
        if not ends or ends[-1] <= 0:
            return {}
        revisits = None if self.revisits is None else [list(r) for r in sorted(self.revisits)]
        scores = boundary_scores(self.settings.boundaries, self.settings.detector,
                                 [e + 1 for e in ends[:-1]], sorted(self.detections),
                                 ends[-1], revisits)  # fmt: skip
        return {"boundaries": scores}

    def _train_wall_s(self) -> float:
        return train_wall_s(self.train_wall_prior_s, self.train_t0, self.train_t1, self.clock())

    def timing(self) -> dict[str, float | int]:
        """The wall-clock figures seen from here (``results.json``'s ``timing``), now."""
        return timing_fields(
            train_steps=self.train_steps,
            untimed_train_steps=self.untimed_train_steps,
            train_wall_s=self._train_wall_s(),
            eval_steps=self.eval_steps_done,
            eval_wall_s=self.eval_wall_s,
            train_envs=self.settings.train_envs,
        )
