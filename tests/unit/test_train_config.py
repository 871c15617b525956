"""TrainConfig: TOML out and back in, and errors that name the field."""
from __future__ import annotations

import pytest

from agent.learn.config import (ConfigError, ExploreKind, TargetUpdate, TrainConfig,
                                apply_overrides, config_from_dict, load_config, to_toml)
from agent.learn.kestrel_config import KestrelTrainConfig


def test_toml_round_trip_is_exact(tmp_path):
    cfg = apply_overrides(TrainConfig(), {"explore.kind": "convergence", "d3qn.gamma": 0.95,
                                          "d3qn.target_update": "hard", "seed": 7,
                                          "env.geofence_radius_m": 12.5, "total_steps": 900})
    path = tmp_path / "config.toml"
    path.write_text(to_toml(cfg))
    back = load_config(path)
    assert back == cfg
    assert back.explore.kind is ExploreKind.CONVERGENCE
    assert back.d3qn.target_update is TargetUpdate.HARD
    assert back.env.geofence_radius_m == 12.5
    assert to_toml(back) == to_toml(cfg)


def test_none_values_survive(tmp_path):
    cfg = apply_overrides(TrainConfig(), {"episodes": None, "total_steps": 1000})
    path = tmp_path / "c.toml"
    path.write_text(to_toml(cfg))
    assert load_config(path).episodes is None


def test_prioritized_replay_follows_the_strategy():
    assert TrainConfig().replay.prioritized  # guidance: rank-based PER (Algorithm 2)
    assert not apply_overrides(TrainConfig(), {"explore.kind": "epsilon"}).replay.prioritized
    assert apply_overrides(TrainConfig(), {"explore.kind": "epsilon",
                                           "d3qn.prioritized_replay": True}).replay.prioritized


@pytest.mark.parametrize("data, needle", [
    ({"explore": {"kind": "greedy"}}, "explore.kind = 'greedy': allowed values are 'epsilon', "
                                      "'convergence', 'guidance'"),
    ({"d3qn": {"learning_rat": 1e-3}}, "unknown key 'd3qn.learning_rat'"),
    ({"d3qn": {"gamma": 1.5}}, "d3qn.gamma = 1.5: must be in [0, 1]"),
    ({"d3qn": {"batch_size": "big"}}, "d3qn.batch_size = 'big': expected an integer"),
    ({"episodes": 0}, "episodes = 0: must be >= 1"),
    ({"env": {"max_steps": 0}}, "max_steps"),
])
def test_errors_name_the_field(data, needle):
    with pytest.raises(ConfigError) as exc:
        config_from_dict(data)
    assert needle in str(exc.value)


