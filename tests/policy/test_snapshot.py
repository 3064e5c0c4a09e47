"""Snapshot weights are a safetensors blob read back in full or refused with a SnapshotError: no
damaged, truncated, reshaped, padded or old-format snapshot becomes a policy, and no input makes
the reader fail any other way."""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
import torch

from protocol.actions import N_ACTIONS
from services.policy.greedy import GreedyPolicy
from services.policy.network import QNetwork
from services.policy.observation import MAX_FRAME_STACK, DeviationBins, FrameStack, Observation
from services.policy.snapshot import SNAPSHOT_FORMAT, SnapshotError, pack_weights, read_weights

F4, F8 = np.dtype(np.float32), np.dtype(np.float64)
N_BINS = 2


def q_table(n_bins: int = N_BINS, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1.0, 1.0, size=(n_bins, N_ACTIONS))


def qtable_meta(n_bins: int = N_BINS) -> dict[str, Any]:
    return {"format": SNAPSHOT_FORMAT, "n_bins": n_bins}


def dqn_arrays(frames: int = 3, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        name: rng.normal(0.0, 0.1, size=tuple(t.shape)).astype(np.float32)
        for name, t in QNetwork(frames=frames).state_dict().items()
    }


def dqn_meta(frames: int = 3) -> dict[str, Any]:
    return {"format": SNAPSHOT_FORMAT, "frame_stack": frames}


def image(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, size=(5, 100, 3), dtype=np.uint8)


def test_weights_round_trip_bit_for_bit() -> None:
    odd = np.array([0.0, -0.0, 5e-324, -1.7976931348623157e308, 1 / 3], dtype=np.float64)
    arrays: dict[str, np.ndarray] = {
        "a": np.arange(6, dtype=np.float32).reshape(2, 3),
        "odd": odd,
        "fortran": np.asfortranarray(q_table(3)),
        "scalar": np.array(2.5),
    }
    expected = {k: (v.dtype, v.shape) for k, v in arrays.items()}
    back = read_weights(pack_weights(arrays), expected)
    for name, arr in arrays.items():
        assert back[name].dtype == arr.dtype and back[name].shape == arr.shape
        assert back[name].tobytes() == np.ascontiguousarray(arr).tobytes()
        assert back[name].flags.writeable
    with pytest.raises(SnapshotError, match="only float32/float64"):
        pack_weights({"x": np.arange(3)})


def test_a_qtable_policy_acts_on_exactly_the_table() -> None:
    q = q_table(33, seed=4)
    policy = GreedyPolicy.from_snapshot("qtable", qtable_meta(33), pack_weights({"q": q}), seed=0)
    bins = DeviationBins(33)
    for d in np.linspace(0.0, 100.0, 200):
        obs = Observation(image(0), float(d))
        assert policy.act(obs) == int(np.argmax(q[bins.encode(float(d))]))


def test_a_network_policy_holds_exactly_the_weights() -> None:
    arrays = dqn_arrays(seed=1)
    weights = pack_weights(arrays)
    policy = GreedyPolicy.from_snapshot("dqn", dqn_meta(), weights, seed=0)
    net = QNetwork(frames=3)
    net.load_state_dict({k: torch.from_numpy(v) for k, v in arrays.items()})
    net.eval()
    first = Observation(image(0), 50.0)
    policy.reset(first)
    stack = FrameStack(3)
    stack.reset(first)
    for i in range(20):
        obs = first if i == 0 else Observation(image(i), 50.0)
        if i:
            stack.push(obs)
        with torch.inference_mode():
            q = net(torch.from_numpy(stack.tensor_array()).unsqueeze(0))[0].numpy()
        assert len(set(q.tolist())) == N_ACTIONS  # no tie: the argmax is the greedy action
        assert policy.act(obs) == int(np.argmax(q))


