import json

import pytest

from qshaping.config import (ConfigError, EvalConfig, RunConfig, TD3Config, config_to_dict, load_config,
                             run_config_from_dict, save_config)


def test_round_trip_through_json(tmp_path):
    cfg = RunConfig(task="Hopper-v5", steps=1234, seed=7, population=4, td3=TD3Config(hidden=(64, 32)),
                    eval=EvalConfig(every=500, episodes=3))
    save_config(cfg, tmp_path / "config.json")
    assert load_config(tmp_path / "config.json") == cfg
    assert json.loads((tmp_path / "config.json").read_text())["td3"]["hidden"] == [64, 32]


@pytest.mark.parametrize("bad, field", [
    ({"steps": 0}, "steps"), ({"population": 0}, "population"), ({"method": "ppo2"}, "method"),
    ({"seed": -1}, "seed"), ({"td3": {"gamma": 1.5}}, "td3.gamma"), ({"td3": {"tau": 0}}, "td3.tau"),
    ({"td3": {"hidden": []}}, "td3.hidden"), ({"eval": {"every": 0}}, "eval.every"),
    ({"td3": {"policy_delay": 0}}, "td3.policy_delay"),
    ({"td3": {"actor_warmup": -1}}, "td3.actor_warmup"),
    ({"method": "qshaping", "shaping": {"window_n_step": -1}}, "shaping.window_n_step"),
    ({"td3": {"n_step": 0}}, "td3.n_step"),
    ({"method": "qshaping", "shaping": {"anneal_gate": 1.5}}, "shaping.anneal_gate"),
    ({"method": "qshaping", "shaping": {"window_policy_delay": -1}}, "shaping.window_policy_delay"),
])
def test_bad_values_are_refused_with_the_field_named(bad, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        run_config_from_dict(bad)


def test_unknown_keys_are_refused():
    with pytest.raises(ConfigError, match="unknown key.*lerning_rate"):
        run_config_from_dict({"td3": {"lerning_rate": 1e-3}})
    with pytest.raises(ConfigError, match="unknown key.*stepz"):
        run_config_from_dict({"stepz": 3})


def test_malformed_file_gives_clear_error(tmp_path):
    (tmp_path / "config.json").write_text("{not json")
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "config.json")


def test_ddpg_switches_off_td3_changes():
    d = TD3Config.ddpg()
    assert (d.twin_critics, d.target_policy_noise, d.policy_delay) == (False, 0.0, 1)
    assert config_to_dict(TD3Config())["twin_critics"] is True
