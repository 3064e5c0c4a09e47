"""Benchmark (not a test): learning on the straight track in process, no Zenoh.

Both parts train through ``InProcessRun`` (the runner of ``trackshift up --transport inproc``:
the learner's own driver, the simulator's core), each printing one JSON object:
  * ``--part learn``: train a preset (default dqn-er) for ``--steps`` on the track (one sub-task)
    and let the run's evaluator run the frozen greedy policy for ``--eval-steps`` on its own
    fresh env; report its reward per step (the "last policy" metric) beside the untrained
    policy's (the matrix's first row). The curve has ``--checkpoints`` points: point i is a run
    of ``i * steps / checkpoints`` steps, and since the same seed trains the same prefix, its
    policy is the one a single run holds after that many steps (so the curve costs about
    ``(checkpoints + 1) / 2`` runs of ``--steps``). Each point's training figures are those of
    the steps since the previous point (the difference of two runs' histories);
  * ``--part speed``: in-process steps/s of every preset (simulator + learner driver + agent,
    train only), measured in the third sub-task so that GEM/A-GEM have two earlier memories to
    project against; the steps are split into ``--windows`` windows and the best / median agent
    time per step is reported, in wall and in thread CPU time (the machine is shared), with the
    1-minute load average.

    .venv/bin/python bench/learn_straight.py --part speed
    .venv/bin/python bench/learn_straight.py --part learn --preset dqn-er --steps 50000
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.in_process import run_experiment
from protocol.keys import TRAIN_ENV
from protocol.messages import Frame, Message
from services.learner.presets import PRESETS
from trackshift.run.inproc import InProcessRun

TIMED = ("reset", "act", "act_batch", "observe", "learn")
"""The agent's methods the learner's driver calls on every step."""


def document(
    args: argparse.Namespace,
    preset: str,
    steps: list[int],
    overrides: dict[str, Any],
    matrix: bool = False,
) -> dict[str, Any]:
    """One run of ``preset`` on ``args.track``: one sub-task of each of ``steps``.

    :param args: the command line (track, world, seed, evaluation steps).
    :param preset: the learner preset.
    :param steps: the sub-tasks' training steps.
    :param overrides: ``[learner]`` fields over the preset.
    :param matrix: evaluate the untrained policy too (the matrix's first row).
    """
    return {
        "experiment": {
            "preset": preset,
            "seed": args.seed,
            "world": args.world,
            "schedule": [{"track": args.track, "steps": n} for n in steps],
            "eval_steps": args.eval_steps,
        },
        "learner": dict(overrides),
        "evaluator": {"matrix": matrix, "curve_steps": 0, "record": False},
    }


class AgentTimer:
    """Wall and thread CPU time inside the agent's per-step methods (:data:`TIMED`), wrapped
    on the learner core's agent before the run starts."""

    def __init__(self) -> None:
        self.wall = 0.0
        self.cpu = 0.0

    def attach(self, run: InProcessRun) -> None:
        """Time ``run``'s agent from now on."""
        agent = run.learner.agent
        for name in TIMED:
            setattr(agent, name, self._timed(getattr(agent, name)))

    def _timed(self, method: Callable[..., Any]) -> Callable[..., Any]:
        perf, thread = time.perf_counter, time.thread_time

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0, c0 = perf(), thread()
            try:
                return method(*args, **kwargs)
            finally:
                self.wall += perf() - t0
                self.cpu += thread() - c0

        return timed


class Windows:
    """Cuts one sub-task's training steps into windows as their frames pass (an
    ``InProcessRun`` watch): each window's steps/s and agent time per step.

    :param timer: the agent's timer.
    :param subtask: the sub-task measured.
    :param size: steps a window.
    """

    def __init__(self, timer: AgentTimer, subtask: int, size: int) -> None:
        self.timer = timer
        self.subtask = subtask
        self.size = size
        self.marks: list[tuple[int, float, float, float]] = []
        """(step, wall clock, agent wall, agent CPU) at each window's edge."""
        self.steps = 0

    def __call__(self, msg: Message) -> None:
        """Look at one message (called for each)."""
        if not isinstance(msg, Frame) or msg.env != TRAIN_ENV or msg.subtask != self.subtask:
            return
        if msg.first and not self.marks:
            self._mark()  # the sub-task's first frame: the first window opens
        elif not msg.first:
            self.steps += 1
            if self.steps % self.size == 0:
                self._mark()

    def _mark(self) -> None:
        t = self.timer
        self.marks.append((self.steps, time.perf_counter(), t.wall, t.cpu))

    def report(self) -> list[dict[str, float]]:
        """Each full window's steps/s and agent wall and CPU ms a step."""
        out = []
        for (s0, t0, w0, c0), (s1, t1, w1, c1) in zip(self.marks, self.marks[1:], strict=False):
            n = s1 - s0
            out.append(
                {
                    "steps_per_s": n / (t1 - t0),
                    "agent_ms_per_step": (w1 - w0) / n * 1e3,
                    # CPU time of the agent's thread: less inflated by other jobs than wall time
                    "agent_cpu_ms_per_step": (c1 - c0) / n * 1e3,
                }
            )
        return out


def _policy_figures(results: dict[str, Any], row: int) -> dict[str, float]:
    """Reward per step and line losses of matrix row ``row`` on the one sub-task's setting."""
    m = results["matrix"]
    return {
        "reward_per_step": m["reward_per_step"][row][0],
        "terminations": m["line_losses"][row][0],
    }


def part_learn(args: argparse.Namespace) -> dict[str, object]:
    overrides = json.loads(args.overrides) if args.overrides else {}
    out: dict[str, object] = {"preset": args.preset, "overrides": overrides, "seed": args.seed}
    k = max(1, min(args.checkpoints, args.steps))
    curve: list[dict[str, Any]] = []
    before = {"steps": 0, "sum_reward": 0.0, "line_losses": 0}
    for i in range(1, k + 1):
        steps = args.steps * i // k
        doc = document(args, args.preset, [steps], overrides, matrix=i == 1)
        _, results = run_experiment(doc)
        assert results is not None  # evaluated
        if i == 1:
            out["untrained"] = _policy_figures(results, 0)
        history = results["subtasks"][0]["history"]
        n = history["steps"] - before["steps"]
        train = {
            "reward_per_step": (history["sum_reward"] - before["sum_reward"]) / n,
            "terminations": history["line_losses"] - before["line_losses"],
            "steps_per_s": results["timing"]["train_steps_per_s"],
        }
        before = history
        curve.append({"steps": steps, "train": train, "last_policy": _policy_figures(results, 1)})
        print(json.dumps(curve[-1]), file=sys.stderr, flush=True)
    out["curve"] = curve
    out["last_policy_reward_per_step"] = curve[-1]["last_policy"]["reward_per_step"]
    return out


def part_speed(args: argparse.Namespace) -> dict[str, object]:
    results = {}
    overrides = json.loads(args.overrides) if args.overrides else {}
    for name in args.presets or list(PRESETS):
        warm = 20_000 if name.startswith("qtable") else args.warmup
        n = 50_000 if name.startswith("qtable") else args.speed_steps
        # Two sub-tasks fill the memories of earlier sub-tasks, the third is measured.
        doc = document(args, name, [warm, warm, n], overrides)
        timer = AgentTimer()
        windows = Windows(timer, subtask=2, size=max(1, n // args.windows))
        run_experiment(doc, evaluate=False, watch=windows, before=timer.attach)
        measured = windows.report()
        cpu = sorted(w["agent_cpu_ms_per_step"] for w in measured)
        wall = sorted(w["agent_ms_per_step"] for w in measured)
        results[name] = {
            "steps_per_s_best": round(max(w["steps_per_s"] for w in measured), 1),
            "agent_ms_per_step_best": round(wall[0], 4),
            "agent_cpu_ms_per_step_best": round(cpu[0], 4),
            "agent_cpu_ms_per_step_median": round(cpu[len(cpu) // 2], 4),
            "steps": n,
            "loadavg_1min": float(Path("/proc/loadavg").read_text().split()[0]),
        }
        print(name, results[name], file=sys.stderr, flush=True)
    return {
        "part": "speed",
        "track": args.track,
        "world": args.world,
        "overrides": overrides,
        "results": results,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", choices=["learn", "speed"], default="learn")
    parser.add_argument("--preset", default="dqn-er")
    parser.add_argument("--overrides", default="", help="JSON object of LearnerConfig overrides")
    parser.add_argument("--presets", nargs="*", help="speed: presets to measure (default: all)")
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--eval-steps", type=int, default=5_000)
    parser.add_argument(
        "--checkpoints",
        type=int,
        default=5,
        help="learn: points of the curve (each its own run, see above)",
    )
    parser.add_argument("--warmup", type=int, default=300)
    parser.add_argument("--speed-steps", type=int, default=500)
    parser.add_argument(
        "--windows",
        type=int,
        default=5,
        help="speed: windows the steps are split into (best/median)",
    )
    parser.add_argument("--track", default="straight")
    parser.add_argument("--world", default="default")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    result = part_learn(args) if args.part == "learn" else part_speed(args)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
