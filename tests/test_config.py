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
    ({"experimental": {"actor_warmup": -1}}, "experimental.actor_warmup"),
    ({"method": "qshaping", "shaping": {"actor_hold": -1}}, "shaping.actor_hold"),
    ({"td3": {"n_step": 0}}, "td3.n_step"),
    ({"method": "qshaping", "shaping": {"anneal_gate": 1.5}}, "shaping.anneal_gate"),
    ({"method": "qshaping", "shaping": {"trust_episodes": -1}}, "shaping.trust_episodes"),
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


def test_a_run_folder_of_another_config_version_is_refused_with_the_commit_that_resumes_it(tmp_path):
    save_config(RunConfig(), tmp_path / "config.json")
    data = json.loads((tmp_path / "config.json").read_text())
    assert data["config_version"] == 2
    del data["config_version"]  # what every folder written before the main-path refactoring looks like
    (tmp_path / "config.json").write_text(json.dumps(data))
    with pytest.raises(ConfigError, match=r"config version 1; this qshaping reads version 2\. Commit 5afc4c1bf128"):
        load_config(tmp_path / "config.json")
    data["config_version"] = 3
    (tmp_path / "config.json").write_text(json.dumps(data))
    with pytest.raises(ConfigError, match="config version 3"):
        load_config(tmp_path / "config.json")


def test_deleted_variants_are_unknown_keys():
    """The research variants that did not help are gone from the main path (notebook/ keeps their tables)."""
    for key in ("q_mode", "q_target", "q_filter", "anneal_q", "hold_noise", "window_n_step", "release_fresh_adam"):
        with pytest.raises(ConfigError, match=f"unknown key.*{key}"):
            run_config_from_dict({"method": "qshaping", "shaping": {key: 1}})
