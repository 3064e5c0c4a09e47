"""Stable-Baselines3 DQN with trackshift's network on the gymnasium env, in one process.

The env is ``trackshift/LineFollower-v0`` on the straight track; its raw (5, 100, 3) RGB observation
is turned into the deep learners' state, 3 stacked grayscale frames (3, 5, 100) uint8, with the
learner's own luma (``trackshift.sb3.GrayStack``). The Q-network is the paper's CNN
(docs/METHODS.md): trackshift's ``QNetwork.features`` as SB3's features extractor
(``trackshift.sb3.QNetworkFeatures``) and ``net_arch=[100, 100]``, 48,613 parameters (checked).
Settings as the dqn-er preset: plain SGD lr 1e-2, gamma 0.75, Huber loss, batch 16, buffer
10,000, one gradient step per env step, target copy every 500 steps, one torch thread. Needs
the ``bench`` extra (``pip install -e '.[bench]'``).

    .venv/bin/python bench/sb3_compare.py [--steps 3000]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import gymnasium as gym
import torch

import trackshift  # noqa: F401  (registers trackshift/LineFollower-v0)
from services.policy.network import N_PARAMETERS
from trackshift.sb3 import GrayStack, QNetworkFeatures

LEARNING_STARTS = 100


def run(steps: int, seed: int = 1) -> dict[str, Any]:
    """Train SB3 DQN for ``steps`` env steps; its rate (start-up excluded)."""
    from stable_baselines3 import DQN

    torch.set_num_threads(1)
    env = GrayStack(gym.make("trackshift/LineFollower-v0", track="straight"))
    model = DQN(
        "CnnPolicy",
        env,
        learning_rate=1e-2,
        buffer_size=10_000,
        learning_starts=LEARNING_STARTS,
        batch_size=16,
        gamma=0.75,
        train_freq=1,
        gradient_steps=1,
        target_update_interval=500,
        policy_kwargs={
            "features_extractor_class": QNetworkFeatures,
            "net_arch": [100, 100],
            "optimizer_class": torch.optim.SGD,
            "normalize_images": True,
        },
        seed=seed,
        device="cpu",
        verbose=0,
    )
    n_params = sum(p.numel() for p in model.q_net.parameters())
    if n_params != N_PARAMETERS:
        raise RuntimeError(f"SB3 Q-network has {n_params} parameters, expected {N_PARAMETERS}")
    env.reset(seed=seed)
    env.unwrapped.simulation  # noqa: B018  (the floor is rendered on first use: not timed)
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "bench": "sb3_dqn",
        "steps": steps,
        "learning_starts": LEARNING_STARTS,
        "q_network_parameters": n_params,
        "wall_s": round(wall, 3),
        "steps_per_s": round(steps / wall, 1),
        "cpu_s": round(cpu, 3),
        "steps_per_cpu_s": round(steps / cpu, 1),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    print(json.dumps(run(args.steps, args.seed), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
