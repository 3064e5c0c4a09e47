"""The run's wall-clock figures as the evaluator sees them (``results.json``'s ``timing``).

Pure arithmetic: the caller reads its clock and passes the readings in.
"""

from __future__ import annotations


def train_wall_s(prior_s: float, t0: float | None, t1: float | None, now: float) -> float:
    """Training wall time: first training frame to the schedule's end, summed over the
    invocations of a resumed run (the time it stood stopped is not counted).

    :param prior_s: the training wall time of earlier invocations of this run.
    :param t0: the clock when this invocation took its first training frame (None: none yet).
    :param t1: the clock when the schedule ended (None: it goes on, ``now`` counts).
    :param now: the clock now.
    """
    return prior_s + (t1 if t1 is not None else now) - (t0 if t0 is not None else now)


def timing_fields(
    *,
    train_steps: int,
    untimed_train_steps: int,
    train_wall_s: float,
    eval_steps: int,
    eval_wall_s: float,
    train_envs: int,
) -> dict[str, float | int]:
    """The ``timing`` object of ``results.json``.

    :param train_steps: training steps taken (of the first training env).
    :param untimed_train_steps: those of them ``train_wall_s`` does not cover (a state file
        written without the figure): the rate counts only the others.
    :param train_wall_s: see :func:`train_wall_s`.
    :param eval_steps: evaluation steps run.
    :param eval_wall_s: wall time of those evaluations, open to close.
    :param train_envs: training envs the learner acts in.
    """
    timed = train_steps - untimed_train_steps
    timing: dict[str, float | int] = {
        "train_steps": train_steps,
        "train_wall_s": train_wall_s,
        "train_steps_per_s": timed / train_wall_s if train_wall_s > 0 else 0.0,
        "train_steps_timed": timed,
        "eval_steps": eval_steps,
        "eval_wall_s": eval_wall_s,
        "eval_steps_per_s": eval_steps / eval_wall_s if eval_wall_s else 0.0,
    }
    if train_envs > 1:  # the first env's steps are counted here; the others run in step with it
        timing["train_envs"] = train_envs
        timing["env_steps_per_s"] = train_envs * timing["train_steps_per_s"]
    return timing
