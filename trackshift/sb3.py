"""Stable-Baselines3 on the gymnasium env with trackshift's network (needs stable-baselines3).

Two pieces: :class:`GrayStack` turns the env's (5, 100, 3) RGB frames into the deep learners' state,
the last 3 grayscale frames (3, 5, 100) uint8 oldest first, with the learner's own integer luma
(``FrameStack.gray``); :class:`QNetworkFeatures` is the convolutional half of trackshift's
``QNetwork`` (docs/METHODS.md) as SB3's features extractor, 352 features. With
``net_arch=[100, 100]`` SB3's Q-network is the paper's CNN, 48,613 parameters::

    import gymnasium, trackshift
    from stable_baselines3 import DQN
    from trackshift.sb3 import GrayStack, QNetworkFeatures

    env = GrayStack(gymnasium.make("trackshift/LineFollower-v0", track="straight"))
    model = DQN("CnnPolicy", env, policy_kwargs={
        "features_extractor_class": QNetworkFeatures, "net_arch": [100, 100]})
    model.learn(total_timesteps=3000)

stable-baselines3 is in the ``bench`` extra (``pip install -e '.[bench]'``), never a dependency of
``import trackshift``, which does not import this module.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from numpy.typing import NDArray

from services.policy.network import QNetwork
from services.policy.observation import FrameStack, Observation

try:
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
except ImportError as exc:  # the message says how to get it
    raise ImportError(
        "trackshift.sb3 needs stable-baselines3: pip install 'stable-baselines3>=2.9' (or the "
        "project's bench extra, pip install -e '.[bench]')"
    ) from exc

FEATURES = 352
"""Outputs of the Q-network's convolutional half (16 filters x 1 row x 22 columns)."""


class GrayStack(gym.ObservationWrapper[NDArray[np.uint8], np.int64, NDArray[np.uint8]]):
    """The env's RGB frames as the last ``k`` grayscale frames, (k, 5, 100) uint8, oldest first;
    a reset fills the stack with its first frame (as the learners' ``FrameStack``).

    :param env: a ``trackshift/LineFollower-v0`` env.
    :param k: frames in the stack (the paper's 3).
    """

    def __init__(self, env: gym.Env[NDArray[np.uint8], np.int64], k: int = 3) -> None:
        super().__init__(env)
        self.stack = FrameStack(k)
        self.observation_space = spaces.Box(0, 255, self.stack.frames.shape, dtype=np.uint8)
        self._fill = True

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[NDArray[np.uint8], dict[str, Any]]:
        self._fill = True
        return super().reset(seed=seed, options=options)

    def observation(self, observation: NDArray[np.uint8]) -> NDArray[np.uint8]:
        obs = Observation(observation, None)  # the stack reads only the image
        if self._fill:
            self.stack.reset(obs)
            self._fill = False
        else:
            self.stack.push(obs)
        return self.stack.frames.copy()


class QNetworkFeatures(BaseFeaturesExtractor):
    """The convolutional half of trackshift's ``QNetwork`` as SB3's features extractor.

    :param observation_space: (frames, 5, 100) images (:class:`GrayStack`'s); SB3 scales them to
        [0, 1] as the learners do (``normalize_images``, its default).
    """

    def __init__(self, observation_space: spaces.Box) -> None:
        super().__init__(observation_space, features_dim=FEATURES)
        self.cnn = QNetwork(frames=observation_space.shape[0]).features

    def forward(self, observations: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.cnn(observations)
        return out
