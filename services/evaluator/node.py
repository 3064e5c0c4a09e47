"""The evaluator service: history from the training stream, frozen-policy benchmarks, results.

Zenoh I/O only; metrics, jobs and the results document are pure logic beside this file. Callbacks
push into one queue; the main loop does everything else, so nothing blocks inside a callback.
"""

from __future__ import annotations

import logging
import queue
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, ClassVar

import zenoh

from protocol.actions import ACTIONS
from protocol.codec import RejectCounter, decode, encode, try_decode
from protocol.errors import ProtocolError
from protocol.keys import TRAIN_ENV, Keys
from protocol.messages import (
    Command,
    EnvControl,
    EnvControlReply,
    EvalResult,
    Frame,
    LearnerStats,
    PolicyAnnounce,
    PolicySnapshot,
    RunDone,
    SubtaskEvent,
)
from protocol.session import publisher
from services.common import statefile
from services.common.config_file import CHECKPOINT_EVERY
from services.common.ordering import InOrder, digest_of
from services.common.runtime import (
    atomic_write_bytes,
    atomic_write_json,
    run_service,
    write_service_stats,
)
from services.evaluator.consistency import (
    check_announce,
    check_event,
    snapshot_fits_cell,
    snapshot_matches,
)
from services.evaluator.jobs import EvalJob
from services.evaluator.metrics import EpisodeTracker
from services.evaluator.plan import Cell, CellResult, EvalPlan
from services.evaluator.recording import RunRecorder
from services.evaluator.results import SubtaskResult, build_results, matrix_fields, results_table
from services.evaluator.settings import EvaluatorSettings, resolve
from services.policy.greedy import GreedyPolicy
from services.policy.observation import Observation

TRAIN = TRAIN_ENV