def test_every_truncation_and_every_flipped_bit_is_refused() -> None:
    weights = pack_weights({"q": q_table()})
    GreedyPolicy.from_snapshot("qtable", qtable_meta(), weights, seed=0)
    for n in range(len(weights)):
        with pytest.raises(SnapshotError, match="weights"):
            GreedyPolicy.from_snapshot("qtable", qtable_meta(), weights[:n], seed=0)
    for bit in range(8 * len(weights)):
        flipped = bytearray(weights)
        flipped[bit // 8] ^= 1 << (bit % 8)
        with pytest.raises(SnapshotError, match="weights"):
            GreedyPolicy.from_snapshot("qtable", qtable_meta(), bytes(flipped), seed=0)


def test_damage_in_the_tensor_bytes_is_named_a_checksum_mismatch() -> None:
    weights = bytearray(pack_weights({"q": q_table()}))
    weights[-1] ^= 0x01  # the last mantissa bit's byte of the last value: still a float
    with pytest.raises(SnapshotError, match=r"damaged \(checksum mismatch\)"):
        GreedyPolicy.from_snapshot("qtable", qtable_meta(), bytes(weights), seed=0)


@pytest.mark.parametrize(
    ("arrays", "match"),
    [
        ({"q": q_table(3)}, r"weights\.q: expected float64 \(2, 9\), got float64 \(3, 9\)"),
        ({"q": q_table()[:, :8].copy()}, r"weights\.q: expected float64 \(2, 9\)"),
        ({"q": q_table().astype(np.float32)}, r"weights\.q: expected float64 .* got float32"),
        ({"q": q_table(), "extra": np.zeros(1)}, r"missing \[\], unexpected \['extra'\]"),
        ({"Q": q_table()}, r"missing \['q'\], unexpected \['Q'\]"),
        ({}, r"missing \['q'\]"),
        ({"q": np.where(np.eye(2, 9) > 0, np.nan, q_table())}, r"weights\.q: holds a NaN"),
        ({"q": np.full((2, 9), np.inf)}, r"weights\.q: holds a NaN or an infinity"),
    ],
)
def test_other_tensors_than_the_table_are_refused(arrays: dict[str, Any], match: str) -> None:
    with pytest.raises(SnapshotError, match=match):
        GreedyPolicy.from_snapshot("qtable", qtable_meta(), pack_weights(arrays), seed=0)


def test_other_tensors_than_the_network_are_refused() -> None:
    arrays = dqn_arrays()
    GreedyPolicy.from_snapshot("dqn", dqn_meta(), pack_weights(arrays), seed=0)
    name = next(iter(arrays))
    cases = [
        ({**arrays, "extra": np.zeros(1, np.float32)}, dqn_meta(), r"unexpected \['extra'\]"),
        ({k: v for k, v in arrays.items() if k != name}, dqn_meta(), f"missing \\['{name}'\\]"),
        ({**arrays, name: arrays[name].astype(np.float64)}, dqn_meta(), "got float64"),
        (dqn_arrays(frames=4), dqn_meta(), f"weights\\.{name}: expected float32"),
        (arrays, dqn_meta(frames=4), f"weights\\.{name}: expected float32"),
    ]
    for arr, meta, match in cases:
        with pytest.raises(SnapshotError, match=match):
            GreedyPolicy.from_snapshot("dqn", meta, pack_weights(arr), seed=0)


@pytest.mark.parametrize("frames", [0, -1, MAX_FRAME_STACK + 1, 10**9, True, 3.0, "3", None])
def test_a_frame_stack_out_of_range_is_refused_before_a_network_is_built(frames: Any) -> None:
    with pytest.raises(SnapshotError, match=r"metadata\.frame_stack"):
        GreedyPolicy.from_snapshot("dqn", dqn_meta(frames), b"", seed=0)


def test_an_old_format_snapshot_is_refused_with_what_to_do() -> None:
    # format 1: raw little-endian arrays, their layout in the metadata
    q = q_table()
    layout = [{"name": "q", "dtype": "<f8", "shape": [N_BINS, 9], "offset": 0}]
    old = {"format": 1, "n_bins": N_BINS, "arrays": layout}
    with pytest.raises(SnapshotError, match="snapshot format 1, this trackshift reads only 2") as e:
        GreedyPolicy.from_snapshot("qtable", old, q.astype("<f8").tobytes(), seed=0)
    assert "written by another build; rerun with --fresh" in str(e.value)
    for fmt in (None, "2", 2.0, True, SNAPSHOT_FORMAT + 1):
        with pytest.raises(SnapshotError, match=r"metadata\.format"):
            meta = {"n_bins": N_BINS} if fmt is None else {**qtable_meta(), "format": fmt}
            GreedyPolicy.from_snapshot("qtable", meta, pack_weights({"q": q}), seed=0)


def _blob(header: Any, data: bytes = b"", length: int | None = None) -> bytes:
    text = json.dumps(header).encode()
    return (len(text) if length is None else length).to_bytes(8, "little") + text + data


def test_a_hostile_header_is_refused() -> None:
    q = q_table()
    good = pack_weights({"q": q})
    n = int.from_bytes(good[:8], "little")
    meta = json.loads(good[8 : 8 + n])["__metadata__"]
    plain = {"dtype": "F64", "shape": [2, 9], "data_offsets": [0, 144]}
    huge = {"__metadata__": meta, "q": {**plain, "shape": [10**12, 9]}}
    fp8 = {**plain, "dtype": "F8_E4M3"}  # a dtype safetensors knows and numpy does not
    cases = [
        b"",
        b"\xff" * 8 + b"{}",  # a header length beyond any limit
        _blob({}, length=10**6),  # longer than the blob
        b"\x05\0\0\0\0\0\0\0[1,2]",  # not an object
        b'\x03\0\0\0\0\0\0\0{"a',  # not JSON
        _blob({"q": plain}, q.tobytes()),  # no checksum
        _blob(huge, q.tobytes()),  # a shape that the bytes do not hold
        _blob({"__metadata__": meta, "q": {**fp8, "data_offsets": [0, 18]}}, bytes(18)),
        _blob({"__metadata__": meta, "q": plain}, q.tobytes() + b"x"),  # a byte too many
        (100_000).to_bytes(8, "little") + b"[" * 100_000,  # deep nesting
    ]
    for blob in cases:
        with pytest.raises(SnapshotError, match="weights"):
            GreedyPolicy.from_snapshot("qtable", qtable_meta(), blob, seed=0)
    # the same blob built by hand with nothing wrong: each case above is refused for its flaw
    fine = _blob({"__metadata__": meta, "q": plain}, q.tobytes())
    GreedyPolicy.from_snapshot("qtable", qtable_meta(), fine, seed=0)
    with pytest.raises(SnapshotError, match="weights: expected bytes"):
        GreedyPolicy.from_snapshot("qtable", qtable_meta(), "weights", seed=0)  # type: ignore[arg-type]


def test_random_damage_only_ever_raises_a_snapshot_error() -> None:
    weights = pack_weights({"q": q_table()})
    rng = np.random.default_rng(7)
    for _ in range(2000):
        blob = bytearray(weights)
        for at in rng.integers(0, len(blob), size=int(rng.integers(1, 6))):
            blob[int(at)] = int(rng.integers(0, 256))
        if bytes(blob) == weights:
            continue
        with pytest.raises(SnapshotError):
            GreedyPolicy.from_snapshot("qtable", qtable_meta(), bytes(blob), seed=0)


def test_a_network_whose_q_values_overflow_still_acts() -> None:
    # finite weights whose products overflow float32: Q-values of NaN must not stop an evaluation
    arrays = {k: np.full_like(v, 3e38 if "weight" in k else 0.0) for k, v in dqn_arrays().items()}
    arrays["head.4.weight"][:, ::2] *= -1  # each output sums +inf and -inf: NaN
    policy = GreedyPolicy.from_snapshot("dqn", dqn_meta(), pack_weights(arrays), seed=0)
    obs = Observation(np.full((5, 100, 3), 255, dtype=np.uint8), 50.0)
    policy.reset(obs)
    with torch.inference_mode():
        assert torch.isnan(policy._impl._net(torch.ones(1, 3, 5, 100))).all()  # type: ignore[attr-defined]
    assert 0 <= policy.act(obs) < N_ACTIONS
