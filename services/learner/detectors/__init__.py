"""Shift detectors for task-free boundaries, one file per detector; importing the package fills
:data:`DETECTORS`."""

from services.learner.detectors import ks_image, page_hinkley, wasserstein
from services.learner.detectors.base import (
    DETECTORS,
    Detector,
    StepSignal,
    make_detector,
    mean_luma,
    register,
)

__all__ = [
    "DETECTORS",
    "Detector",
    "StepSignal",
    "ks_image",
    "make_detector",
    "mean_luma",
    "page_hinkley",
    "register",
    "wasserstein",
]
