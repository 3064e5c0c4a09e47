"""The shift detectors on seeded synthetic streams with known change points.

The streams here are i.i.d. Gaussian pieces, not the AR(1) revisit-like stream the defaults
were chosen on (bench/detector_calibration.py): the defaults are tested, not tuned, here.
"""

from __future__ import annotations

import itertools
import json
import math

import numpy as np
import pytest

from services.common import statefile
from services.common.config_file import ConfigError
from services.learner.config import LearnerConfig
from services.learner.detectors import DETECTORS, StepSignal, make_detector
from services.learner.detectors.ks_image import ks_pvalue, ks_statistic
from services.learner.detectors.wasserstein import wasserstein_1d
from services.learner.settings import resolve

# Which scalar each detector watches with its defaults, and a shift of it that matters.
WATCHED = {"page-hinkley": "reward", "ks-image": "luma", "wasserstein": "luma"}
LEVELS = {"reward": (0.2, -0.1, 0.3), "luma": (120.0, 128.0, 4.0)}
"""signal -> (level before, level after a shift, noise sd)."""
DELAY_BOUND = {"page-hinkley": 5_000, "ks-image": 6_000, "wasserstein": 6_000}
"""Steps after a shift by which the default detector must have fired: Page-Hinkley tests every
100-step block after its warm-up, but a fall that follows an undetected rise is measured in the
spread of a mean over both levels (about 2,600 steps late here); the window tests need enough
of their 200-sample thinned recent window past the shift."""
FIRST_FALL_BOUND = 1_000
"""Page-Hinkley's delay on a fall from a stationary level."""


def stream(seed: int, n: int, changes: tuple[int, ...] = (), signal: str = "reward"):
    """n steps of signals; the watched ``signal`` alternates between its two levels at the
    0-based ``changes``, the other scalars stay stationary."""
    rng = np.random.default_rng(seed)
    before, after, sd = LEVELS[signal]
    level = np.full(n, before)
    for k, c in enumerate(changes):
        level[c:] = after if k % 2 == 0 else before
    reward = rng.normal(0.2, 0.3, n)
    luma = rng.normal(120.0, 4.0, n)
    loss = np.abs(rng.normal(0.0, 0.05, n))
    watched = level + rng.normal(0.0, sd, n)
    if signal == "reward":
        reward = watched
    else:
        luma = watched
    return [
        StepSignal(float(r), float(ls), float(lu))
        for r, ls, lu in zip(reward, loss, luma, strict=True)
    ]


def fired_at(name: str, signals, **settings) -> list[int]:
    detector = make_detector(name, settings)
    return [i for i, s in enumerate(signals) if detector.update(s)]


@pytest.mark.parametrize("name", sorted(DETECTORS))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_no_detection_on_a_stationary_stream(name, seed):
    assert fired_at(name, stream(seed, 200_000)) == []


@pytest.mark.parametrize("name", sorted(DETECTORS))
@pytest.mark.parametrize("seed", [3, 4, 5])
def test_every_shift_found_within_the_delay_bound_and_nothing_else(name, seed):
    changes = (30_000, 60_000, 90_000)  # down, up, down (Page-Hinkley's default sees falls)
    signals = stream(seed, 120_000, changes, WATCHED[name])
    detected = fired_at(name, signals)
    looked_for = changes[::2] if name == "page-hinkley" else changes
    for c in looked_for:
        hits = [d for d in detected if c <= d < c + DELAY_BOUND[name]]
        assert len(hits) == 1, (c, detected)
    if name == "page-hinkley":
        assert changes[0] <= detected[0] < changes[0] + FIRST_FALL_BOUND
    false_alarms = [d for d in detected if not any(c <= d < c + DELAY_BOUND[name] for c in changes)]
    assert false_alarms == []


