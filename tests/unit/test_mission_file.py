"""Mission files: every shipped mission loads, a bad file names its key, before anything runs."""
from __future__ import annotations

import logging

import pytest

from mission.mission_file import MISSIONS_DIR, MissionError, load_mission


@pytest.mark.parametrize("name", ["quickstart", "paper-simple", "paper-complex", "endurance"])
def test_shipped_missions_load(name):
    m = load_mission(name)
    assert m.path == MISSIONS_DIR / f"{name}.toml"
    cfg = m.train_config(explore="epsilon", seed=2)
    assert cfg.explore.kind.value == "epsilon" and cfg.seed == 2


def test_paper_missions_follow_the_fair_protocol():
    """Four arms (ε-greedy + prioritized replay beside guidance), >= 5 seeds, the same
    budget in env steps for every arm, held-out validation and test worlds, a ceiling."""
    for name, world in (("paper-simple", "simple"), ("paper-complex", "complex")):
        m = load_mission(name)
        assert m.explorations == ("epsilon", "epsilon_per", "convergence", "guidance")
        assert len(m.seeds) >= 5
        assert set(m.baselines) == {"reactive", "random"}
        cfgs = {arm: m.train_config(arm, 0) for arm in m.explorations}
        assert {c.total_steps for c in cfgs.values()} == {12000}
        assert all(c.episodes is None for c in cfgs.values())
        assert cfgs["epsilon_per"].replay.prioritized and cfgs["guidance"].replay.prioritized
        assert not cfgs["epsilon"].replay.prioritized
        c = cfgs["guidance"]
        assert c.eval_every_steps and c.eval_episodes >= 10 and c.test_episodes >= 10
        assert c.kestrel.world == world and c.kestrel.layout_per_episode
        assert 0 < c.env.max_altitude_m <= 3.0
        assert m.paper.reward_ratio_guidance_vs_epsilon


def test_quickstart_is_one_bounded_guidance_run():
    m = load_mission("quickstart")
    cfg = m.train_config(seed=m.seeds[0])
    assert cfg.explore.kind.value == "guidance" and cfg.kestrel.world == "simple"
    assert cfg.total_steps is not None and cfg.total_steps <= 20000


@pytest.mark.parametrize("text, needle", [
    ("[mission]\nname='x'\nexplorations=['epsilon','greedy']\n", "mission.explorations: unknown 'greedy'"),
    ("[mission]\nname='x'\nseeds=0\n", "mission.seeds = 0"),
    ("[mission]\nname='x'\njobz=2\n", "unknown key mission.jobz"),
    ("[mission]\nname='x'\njobs='many'\n", 'mission.jobs = \'many\': must be an integer >= 1 or "auto"'),
    ("[mission]\nname='x'\njobs=0\n", "mission.jobs = 0"),
    ("[mission]\nname='x'\n[train]\nepisodes=-3\n", "episodes"),
    ("[mission]\nname='x'\n[train.d3qn]\nlearning_rat=1e-3\n", "d3qn.learning_rat"),
    ("[mission]\nname='x'\n[train.explore]\nkind='nope'\n", "explore.kind"),
    ("[mision]\nname='x'\n", "unknown table 'mision'"),
    ("[mission\nname='x'\n", "not valid TOML"),
    ("[mission]\nname='x'\nbaselines=['reactive','reactive']\n", "repeat"),
    ("[mission]\nname='x'\n[paper]\nreward_ratio_guidance_vs_epsilon=-1\n", "paper.reward_ratio"),
    ("[mission]\nname='x'\nblock_episodes=0\n", "mission.block_episodes = 0"),
    ("[mission]\nname='x'\nblock_episodes=20\n[train]\nblock_episodes=50\n",
     "mission.block_episodes = 20 and train.block_episodes = 50 disagree"),
    ("[mission]\nname='x'\n[train]\nblock_episodes=0\n", "block_episodes"),
])
def test_bad_mission_names_the_key(tmp_path, text, needle):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(MissionError) as e:
        load_mission(f)
    assert needle in str(e.value) and str(f) in str(e.value)


@pytest.mark.parametrize("text, block", [
    ("[mission]\nname='x'\nblock_episodes=20\n", 20),
    ("[mission]\nname='x'\n[train]\nblock_episodes=30\n", 30),
    ("[mission]\nname='x'\nblock_episodes=40\n[train]\nblock_episodes=40\n", 40),
    ("[mission]\nname='x'\n", 100),  # TrainConfig's default
])
def test_one_block_size_for_the_report_and_the_trials(tmp_path, text, block):
    """mission.block_episodes is how a mission file sets the trials' block_episodes: the
    report's blocks and each trial's own summary use the same number."""
    f = tmp_path / "m.toml"
    f.write_text(text)
    m = load_mission(f)
    assert m.block_episodes == block
    assert m.train_config("epsilon", 3).block_episodes == block


def test_unknown_mission_name_lists_the_shipped_ones():
    with pytest.raises(MissionError, match="paper-simple"):
        load_mission("paper-simpel")


