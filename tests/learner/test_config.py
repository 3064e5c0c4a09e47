import math
import subprocess
import sys
from pathlib import Path

import pytest

from services.common.config_file import ConfigError
from services.learner.agents import AGENTS, AgentSpec
from services.learner.config import LearnerConfig
from services.learner.describe import describe
from services.learner.epsilon import SCHEDULES, InverseTaskDecay
from services.learner.presets import PRESETS, get_preset
from services.learner.strategies import STRATEGIES, Strategy, register
from services.learner.strategies.nsr import NSRPlus


@pytest.mark.parametrize(
    ("changes", "field"),
    [
        ({"method": "ewc2"}, "method"),
        ({"algorithm": "ppo"}, "algorithm"),
        ({"qtable_update": "fast"}, "qtable_update"),
        ({"lr": 0.0}, "lr"),
        ({"lr": -1e-3}, "lr"),
        ({"lr": math.nan}, "lr"),
        ({"gamma": math.inf}, "gamma"),
        ({"gamma": 1.0}, "gamma"),
        ({"buffer_size": 8, "batch_size": 16}, "buffer_size"),
        ({"batch_size": 0}, "batch_size"),
        ({"repeat_update": 1.5}, "repeat_update"),
        ({"epsilon_min": 2.0}, "epsilon_min"),
        ({"target_update_period": 0}, "target_update_period"),
        ({"snapshot_period": -1}, "snapshot_period"),
        ({"no_such_field": 1}, "no_such_field"),
        ({"lr": "fast"}, "lr"),
        ({"method": "gem", "memory_strength": -0.5}, "memory_strength"),
        ({"method": "gem", "buffer_size": 2}, "buffer_size"),
        ({"method": "agem", "reference_period": 0}, "reference_period"),
        ({"method": "agem", "memory_batch_size": 5000}, "memory_batch_size"),
        ({"method": "nsr", "replay_ratio": -1.0}, "replay_ratio"),
        ({"method": "nsr", "nsr_rescore_period": 0}, "nsr_rescore_period"),
        ({"method": "ewc", "ewc_lambda": -1.0}, "ewc_lambda"),
        ({"method": "ewc", "ewc_gamma": 1.5}, "ewc_gamma"),
        ({"method": "ewc", "ewc_samples": 0}, "ewc_samples"),
        ({"method": "ewc", "ewc_samples": 2.5}, "ewc_samples"),
        ({"method": "ewc", "ewc_lamda": 1.0}, "ewc_lamda"),
        ({"ewc_lambda": 1.0}, "ewc_lambda"),  # a setting of another method than er
        ({"algorithm": "qtable", "method": "none", "ewc_lambda": 1.0}, "ewc_lambda"),
    ],
)
def test_errors_name_the_field(changes, field):
    with pytest.raises(ConfigError) as info:
        LearnerConfig.from_mapping(changes)
    assert info.value.field == field
    assert str(info.value).startswith(field)


def test_qtable_refuses_replay():
    with pytest.raises(ConfigError, match="method"):
        get_preset("qtable", {"method": "er"})


def test_from_mapping_round_trip_and_int_for_float():
    config = LearnerConfig.from_mapping({"lr": 1, "algorithm": "qtable", "method": "none"})
    assert config.lr == 1.0 and isinstance(config.lr, float)
    assert LearnerConfig.from_mapping(config.to_dict()) == config


def test_presets_valid_and_overridable():
    assert set(PRESETS) == {
        "qtable", "qtable-speedy", "dqn-er", "ddqn-er", "dqn-gem", "dqn-agem", "dqn-nsr",
        "dqn-ewc", "dqn-online", "er-agem", "er-gem",
    }  # fmt: skip
    for config in PRESETS.values():
        config.validate()
    ewc = get_preset("dqn-ewc")
    assert (ewc.method, ewc.buffer_size, ewc.batch_size) == ("ewc", 10_000, 16)
    assert ewc.method_settings == {"ewc_lambda": 100.0, "ewc_gamma": 1.0, "ewc_samples": 256}
    assert get_preset("dqn-er").buffer_size == 10_000
    assert get_preset("dqn-er").batch_size == 16
    assert get_preset("ddqn-er").algorithm == "double"
    nsr = get_preset("dqn-nsr")
    assert (nsr.buffer_size, nsr.repeat_update, nsr.batch_size) == (1000, 3, 1)
    assert get_preset("dqn-er", {"lr": 1e-3}).lr == 1e-3
    assert get_preset("qtable-speedy").qtable_update == "speedy"


def test_unknown_preset_lists_known():
    with pytest.raises(ConfigError, match="dqn-er"):
        get_preset("nope")


def test_errors_list_the_registry():
    for changes, registry in [
        ({"method": "x"}, STRATEGIES),
        ({"algorithm": "x"}, AGENTS),
        ({"epsilon_schedule": "x"}, SCHEDULES),
    ]:
        with pytest.raises(ConfigError) as info:
            LearnerConfig.from_mapping(changes)
        assert str(info.value).endswith(", ".join(registry)), info.value


class _Probe(Strategy):
    """A method registered by a test only."""


def test_registering_an_entry_makes_it_valid():
    for changes in ({"method": "probe"}, {"algorithm": "probe"}, {"epsilon_schedule": "probe"}):
        with pytest.raises(ConfigError):
            LearnerConfig.from_mapping(changes)
    register("probe")(_Probe)
    AGENTS.add("probe", AgentSpec(AGENTS["dqn"].make, strategies=True))
    SCHEDULES.add("probe", InverseTaskDecay)
    try:
        for changes in ({"method": "probe"}, {"algorithm": "probe"}, {"epsilon_schedule": "probe"}):
            config = LearnerConfig.from_mapping(changes)
            assert config.to_dict().items() >= changes.items()
        with pytest.raises(ValueError, match="twice"):
            register("probe")(_Probe)
    finally:
        STRATEGIES.remove("probe")
        AGENTS.remove("probe")
        SCHEDULES.remove("probe")


def test_a_method_checks_its_own_fields():
    """NSR+'s rescore period is NSR+'s to check: another method ignores it (it is not used)."""
    assert LearnerConfig(method="er", nsr_rescore_period=0).validate() is None
    with pytest.raises(ConfigError, match="nsr_rescore_period"):
        NSRPlus.check_config(LearnerConfig(method="nsr", nsr_rescore_period=0))


def test_method_settings_are_flat_keys_that_round_trip():
    config = get_preset("dqn-ewc", {"ewc_lambda": 3, "ewc_samples": 8})
    flat = config.to_dict()
    assert "method_settings" not in flat
    assert (flat["ewc_lambda"], flat["ewc_gamma"], flat["ewc_samples"]) == (3.0, 1.0, 8)
    assert LearnerConfig.from_mapping(flat) == config
    # leaving the method drops its settings; existing configs' dicts carry no extra key
    assert config.replace(method="er").to_dict() == get_preset("dqn-er").to_dict()
    assert set(get_preset("dqn-er").to_dict()) == {
        f
        for f in LearnerConfig.__dataclass_fields__
        if f not in ("method_settings", "detector_settings")
    }


def test_presets_and_q_table_configs_need_no_torch():
    code = (
        "import sys; from services.learner.presets import get_preset;"
        "get_preset('qtable-speedy'); print('torch' in sys.modules)"
    )
    root = Path(__file__).resolve().parents[2]
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=root
    )
    assert out.stdout.strip() == "False"


def test_describe():
    text = describe(get_preset("dqn-er"))
    assert "buffer_size" in text and text.endswith("parameters: 48613")
    assert "33 deviation bins" in describe(get_preset("qtable"))