def test_bad_toml_file(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[d3qn\nlearning_rate = ")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(p)
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml")


def test_replay_prioritized_is_resolved_from_the_one_knob_and_a_disagreeing_file_is_refused():
    from agent.learn.config import (ConfigError, ExploreKind, apply_overrides, config_from_dict,
                                    config_to_dict)
    guidance = config_from_dict({"explore": {"kind": "guidance"}})
    assert guidance.replay.prioritized  # guidance's default: rank-based
    # a run's own config.toml round-trips (replay.prioritized as resolved)
    again = config_from_dict(config_to_dict(guidance))
    assert again.replay.prioritized and again.explore.kind is ExploreKind.GUIDANCE
    # switching the strategy re-resolves the replay, as the arms of a comparison need
    eps = apply_overrides(guidance, {"explore.kind": "epsilon"})
    assert not eps.replay.prioritized
    eps_per = apply_overrides(guidance, {"explore.kind": "epsilon",
                                         "d3qn.prioritized_replay": True})
    assert eps_per.replay.prioritized
    # a file that sets the derived field against the knob is refused, not overwritten
    with pytest.raises(ConfigError, match="set d3qn.prioritized_replay, the one knob"):
        config_from_dict({"explore": {"kind": "epsilon"}, "replay": {"prioritized": True}})
    with pytest.raises(ConfigError, match="disagrees"):
        apply_overrides(guidance, {"replay.prioritized": False})


def test_a_gymnasium_run_carries_no_kestrel_sections():
    """A CartPole run's config.toml has no [kestrel] or [env]; giving one is refused (it
    would be ignored), and switching env_id drops the other env's sections."""
    import tomllib

    from agent.learn.config import ConfigError, TrainConfig, apply_overrides, config_from_dict, to_toml
    text = to_toml(TrainConfig(env_id="CartPole-v1"))
    assert "[kestrel]" not in text and "[env]" not in text and "kestrel" not in text.split("[d3qn]")[0]
    assert type(config_from_dict(tomllib.loads(text))) is TrainConfig  # no env sections at all
    with pytest.raises(ConfigError, match=r"\[kestrel\] configure the Kestrel env.*CartPole-v1"):
        config_from_dict({"env_id": "CartPole-v1", "kestrel": {"world": "complex"}})
    with pytest.raises(ConfigError, match=r"\[env\]"):
        apply_overrides(TrainConfig(env_id="CartPole-v1"), {"env.max_steps": 50})
    gym_run = apply_overrides(KestrelTrainConfig(), {"env_id": "CartPole-v1"})
    assert type(gym_run) is TrainConfig and not hasattr(gym_run, "kestrel")
    back = apply_overrides(gym_run, {"env_id": None})
    assert isinstance(back, KestrelTrainConfig)
    assert back.kestrel.world == "simple" and back.env.max_steps == KestrelTrainConfig().env.max_steps
    with pytest.raises(ConfigError, match=r"\[kestrel\] and \[env\] configure the Kestrel env"):
        KestrelTrainConfig(env_id="CartPole-v1")


def test_an_older_gymnasium_runs_config_toml_still_reads(tmp_path, caplog):
    """Resume or report of a CartPole run written before the sections left: its config.toml
    carries [kestrel] and [env] (written, never used). Read from a file they are dropped —
    silently at the defaults, with a warning when they differ (they were always ignored)."""
    import logging

    from agent.env.config import EnvConfig
    from agent.learn.config import config_to_dict, load_config, to_toml
    from agent.learn.kestrel_config import KestrelEnvSpec
    old = config_to_dict(TrainConfig(env_id="CartPole-v1"))
    old["kestrel"] = config_to_dict(KestrelEnvSpec())
    old["env"] = config_to_dict(EnvConfig())
    f = tmp_path / "config.toml"
    f.write_text(to_toml(old))
    with caplog.at_level(logging.WARNING):
        assert type(load_config(f)) is TrainConfig
    assert not caplog.records
    old["env"]["max_steps"] = 7
    f.write_text(to_toml(old))
    with caplog.at_level(logging.WARNING):
        assert not hasattr(load_config(f), "env")
    assert "[env] is ignored" in caplog.text and "[kestrel]" not in caplog.text


def test_the_retired_env_seed_reads_at_its_old_default_and_is_refused_when_set(tmp_path):
    """env.seed was a twin of reset(seed=); older config.toml files carry ``seed = "none"``."""
    from agent.learn.config import config_from_dict, config_to_dict, load_config, to_toml
    old = config_to_dict(KestrelTrainConfig())
    old["env"]["seed"] = None
    f = tmp_path / "config.toml"
    f.write_text(to_toml(old))
    assert load_config(f).env == KestrelTrainConfig().env
    old["env"]["seed"] = 3
    with pytest.raises(ConfigError, match="env.seed = 3: retired"):
        config_from_dict(old)


def test_the_learner_reads_no_setting_of_the_kestrel_env():
    """The env's own sections ([kestrel], [env]) belong to its env source (mission/train.py):
    no module of the learner reads them, so a gymnasium run and a Kestrel run share every
    line of the loop. Only the config's own I/O and the policy file (which rebuilds the env's
    observation when a trained policy flies) may name them."""
    import ast
    from pathlib import Path

    import agent.learn

    owners = {"config.py", "policy.py"}
    for path in sorted(Path(agent.learn.__file__).parent.glob("*.py")):
        if path.name in owners:
            continue
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Attribute) and node.attr in ("kestrel", "env"):
                base = ast.unparse(node.value)
                assert not base.endswith(("config", "cfg")), f"{path.name}: {ast.unparse(node)}"
            if isinstance(node, ast.ImportFrom) and node.module:
                assert not node.module.startswith(("agent.link", "sim_bridge")), path.name