@pytest.mark.parametrize("cmd", ["train", "compare"])
def test_cli_refuses_a_bad_mission_before_starting(tmp_path, cmd, capsys):
    """Through the CLI's own entry point, in this process (the refusal comes before any
    process is started; the exit code of a real ``kestrel`` process is checked elsewhere)."""
    from mission import cli
    f = tmp_path / "bad.toml"
    f.write_text("[mission]\nname='x'\n[train.d3qn]\nbatch_size=0\n")
    out = tmp_path / "out"
    args = [cmd, "--mission", str(f)]
    args += ["--run-dir", str(out)] if cmd == "train" else ["--out", str(out)]
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level  # `kestrel train` configures logging
    try:
        code = cli.main(args)
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)
    text = "".join(capsys.readouterr())
    assert code == 2, text
    assert "d3qn.batch_size" in text
    assert not (out / "episodes.csv").exists() and not (out / "trials").exists()


def test_train_with_a_mission_and_an_env_id_keeps_the_missions_train_setup(tmp_path):
    import argparse

    from mission.train import add_arguments, resolve_config
    f = tmp_path / "m.toml"
    f.write_text("[mission]\nname='m'\nseeds=[4]\n[train]\nepisodes=7\n[train.d3qn]\nbatch_size=16\n")
    p = argparse.ArgumentParser()
    add_arguments(p)
    cfg = resolve_config(p.parse_args(["--mission", str(f), "--env-id", "CartPole-v1"]))
    assert (cfg.env_id, cfg.episodes, cfg.d3qn.batch_size, cfg.seed) == ("CartPole-v1", 7, 16, 4)
    alone = resolve_config(p.parse_args(["--env-id", "CartPole-v1"]))  # the config's defaults
    assert alone.env_id == "CartPole-v1" and alone.d3qn.batch_size != 16


def test_train_config_and_mission_are_one_flag(tmp_path, capsys):
    """``kestrel train --mission X`` is ``--config X``: a shipped mission's name, a mission
    file or a config file, whichever flag names it, through one reading."""
    import argparse

    from agent.learn.config import config_to_dict, to_toml
    from mission.train import TrainCliError, add_arguments, resolve_config
    p = argparse.ArgumentParser()
    add_arguments(p)

    def cfg(*argv):
        return config_to_dict(resolve_config(p.parse_args(list(argv))))

    quick = load_mission("quickstart")
    assert cfg("--mission", "quickstart") == cfg("--config", "quickstart") == cfg() == \
        config_to_dict(quick.train_config(seed=quick.seeds[0]))
    m = tmp_path / "m.toml"
    m.write_text("[mission]\nname='m'\nseeds=[4]\n[train]\nepisodes=7\n")
    assert cfg("--config", str(m)) == cfg("--mission", str(m))
    assert (cfg("--config", str(m))["episodes"], cfg("--config", str(m))["seed"]) == (7, 4)
    run_cfg = tmp_path / "config.toml"  # a run's config.toml: a config, not a mission
    run_cfg.write_text(to_toml(resolve_config(p.parse_args(["--mission", str(m)]))))
    assert cfg("--mission", str(run_cfg)) == cfg("--config", str(run_cfg)) == cfg("--config", str(m))
    assert p.parse_args(["--mission", "a"]).config == "a"
    p.print_help()
    assert "--config FILE|NAME, --mission FILE|NAME" in " ".join(capsys.readouterr().out.split())
    with pytest.raises(TrainCliError, match="no mission 'nonesuch': shipped missions are"):
        resolve_config(p.parse_args(["--config", "nonesuch"]))
    with pytest.raises(TrainCliError, match="none.toml: cannot read"):
        resolve_config(p.parse_args(["--mission", str(tmp_path / "none.toml")]))


def test_jobs_auto_is_one_trial_per_cpu_of_this_process(monkeypatch):
    import os

    from mission.mission_file import resolve_jobs
    for name in ("paper-simple", "paper-complex"):
        assert load_mission(name).jobs is None  # "auto"
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 3, 5})
    assert resolve_jobs(None) == 3 and resolve_jobs(2) == 2


def test_a_folder_named_like_a_shipped_mission_does_not_shadow_it(tmp_path, monkeypatch):
    from mission.mission_file import find_mission
    monkeypatch.chdir(tmp_path)
    (tmp_path / "image-chain").mkdir()  # e.g. a compare --out folder of that name
    assert find_mission("image-chain") == MISSIONS_DIR / "image-chain.toml"
    (tmp_path / "mine.toml").write_text("[mission]\n")
    assert find_mission("mine.toml").resolve() == tmp_path / "mine.toml"  # a file still wins
    with pytest.raises(MissionError, match="is a folder, not a mission file"):
        find_mission(str(tmp_path / "image-chain"))
    with pytest.raises(MissionError, match="does not exist"):
        find_mission("nowhere/x.toml")


@pytest.mark.parametrize("flag", [["--world", "complex"], ["--no-detector"],
                                  ["--connect", "udpin:0.0.0.0:14540"]])
def test_kestrel_env_flags_with_an_env_id_are_refused(flag):
    import argparse

    from mission.train import TrainCliError, add_arguments, resolve_config
    p = argparse.ArgumentParser()
    add_arguments(p)
    with pytest.raises(TrainCliError, match=f"{flag[0]} configures the Kestrel env"):
        resolve_config(p.parse_args(["--env-id", "CartPole-v1", *flag]))
