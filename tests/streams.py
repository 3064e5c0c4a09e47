"""A scripted training stream, as the simulator publishes it, for the tests of the cores that
take training frames (the learner's and the evaluator's)."""

from __future__ import annotations

import numpy as np

from protocol.messages import Frame


def frame_stream(seed: int, subtask_steps: tuple[int, ...] = (24, 24)) -> list[Frame]:
    """The training env's frames as the simulator publishes them (open loop): each sub-task
    starts with a first frame, an episode ends by losing the line (a reset frame follows), and
    the sub-task's last frame is ``subtask_end`` and truncated.

    :param seed: seeds the rewards, images and lost lines.
    :param subtask_steps: each sub-task's steps.
    """
    rng = np.random.default_rng(seed)
    frames: list[Frame] = []
    step = episode = 0

    def frame(sub: int, ep_step: int, reward: float, **flags: bool) -> Frame:
        return Frame(env="train", seq=len(frames), step=step, subtask=sub, episode=episode,
                     episode_step=ep_step,
                     image=rng.integers(0, 256, size=(5, 100, 3), dtype=np.uint8),
                     reward=reward, terminated=flags.get("terminated", False),
                     truncated=flags.get("truncated", False), first=flags.get("first", False),
                     subtask_end=flags.get("subtask_end", False),
                     deviation=float(rng.uniform(0, 100)), pose=(0.0, 0.0, 0.0), progress=0.0,
                     sim_time=0.2 * step)  # fmt: skip

    for sub, n in enumerate(subtask_steps):
        frames.append(frame(sub, 0, 0.0, first=True))
        ep_step = 0
        for k in range(n):
            step += 1
            ep_step += 1
            last = k == n - 1
            reward = float(rng.uniform(-1.0, 0.5))
            lost = bool(rng.random() < 0.1)
            frames.append(frame(sub, ep_step, reward, terminated=lost,
                                truncated=last and not lost, subtask_end=last))  # fmt: skip
            if lost or last:
                episode += 1
                ep_step = 0
                if not last:
                    frames.append(frame(sub, 0, 0.0, first=True))
    return frames
