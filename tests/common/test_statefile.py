"""The state-file format: every value a service keeps comes back exactly, and a file that is not
one of ours (truncated, corrupted, pickled, another kind or version) is refused by name."""

from __future__ import annotations

import json
import pickle
import random
import struct
from typing import Any

import numpy as np
import pytest
import torch

from protocol.codec import encode
from services.common import statefile
from services.common.statefile import StateFileError, dumps, loads
from services.learner.agents import make_agent
from services.learner.presets import get_preset
from services.simulator.checkpoint import dump_runner, load_runner
from services.simulator.journal import ACTION_LOG, ActionLog
from services.simulator.runner import EnvRunner, Phase
from services.simulator.world import named_world
from tests.learner.helpers import drive

LABEL = "state/test.safetensors"


def same(a: Any, b: Any, where: str = "tree") -> None:
    """Equal in type and value, bit for bit (floats by their IEEE bits, arrays by dtype, shape
    and bytes). Any mapping is a dict when read back (a torch state dict's OrderedDict too)."""
    if isinstance(a, dict):
        assert isinstance(b, dict), where
    else:
        assert type(a) is type(b), f"{where}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, dict):
        assert list(a) == list(b), where
        for k in a:
            same(a[k], b[k], f"{where}[{k!r}]")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            same(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert (a.dtype, a.shape) == (b.dtype, b.shape), where
        assert a.numpy().tobytes() == b.numpy().tobytes(), where
    elif isinstance(a, np.ndarray | np.generic):
        assert (a.dtype, a.shape) == (b.dtype, b.shape), where
        assert a.tobytes() == b.tobytes(), where
    elif isinstance(a, float):
        assert struct.pack("<d", a) == struct.pack("<d", b), where
    else:
        assert a == b, where


def roundtrip(tree: Any, kind: str = "test") -> Any:
    return loads(dumps(kind, tree), kind, LABEL)


def test_every_kind_of_value_comes_back_exactly() -> None:
    odd_nan = struct.unpack("<d", struct.pack("<Q", 0x7FF8_0000_DEAD_BEEF))[0]
    tree = {
        "none": None,
        "bools": [True, False],
        "ints": [0, -1, 2**63 - 1, -(2**63), 2**127 + 12345, -(2**200)],
        "floats": [
            0.1,
            -0.0,
            5e-324,
            1.7976931348623157e308,
            float("inf"),
            -float("inf"),
            float("nan"),
            odd_nan,
        ],
        "text": "déjà vu ✓ \x00",
        "bytes": [b"", b"\x00\xff" * 100, bytearray(b"ab")],
        "tuple": (1, (2.5, "x"), ()),
        "empty": {"dict": {}, "list": [], "tuple": ()},
        3: "an int key",
        (1, 2): {"tuple key": True},
        -7: {0: {1: [None]}},
        "tag-like keys": {"d": 1, "a": "0", "T": [], "m": None},
        "arrays": [
            (np.arange(12) % 5).astype(dt).reshape(3, 4)
            for dt in (
                "bool",
                "uint8",
                "uint16",
                "uint32",
                "uint64",
                "int8",
                "int16",
                "int32",
                "int64",
                "float16",
                "float32",
                "float64",
            )
        ],
        "odd arrays": [
            np.array(2.5),
            np.zeros((0, 3), np.int64),
            np.arange(10.0)[::3],
            np.arange(6, dtype=">i4"),
        ],
        "scalars": [
            np.float64(0.1),
            np.float32(1.5),
            np.int64(-3),
            np.uint64(2**64 - 1),
            np.bool_(True),
        ],
        "tensors": [
            torch.arange(6, dtype=torch.float32).reshape(2, 3),
            torch.tensor(7),
            torch.zeros(0, dtype=torch.int64),
            torch.Generator().manual_seed(5).get_state(),
        ],
    }
    back = roundtrip(tree)
    expected = dict(tree)
    expected["bytes"] = [b"", b"\x00\xff" * 100, b"ab"]  # a bytearray is read back as bytes
    expected["odd arrays"] = [np.array(2.5), np.zeros((0, 3), np.int64), np.arange(10.0)[::3],
                              np.arange(6, dtype="<i4")]  # native byte order  # fmt: skip
    same(back, expected)


def test_rng_states_and_torch_state_dicts_restore_their_owners() -> None:
    gen = np.random.default_rng(11)
    gen.standard_normal(3)
    py = random.Random(4)
    py.random()
    t = torch.Generator().manual_seed(9)
    torch.rand(3, generator=t)
    net = torch.nn.Linear(3, 2)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    net(torch.ones(1, 3)).sum().backward()
    opt.step()
    tree = {"np": gen.bit_generator.state, "py": py.getstate(), "torch": t.get_state(),
            "model": net.state_dict(), "optim": opt.state_dict()}  # fmt: skip
    back = roundtrip(tree)
    same(back, tree)

    gen2, py2, t2 = np.random.default_rng(0), random.Random(0), torch.Generator()
    gen2.bit_generator.state = back["np"]
    py2.setstate(back["py"])
    t2.set_state(back["torch"])
    assert gen2.standard_normal(4).tolist() == gen.standard_normal(4).tolist()
    assert py2.random() == py.random()
    assert torch.equal(torch.rand(5, generator=t2), torch.rand(5, generator=t))
    net2 = torch.nn.Linear(3, 2)
    opt2 = torch.optim.Adam(net2.parameters(), lr=1e-3)
    net2.load_state_dict(back["model"])
    opt2.load_state_dict(back["optim"])
    same(opt2.state_dict(), opt.state_dict())


def test_a_dqn_agent_restored_from_the_format_continues_bit_for_bit() -> None:
    cfg = get_preset("dqn-er", {"batch_size": 8, "buffer_size": 200})
    a = make_agent(cfg, 3)
    rng = np.random.default_rng(0)
    drive(a, rng, 60)
    state = a.state_dict()
    back = roundtrip(state, "learner")
    same(back, state)
    b = make_agent(cfg, 77)
    b.load_state_dict(back)
    rng_a = np.random.default_rng(5)
    rng_b = np.random.default_rng(5)
    assert drive(a, rng_a, 40, start=60) == drive(b, rng_b, 40, start=60)
    same(b.state_dict(), a.state_dict())


def _runner(seed: int = 3) -> EnvRunner:
    world = named_world("default")
    phases = [Phase("straight", world, 60, {}), Phase("zero", world, 60, {"wheel_noise": 0.2})]
    return EnvRunner("train", phases, seed, announce=True)


def test_an_env_runner_restored_mid_episode_publishes_the_same_frames() -> None:
    original = _runner()
    original.start()
    actions = np.random.default_rng(2).integers(1, 9, size=200).tolist()
    for a in actions[:37]:
        original.apply(a)
    copy = load_runner(dump_runner(original), LABEL)
    assert copy.pending is not None and original.pending is not None
    assert encode(copy.pending) == encode(original.pending)
    seen = 0
    for a in actions[37:]:  # on across episode ends and into the second phase
        mine, theirs = original.apply(a), copy.apply(a)
        assert [encode(m) for m in mine] == [encode(m) for m in theirs]
        seen += len(mine)
        if original.done:
            break
    assert copy.done == original.done and copy.phase_index == original.phase_index == 1
    assert seen > 80


def _file_with(tree_text: str, arrays: dict[str, np.ndarray] | None = None, **meta: str) -> bytes:
    """A safetensors file of our layout with a given tree, digest made to match."""
    from safetensors.numpy import save

    arrays = arrays or {}
    fields = {"format": statefile.MAGIC, "version": "1", "kind": "test", "tree": tree_text,
              "sha256": statefile._digest(tree_text, arrays)}  # fmt: skip
    return bytes(save(arrays, metadata={**fields, **meta}))


@pytest.mark.parametrize(
    ("damage", "says"),
    [
        (lambda b: b[: len(b) // 2], "truncated"),
        (lambda b: b[:5], "truncated header"),
        (lambda b: b"", "truncated header"),
        (lambda b: b[:8] + b"{not json" + b[17:], "unparseable header"),
        (lambda b: b"\xff" * 64, "bad header length"),
        (lambda b: b[:-1] + bytes([b[-1] ^ 1]), "checksum"),
        (lambda b: pickle.dumps({"a": 1}), "older trackshift (pickle)"),
        (lambda b: b"\x01\x00" + pickle.dumps({"a": 1}), "older trackshift (pickle)"),
        (lambda b: b"PK\x03\x04" + b"\x00" * 40, "older trackshift (pickle)"),
        (lambda b: _file_with("{}", format="something else"), "no trackshift marker"),
        (lambda b: _file_with("{}", version="2"), "state format '2'"),
        (lambda b: _file_with("{}", kind="learner"), "not of the 'test'"),
        (lambda b: _file_with('{"x":1}'), "corrupted state tree"),
        (lambda b: _file_with('{"a":"9"}'), "corrupted state tree"),
        (lambda b: _file_with("[" * 100_000 + "]" * 100_000), "corrupted state tree"),
        (lambda b: _file_with("not json"), "corrupted state tree"),
    ],
)
def test_a_damaged_or_foreign_file_is_refused_by_name(damage, says) -> None:
    good = dumps("test", {"weights": np.arange(100.0), "n": 3})
    with pytest.raises(StateFileError, match=r"^state/test\.safetensors: ") as err:
        loads(damage(good), "test", LABEL)
    assert says in str(err.value)
    assert "--fresh" in str(err.value)


def test_load_names_the_file_within_the_run_directory(tmp_path) -> None:
    path = tmp_path / "state" / "x.safetensors"
    statefile.save(path, "test", {"v": (1, 2)})
    assert statefile.load(path, "test") == {"v": (1, 2)}
    path.write_bytes(path.read_bytes()[:40])
    with pytest.raises(StateFileError, match=r"^state/x\.safetensors: "):
        statefile.load(path, "test")
    with pytest.raises(StateFileError, match="cannot be read"):
        statefile.load(tmp_path / "state" / "missing.safetensors", "test")


@pytest.mark.parametrize("value", [object(), {1j}, np.array([1j]), np.array(["a"]), 1j])
def test_a_value_that_is_not_data_is_not_written(value) -> None:
    with pytest.raises(TypeError, match="cannot store"):
        dumps("test", {"x": [value]})


def test_the_tree_is_json_in_the_header() -> None:
    data = dumps("test", {"n": 1})
    n = int.from_bytes(data[:8], "little")
    meta = json.loads(data[8 : 8 + n])["__metadata__"]
    assert meta["format"] == statefile.MAGIC and meta["kind"] == "test"
    assert json.loads(meta["tree"]) == {"d": {"n": 1}}


def test_an_action_log_record_out_of_range_is_refused_not_applied(tmp_path) -> None:
    path = tmp_path / "state" / ACTION_LOG
    log = ActionLog(path)
    log.append(0, 3)
    log.append(1, 8)
    log.close()
    assert ActionLog.read(path) == [(0, 3), (1, 8)]
    with open(path, "ab") as f:
        f.write(struct.pack("<qB", 2, 9))
    with pytest.raises(StateFileError, match=r"^state/sim-actions.log: record 2 .*--fresh"):
        ActionLog.read(path)


def test_any_flipped_byte_or_cut_of_a_real_file_is_refused() -> None:
    cfg = get_preset("dqn-er", {"batch_size": 8, "buffer_size": 50})
    agent = make_agent(cfg, 1)
    drive(agent, np.random.default_rng(0), 30)
    good = dumps("learner", {"agent": agent.state_dict(), "note": "x"})
    rng = np.random.default_rng(7)
    header_end = 8 + int.from_bytes(good[:8], "little")
    spots = [*rng.integers(0, header_end, 300).tolist(), *rng.integers(0, len(good), 100).tolist()]
    for i in spots:
        bad = bytearray(good)
        bad[i] ^= 1 << int(rng.integers(0, 8))
        with pytest.raises(StateFileError):
            loads(bytes(bad), "learner", LABEL)
    for n in range(0, len(good), max(1, len(good) // 200)):
        with pytest.raises(StateFileError):
            loads(good[:n], "learner", LABEL)
