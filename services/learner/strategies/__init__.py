"""Replay and continual-learning strategies, one file per method; importing the package fills
:data:`STRATEGIES`."""

from services.learner.strategies import agem, er, er_agem, er_gem, ewc, gem, none, nsr
from services.learner.strategies.base import STRATEGIES, Strategy, register

__all__ = [
    "STRATEGIES",
    "Strategy",
    "agem",
    "er",
    "er_agem",
    "er_gem",
    "ewc",
    "gem",
    "none",
    "nsr",
    "register",
]