def test_page_hinkley_looks_for_the_direction_it_is_told():
    signals = stream(6, 60_000, (30_000,), "reward")  # one fall
    assert fired_at("page-hinkley", signals, ph_direction="up") == []
    assert len(fired_at("page-hinkley", signals, ph_direction="both")) == 1
    rises = [StepSignal(-s.reward, s.loss, s.luma) for s in signals]
    assert len(fired_at("page-hinkley", rises, ph_direction="up")) == 1
    loss = [StepSignal(0.0, s.reward + 1.0, s.luma) for s in rises]
    assert len(fired_at("page-hinkley", loss, ph_signal="loss", ph_direction="up")) == 1


def test_the_warm_up_is_the_least_gap_between_detections():
    """Right after a detection nothing fires for ph_warmup steps, however far the stream is
    from the last reference."""
    signals = [StepSignal(float(-(i // 1_000)), None, 0.0) for i in range(40_000)]  # falling
    detected = fired_at("page-hinkley", signals, ph_warmup=2_000, ph_block=100)
    assert len(detected) >= 5
    assert min(b - a for a, b in itertools.pairwise(detected)) > 2_000


@pytest.mark.parametrize("name", sorted(DETECTORS))
def test_a_restored_detector_decides_as_the_uninterrupted_one(name):
    signals = stream(7, 80_000, (20_000, 50_000), WATCHED[name])
    whole = make_detector(name, {})
    expected = [whole.update(s) for s in signals]
    assert any(expected)
    for cut in (1, 12_345, 20_500, 50_017):
        first = make_detector(name, {})
        decisions = [first.update(s) for s in signals[:cut]]
        state = first.state_dict()
        plain = json.loads(json.dumps(state))  # plain data: numbers and lists
        assert plain == state
        assert statefile.loads(statefile.dumps("learner", state), "learner", "t") == state
        second = make_detector(name, {})
        second.load_state_dict(plain)
        decisions += [second.update(s) for s in signals[cut:]]
        assert decisions == expected, cut
        assert second.state_dict() == whole.state_dict()


@pytest.mark.parametrize("name", sorted(DETECTORS))
def test_a_malformed_state_is_refused_naming_the_entry(name):
    detector = make_detector(name, {})
    state = detector.state_dict()
    for key in state:
        bad = {**state, key: "x"}
        with pytest.raises(ValueError, match=key):
            make_detector(name, {}).load_state_dict(bad)


@pytest.mark.parametrize("name", sorted(DETECTORS))
def test_non_finite_or_missing_signals_are_counted_and_skipped(name):
    signals = stream(8, 60_000, (30_000,), WATCHED[name])
    clean = fired_at(name, signals)
    field = WATCHED[name]
    holes = {i: float("nan") if i % 3 else float("inf") for i in range(0, 60_000, 97)}
    mixed = []
    for i, s in enumerate(signals):
        mixed.append(s)
        if i in holes:
            mixed.append(StepSignal(**{**s.__dict__, field: holes[i]}))
    detector = make_detector(name, {})
    decisions = [detector.update(s) for s in mixed]
    assert detector.rejected == len(holes)
    assert sum(decisions) == len(clean)
    # Page-Hinkley on a Q-table's missing loss: every step refused, nothing detected
    ph = make_detector("page-hinkley", {"ph_signal": "loss"})
    assert not any(ph.update(StepSignal(0.0, None, 0.0)) for _ in range(10_000))
    assert ph.rejected == 10_000


def test_ks_statistic_and_pvalue():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=300), rng.normal(0.4, size=200)
    assert ks_statistic(a, a) == 0.0
    assert ks_statistic(np.zeros(5), np.ones(7)) == 1.0
    ties = ks_statistic(np.array([1.0, 2.0, 2.0]), np.array([2.0, 2.0, 3.0]))
    assert ties == pytest.approx(1 / 3)
    assert ks_pvalue(0.0, 200, 200) == 1.0
    assert ks_pvalue(1.0, 200, 200) < 1e-40
    ps = [ks_pvalue(d, 200, 200) for d in np.linspace(0.01, 0.5, 50)]
    assert all(p >= q for p, q in itertools.pairwise(ps))
    scipy_stats = pytest.importorskip("scipy.stats")
    special = pytest.importorskip("scipy.special")
    assert ks_statistic(a, b) == pytest.approx(scipy_stats.ks_2samp(a, b).statistic)
    d, ne = ks_statistic(a, b), 300 * 200 / 500
    lam = (math.sqrt(ne) + 0.12 + 0.11 / math.sqrt(ne)) * d
    assert ks_pvalue(d, 300, 200) == pytest.approx(float(special.kolmogorov(lam)), rel=1e-9)


def test_wasserstein_1d():
    rng = np.random.default_rng(1)
    a, b = rng.normal(size=400), rng.normal(1.0, 2.0, size=400)
    assert wasserstein_1d(a, a) == 0.0
    assert wasserstein_1d(a, a + 3.0) == pytest.approx(3.0)
    scipy_stats = pytest.importorskip("scipy.stats")
    assert wasserstein_1d(a, b) == pytest.approx(scipy_stats.wasserstein_distance(a, b))
    with pytest.raises(ValueError, match="equal sizes"):
        wasserstein_1d(a, b[:10])


def test_detectors_are_deterministic():
    signals = stream(9, 50_000, (25_000,), "luma")
    for name in DETECTORS:
        assert fired_at(name, signals) == fired_at(name, signals)


# -- config -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"boundaries": "guessed"}, "boundaries"),
        ({"boundaries": 3}, "boundaries"),
        ({"boundaries": "detected", "detector": "oracle"}, "detector"),
        ({"boundaries": "detected", "ph_threshold": 0}, "ph_threshold"),
        ({"boundaries": "detected", "ph_threshold": float("nan")}, "ph_threshold"),
        ({"boundaries": "detected", "ph_signal": "speed"}, "ph_signal"),
        ({"boundaries": "detected", "ph_direction": "sideways"}, "ph_direction"),
        ({"boundaries": "detected", "ph_block": 100, "ph_warmup": 150}, "ph_warmup"),
        ({"boundaries": "detected", "detector": "ks-image", "ks_alpha": 1.5}, "ks_alpha"),
        ({"boundaries": "detected", "detector": "ks-image", "ks_window": 2}, "ks_window"),
        ({"boundaries": "detected", "detector": "wasserstein", "wd_signal": "x"}, "wd_signal"),
        ({"boundaries": "detected", "detector": "wasserstein", "wd_thin": "5"}, "wd_thin"),
        ({"boundaries": "detected", "detector": "ks-image", "ph_threshold": 3.0}, "ph_threshold"),
        ({"ph_threshold": 3.0}, "ph_threshold"),  # a detector's setting where none detects
    ],
)
def test_bad_boundaries_or_detector_settings_name_the_field(changes, field):
    with pytest.raises(ConfigError) as info:
        LearnerConfig.from_mapping(changes)
    assert info.value.field == field
    for preset in ("qtable", "dqn-agem"):
        doc = {"experiment": {"preset": preset}, "learner": changes}
        with pytest.raises(ConfigError, match=rf"\[learner\]\.{field}:"):
            resolve(doc)


def test_detector_settings_are_flat_keys_listed_only_when_detecting():
    announced = LearnerConfig.from_mapping({})
    assert "ph_threshold" not in announced.to_dict()
    assert (announced.to_dict()["boundaries"], announced.detector_settings) == ("announced", {})
    detected = LearnerConfig.from_mapping(
        {"boundaries": "detected", "detector": "wasserstein", "wd_threshold": 2}
    )
    flat = detected.to_dict()
    assert "detector_settings" not in flat
    assert (flat["wd_threshold"], flat["wd_window"]) == (2.0, 200)
    assert LearnerConfig.from_mapping(flat) == detected
    back = detected.replace(boundaries="announced")
    assert back.detector_settings == {} and not any(k.startswith("wd_") for k in back.to_dict())
    # another detector's settings start from their defaults
    ks = detected.replace(detector="ks-image")
    assert set(ks.detector_settings) == {"ks_window", "ks_thin", "ks_stride", "ks_alpha"}