class EvaluatorNode:
    """Evaluates each sub-task's frozen policy and writes ``results.json``.

    :param session: an open Zenoh session (closed by the caller).
    :param keys: the run's keys.
    :param settings: the resolved evaluator settings.
    :param run_dir: where results go (None: only published).
    """

    def __init__(
        self,
        session: zenoh.Session,
        keys: Keys,
        settings: EvaluatorSettings,
        run_dir: Path | None,
        log: logging.Logger,
        checkpoint_every: int = CHECKPOINT_EVERY,
    ) -> None:
        self.session = session
        self.keys = keys
        self.settings = settings
        self.checkpoint_every = checkpoint_every
        self.run_dir = run_dir
        self.log = log
        self.rejects = RejectCounter()
        self.inbox: queue.Queue[tuple[str, str, bytes]] = queue.Queue()
        self.subtasks: dict[int, SubtaskResult] = {}
        self.schedule_count: int | None = None
        self.schedule_done = False
        self.train_last_seq = -1
        self.train_episodes = EpisodeTracker()
        self.plan = EvalPlan(settings.eval_steps, settings.matrix, settings.curve_steps)
        self.plan.add_policy(0, 0)  # version 0 is the untrained policy, announced at start
        self.snapshot_cache: dict[int, PolicySnapshot] = {}
        """Snapshots fetched and found to be the announced ones (not checkpointed: a restarted
        evaluator gets the announcements again, the learner repeats them for a new token)."""
        self.announced: dict[int, PolicyAnnounce] = {}
        """Announcements accepted (their snapshot verified), by version."""
        self.waiting_for: set[int] = set()
        self.curve: list[dict[str, Any]] = []
        self.job: EvalJob | None = None
        self.cell: Cell | None = None
        self.recorder: RunRecorder | None = None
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
        self.cmd_pubs: dict[str, Any] = {}

    def run(self, stop: Any) -> int:
        k = self.keys

        def push(kind: str) -> Any:
            return lambda s: self.inbox.put((kind, str(s.key_expr), s.payload.to_bytes()))

        subs = [
            self.session.declare_subscriber(k.any_frame(), push("frame")),
            self.session.declare_subscriber(k.subtask(TRAIN), push("subtask")),
            self.session.declare_subscriber(k.policy_announce(), push("announce")),
            self.session.declare_subscriber(k.stats(), push("stats")),
        ]
        subs.append(
            self.session.liveliness().declare_subscriber(
                k.alive("simulator"),
                lambda s: self.inbox.put(("alive", str(s.key_expr),
                                          b"1" if s.kind == zenoh.SampleKind.PUT else b"")),
                history=True,
            )
        )  # fmt: skip
        done_pub = publisher(self.session, k.eval_done())
        resumed = self._resume()
        self.recorder = self._open_recorder()
        # Subscribers first, then the token: the simulator starts the run when it sees the token,
        # and by then our subscriptions have reached it over the same link.
        token = self.session.liveliness().declare_token(k.alive("evaluator"))
        self.log.info("evaluator up: run %s, %d eval steps", k.run_id, self.settings.eval_steps)
        if resumed:
            self.log.info("resumed at training frame %d", self.train_last_seq)
        ok = False
        try:
            while not stop.is_set():
                if self.job is None:
                    self._start_next()
                if self._finished():
                    ok = True
                    break
                try:
                    kind, key, payload = self.inbox.get(timeout=0.2)
                except queue.Empty:
                    if self.train_order.gap:
                        self._request_replay()
                    continue
                self._dispatch(kind, key, payload)
            if ok:
                path = self._write_results()
                done_pub.put(encode(RunDone(ok=True, reason="complete", results_path=path)))
                time.sleep(0.2)  # let the done message leave before the session closes
        finally:
            if self.recorder is not None:
                self.recorder.close()
            self._write_stats()
            token.undeclare()
            for s in subs:
                s.undeclare()
        return 0 if ok else 1

    # -- dispatch ---------------------------------------------------------------------------
    def _dispatch(self, kind: str, key: str, payload: bytes) -> None:
        if kind == "frame":
            try:
                env = self.keys.parse_frame(key)
            except ProtocolError as exc:
                self.rejects.reject(key, exc.reason)
                return
            frame = try_decode(payload, Frame, key, self.rejects)
            if frame is None:
                return
            if frame.env != env:
                self.rejects.reject(key, "env_mismatch")
                return
            if env == TRAIN:
                self._offer_train_frame(key, frame, payload)
            elif self.job is not None and env == self.job.env:
                self._on_eval_frame(frame)
        elif kind == "stats":
            stats = try_decode(payload, LearnerStats, key, self.rejects)
            if stats is not None and self.recorder is not None:
                self.recorder.log_learner_stats(stats.step, stats.epsilon, stats.loss)
        elif kind == "alive":
            if not payload and self.job is not None and self.cell is not None:
                # The simulator went away with our env: run this evaluation again when it is back.
                self.log.warning("simulator gone during %s; it will be run again", self.job.name)
                self.plan.requeue(self.cell)
                self.job = self.cell = None
        elif kind == "subtask":
            event = try_decode(payload, SubtaskEvent, key, self.rejects)
            if event is not None:
                self._on_subtask_event(event)
        elif kind == "announce":
            ann = try_decode(payload, PolicyAnnounce, key, self.rejects)
            if ann is not None:
                self._on_announce(key, ann)

    def _offer_train_frame(self, key: str, frame: Frame, payload: bytes) -> None:
        """A training frame, counted only if it is the next in seq order (``InOrder``)."""
        verdict = self.train_order.offer(frame.seq, digest_of(payload), final=frame.final)
        if verdict == "conflict":
            self.rejects.reject(key, "conflicting_duplicate")
        elif verdict == "ahead":
            self._request_replay()
        elif verdict in ("taken", "resynced"):
            if verdict == "resynced":
                self.log.warning("went on at training frame %d: the history misses the frames "
                                 "before it", frame.seq)  # fmt: skip
            self._on_train_frame(frame)

    def _on_announce(self, key: str, ann: PolicyAnnounce) -> None:
        """Accept an announcement that fits the schedule and whose snapshot, fetched now, is
        the one announced; a repeated one (the learner re-announces) is taken once."""
        if ann.reason not in ("initial", "subtask_end", "periodic"):
            return
        known = self.announced.get(ann.version)
        if known == ann:
            return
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
        snap = self._fetch_snapshot(ann.version)
        if snap is None or not snapshot_matches(ann, snap):
            self.rejects.reject(key, "announce_unverified" if snap is None
                                else "snapshot_mismatch")  # fmt: skip
            self.log.warning("announcement of v%d (%s) refused: %s", ann.version, ann.reason,
                             "no snapshot" if snap is None else "its snapshot differs")  # fmt: skip
            return
        self.announced[ann.version] = ann
        self.snapshot_cache[ann.version] = snap
        if ann.reason == "subtask_end":
            self.plan.add_policy(ann.subtask + 1, ann.version)
        elif ann.reason == "periodic" and ann.version not in self._curve_versions():
            self.plan.add_curve_point(ann.version, ann.subtask, ann.step)

    def _curve_versions(self) -> set[int]:
        """Versions with a learning-curve point, waiting or done (derived from checkpointed
        state, so a re-announcement after a restart adds none twice)."""
        return {c.version for c in self.plan.curve} | {p["policy_version"] for p in self.curve}

    def _on_train_frame(self, frame: Frame) -> None:
        """Count the next training frame in seq order (history, episodes, recording)."""
        self.train_last_seq = frame.seq
        if self.train_t0 is None:
            self.train_t0 = time.perf_counter()
        if not frame.first:
            self.train_steps += 1
        sub = self._subtask(frame.subtask)
        sub.history.add(frame)
        episode = self.train_episodes.add(frame)
        rec = self.recorder
        if rec is not None:
            if not frame.first:
                image = frame.image if self.train_steps % rec.camera_every == 1 else None
                rec.log_train_frame(frame.step, frame.sim_time, frame.reward, image)
            if episode is not None:
                rec.log_episode(frame.step, episode.episode, episode.episode_return,
                                episode.length)  # fmt: skip
        if not frame.first and frame.step % self.checkpoint_every == 0:
            self._checkpoint()

    def _on_subtask_event(self, event: SubtaskEvent) -> None:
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
            self.train_t1 = time.perf_counter()
            return
        sub = self._subtask(event.index)
        sub.track = event.track
        sub.train_steps = event.steps
        sub.overrides = dict(event.overrides)
        self.plan.add_setting(event.index, {"track": event.track, "overrides": sub.overrides})
        if event.kind == "start" and self.recorder is not None:
            self.recorder.log_subtask_boundary(event.at_step, event.index, event.track)

    def _subtask(self, index: int) -> SubtaskResult:
        if index not in self.subtasks:
            self.subtasks[index] = SubtaskResult(index=index, track="?", train_steps=0)
        return self.subtasks[index]

    # -- evaluations ------------------------------------------------------------------------
    def _start_next(self) -> None:
        cell = self.plan.next()
        if cell is None:
            return
        setting = self.plan.settings[cell.column]
        snapshot = self._snapshot(cell.version)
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
            return
        policy = GreedyPolicy.from_snapshot(
            snapshot.kind, snapshot.metadata, snapshot.weights, seed=self.settings.seed
        )
        # One env id per cell, so a restarted evaluator reopens the same env afresh.
        env = f"eval-r{cell.row}-c{cell.column}" if cell.row >= 0 else f"eval-v{cell.version}"
        label = "curve" if cell.row < 0 else f"row{cell.row}"
        job = EvalJob(
            name=f"{label}-v{cell.version}/s{cell.column}-{setting['track']}",
            subtask=cell.column,
            version=cell.version,
            setting=setting,
            steps=cell.steps,
            env=env,
            policy=policy,
            make_obs=Observation,
        )
        self.job, self.cell = job, cell
        self.cmd_pubs[env] = publisher(self.session, self.keys.cmd(env))
        # The same world seed for every policy on a setting: rows differ only by the policy.
        seed = self.settings.seed * 1009 + cell.column
        reply = self._control(
            EnvControl(
                op="open",
                env=env,
                track=setting["track"],
                overrides=setting["overrides"],
                seed=seed,
            )
        )
        if reply is None or not reply.ok:
            if reply is None:  # the simulator not up yet (a restart): retried, a warning
                self.log.warning("simulator did not answer for env %s; will retry", env)
            else:  # a refusal is the simulator saying no: an error, retried all the same
                self.log.error("simulator refused env %s: %s; will retry", env, reply.error)
            self.job = self.cell = None
            self.plan.requeue(cell)
            time.sleep(0.5)
            return
        self.job_t0 = time.perf_counter()
        self.log.info("evaluating %s on %s for %d steps", job.name, env, job.steps)

    def _on_eval_frame(self, frame: Frame) -> None:
        job = self.job
        assert job is not None
        fresh = frame.seq > job.last_seq
        action = job.on_frame(frame)
        if fresh and action is not None and self.recorder is not None:
            self.recorder.log_eval_step(
                job.name,
                frame.step,
                frame.sim_time,
                frame.image,
                frame.pose,
                frame.deviation,
                action,
                frame.reward,
                track=job.setting["track"],
            )
        if action is not None:
            left, right = ACTIONS[action]
            cmd = Command(
                env=job.env,
                frame_seq=frame.seq,
                action=action,
                left=left,
                right=right,
                policy_version=job.version,
            )
            self.cmd_pubs[job.env].put(encode(cmd))
        if job.done:
            self._finish_job(job)

    def _finish_job(self, job: EvalJob) -> None:
        cell = self.cell
        assert cell is not None
        self._control(EnvControl(op="close", env=job.env, track="", overrides={}, seed=0))
        self.cmd_pubs.pop(job.env, None)
        self.eval_wall_s += time.perf_counter() - self.job_t0
        self.eval_steps_done += job.stats.steps
        self.eval_frames_ahead += job.ahead
        s = job.stats.as_dict()
        if cell.row < 0:
            self.curve.append(
                {
                    "step": cell.at_step,
                    "subtask": cell.column,
                    "policy_version": cell.version,
                    "reward_per_step": s["reward_per_step"],
                    "sum_reward": s["sum_reward"],
                    "steps": s["steps"],
                }
            )
        else:
            self.plan.record(
                cell, CellResult(job.version, job.steps, job.stats, list(job.actions.counts))
            )
            if self.recorder is not None:
                self.recorder.log_eval_summary(job.name, list(job.actions.counts))
            self._write_trace(cell, job)
            if cell.row == cell.column + 1:
                self._publish_last_policy(cell, job)
        self.job = self.cell = None
        self._checkpoint()

    def _publish_last_policy(self, cell: Cell, job: EvalJob) -> None:
        s = job.stats.as_dict()
        result = EvalResult(
            subtask=cell.column,
            policy_version=job.version,
            setting=job.setting,
            eval_steps=job.steps,
            sum_reward=float(s["sum_reward"]),
            episodes=int(s["episodes"]),
            mean_episode_return=float(s["mean_episode_return"]),
            reward_per_step=float(s["reward_per_step"]),
            action_counts=list(job.actions.counts),
        )
        self.session.put(self.keys.eval_result(cell.column), encode(result))
        self.log.info(
            "sub-task %d last policy: sum %.2f, %.4f per step",
            cell.column,
            result.sum_reward,
            result.reward_per_step,
        )

    def _write_trace(self, cell: Cell, job: EvalJob) -> None:
        if self.run_dir is None:
            return
        trace = {
            "policy_version": cell.version,
            "after_subtask": cell.row - 1,
            "setting": job.setting,
            "setting_index": cell.column,
            "deviation": job.deviation_trace,
            "actions": job.action_trace,
        }
        atomic_write_json(self.run_dir / "traces" / f"r{cell.row}-s{cell.column}.json", trace)

    def _open_recorder(self) -> RunRecorder | None:
        """The run's Rerun recording; a restarted evaluator writes a new file (same recording
        id, so the viewer shows them as one run)."""
        if self.run_dir is None or not self.settings.record:
            return None
        folder = self.run_dir / "recordings"
        n = 1
        while (folder / f"evaluator-{n}.rrd").exists():
            n += 1
        return RunRecorder(folder / f"evaluator-{n}.rrd", self.keys.run_id)

    # -- crash recovery ---------------------------------------------------------------------
    def _fingerprint(self) -> dict[str, str]:
        """What a state file must have been written for: this run and this preset."""
        return {"run_id": self.keys.run_id, "preset": self.settings.preset}

    def _checkpoint(self) -> None:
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
        }
        statefile.save(self.run_dir / statefile.EVALUATOR_FILE, "evaluator", state)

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
        except statefile.RESTORE_ERRORS as exc:
            raise statefile.refuse(label, f"not an evaluator state ({exc})") from None
        if d["run"] != self._fingerprint():
            raise statefile.refuse(label, f"written for another run ({d['run']}, this is "
                                          f"{self._fingerprint()})")  # fmt: skip
        self.train_wall_prior_s = values.pop("train_wall_s")
        for name, value in values.items():
            setattr(self, name, value)
        self.subtasks, self.train_episodes, self.plan = subtasks, episodes, plan

    _STATE_TYPES: ClassVar[dict[str, type | tuple[type, ...]]] = {
        "schedule_count": (int, type(None)), "schedule_done": bool, "train_last_seq": int,
        "curve": list, "train_steps": int, "eval_steps_done": int, "eval_wall_s": float,
        "train_wall_s": float, "untimed_train_steps": int,
    }  # fmt: skip
    """The plain fields of the state file, with their types (the run, the sub-tasks, the
    episodes and the plan have their own checks)."""

    def _request_replay(self) -> None:
        """Training frames are missing before the ones held: ask for the simulator's journal
        from the first missing one (``InOrder.should_ask``)."""
        if not self.train_order.should_ask():
            return
        first = self.train_order.next_seq
        reply = self._control(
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

    def _snapshot(self, version: int) -> PolicySnapshot | None:
        """The verified snapshot of ``version``, None before its announcement was accepted."""
        return self.snapshot_cache.get(version)

    def _fetch_snapshot(self, version: int) -> PolicySnapshot | None:
        key = self.keys.snapshot(version)
        for reply in self.session.get(key, timeout=10.0):
            if reply.ok is None:
                continue
            try:
                return decode(reply.ok.payload.to_bytes(), PolicySnapshot)
            except ProtocolError as exc:
                self.rejects.reject(key, exc.reason)
        return None

    def _control(self, request: EnvControl) -> EnvControlReply | None:
        key = self.keys.control()
        for reply in self.session.get(key, payload=encode(request), timeout=10.0):
            if reply.ok is None:
                continue
            return try_decode(reply.ok.payload.to_bytes(), EnvControlReply, key, self.rejects)
        return None

    # -- the end ----------------------------------------------------------------------------
    def _finished(self) -> bool:
        if not self.schedule_done or self.schedule_count is None or self.job is not None:
            return False
        return self.plan.complete(self.schedule_count)

    def _write_results(self) -> str:
        n = self.schedule_count
        assert n is not None
        subs = [self.subtasks[i] for i in range(n)]
        for i, sub in enumerate(subs):
            cell = self.plan.done[(i + 1, i)]
            sub.last_policy = cell.stats
            sub.eval_steps = cell.steps
            sub.policy_version = cell.version
            sub.action_counts = list(cell.action_counts)
        results = build_results(
            self.keys.run_id,
            self.settings.preset,
            self.settings.seed,
            subs,
            **matrix_fields(self.plan, n),
            learning_curve=self.curve,
            timing=self._timing(),
            rejected={"evaluator": self.rejects.as_dict()},
        )
        self.log.info("results:\n%s", results_table(results))
        if self.run_dir is None:
            return ""
        path = self.run_dir / "results.json"
        atomic_write_json(path, results)
        self._write_episodes()
        return str(path)

    def _train_wall_s(self) -> float:
        """Training wall time: first training frame to the schedule's end, summed over the
        invocations of a resumed run (the time it stood stopped is not counted)."""
        now = time.perf_counter()
        return self.train_wall_prior_s + (self.train_t1 or now) - (self.train_t0 or now)

    def _timing(self) -> dict[str, float | int]:
        """Wall-clock figures seen from here."""
        span = self._train_wall_s()
        timed = self.train_steps - self.untimed_train_steps
        timing: dict[str, float | int] = {
            "train_steps": self.train_steps,
            "train_wall_s": span,
            "train_steps_per_s": timed / span if span > 0 else 0.0,
            "train_steps_timed": timed,
            "eval_steps": self.eval_steps_done,
            "eval_wall_s": self.eval_wall_s,
            "eval_steps_per_s": self.eval_steps_done / self.eval_wall_s
            if self.eval_wall_s
            else 0.0,
        }
        n = self.settings.train_envs
        if n > 1:  # the first env's steps are counted here; the others run in step with it
            timing["train_envs"] = n
            timing["env_steps_per_s"] = n * timing["train_steps_per_s"]
        return timing

    def _write_episodes(self) -> None:
        assert self.run_dir is not None
        eps = self.train_episodes.episodes
        rows = ["subtask,episode,start_step,length,return,end"]
        rows += [
            f"{e.subtask},{e.episode},{e.start_step},{e.length},{e.episode_return!r},{e.end}"
            for e in eps
        ]
        atomic_write_bytes(self.run_dir / "episodes.csv", ("\n".join(rows) + "\n").encode())

    def _write_stats(self) -> None:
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


def main(argv: Sequence[str] | None = None) -> int:
    """``trackshift evaluator``: the evaluator service alone."""
    return run_service(
        "evaluator",
        "Benchmark frozen policies and write results.json.",
        argv,
        resolve,
        EvaluatorNode,
    )
