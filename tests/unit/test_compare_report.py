"""The report of ``kestrel compare`` on hand-made run directories with known numbers: the
IQM / CI / PoI in summary.json are mission.stats' on the same numbers, the sentences say what
the intervals support, the curves are against env steps, old run directories still report,
and the provenance is there."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mission import stats
from mission.mission_file import Mission, PaperFigures

REPS = 300
TEST_WORLDS = [12_000_000 + j for j in range(4)]
# final test return per seed: guidance clearly above ε-greedy, convergence overlapping it
TEST_RETURN = {"epsilon": [1.0, 2.0, 3.0, 4.0, 5.0],
               "convergence": [1.5, 2.5, 3.5, 4.5, 5.5],
               "guidance": [20.0, 21.0, 22.0, 23.0, 24.0],
               "epsilon_per": [2.0, 3.0, 4.0, 5.0, 6.0]}
TRAIN_SCALE = {"epsilon": 1.0, "convergence": 1.1, "guidance": 3.0, "epsilon_per": 1.2}
EPISODES = 30
STEPS = 10  # steps per episode: global_step of episode i is 10 (i + 1) + a per-seed shift


def _toml(arm: str, seed: int) -> str:
    from agent.learn.config import TrainConfig, apply_overrides, to_toml
    kind = "epsilon" if arm == "epsilon_per" else arm
    return to_toml(apply_overrides(TrainConfig(), {"explore.kind": kind, "seed": seed}))


def _trial(out: Path, arm: str, seed: int, *, old: bool = False) -> Path:
    """A run directory: reward of episode i = scale · (i + seed), 10 steps each; validation
    every 100 env steps (return 0.1 · step · scale); the test rows average TEST_RETURN."""
    d = out / "trials" / f"{arm}-s{seed}"
    d.mkdir(parents=True)
    (d / "config.toml").write_text(_toml(arm, seed))
    scale = TRAIN_SCALE[arm]
    with open(d / "episodes.csv", "w") as f:
        if old:
            f.write("episode,steps,reward\n")
            f.writelines(f"{i},{STEPS},{scale * (i + seed)}\n" for i in range(EPISODES))
        else:
            f.write("episode,global_step,steps,reward,status,coverage_cells\n")
            f.writelines(f"{i},{STEPS * (i + 1) + seed},{STEPS},{scale * (i + seed)},"
                         f"time_limit,{i}\n" for i in range(EPISODES))
    with open(d / "eval.csv", "w") as f:
        if old:
            f.write("after_episode,global_step,eval_episode,steps,reward,status,world_seed\n")
            for k in (10, 20, 30):
                f.writelines(f"{k},{STEPS * k},{j},5,{0.1 * STEPS * k * scale + j},crash,"
                             f"{8_000_000 + j}\n" for j in range(2))
        else:
            f.write("after_episode,global_step,split,eval_episode,steps,reward,status,"
                    "world_seed\n")
            for k in (10, 20, 30):
                f.writelines(f"{k},{STEPS * k},val,{j},5,{0.1 * STEPS * k * scale + j},crash,"
                             f"{8_000_000 + j}\n" for j in range(2))
            t = TEST_RETURN[arm][seed]
            # four test episodes around the trial's test return (mean exactly t)
            for j, dv in enumerate((-1.0, 1.0, -0.5, 0.5)):
                f.write(f"30,{STEPS * 30},test,{j},5,{t + dv},crash,{TEST_WORLDS[j]}\n")
    summary = {"status": "completed", "explore": arm, "seed": seed,
               "global_step": STEPS * EPISODES + seed, "episodes": EPISODES}
    if not old:
        summary |= {"arm": arm, "test_return": TEST_RETURN[arm][seed]}
    (d / "summary.json").write_text(json.dumps(summary))
    return d


def _baseline(out: Path, policy: str, seed: int, rewards: list[float]) -> None:
    d = out / "baselines" / f"{policy}-s{seed}"
    d.mkdir(parents=True)
    with open(d / "episodes.csv", "w") as f:
        f.write("episode,steps,reward,status,world_seed\n")
        f.writelines(f"{j},7,{r},crash,{TEST_WORLDS[j]}\n" for j, r in enumerate(rewards))
    (d / "summary.json").write_text("{}")


def _mission(tmp_path: Path, arms, seeds, baselines=("reactive", "random")) -> Mission:
    return Mission(name="t", path=tmp_path / "t.toml", description="test",
                   explorations=tuple(arms), seeds=tuple(seeds), train={"block_episodes": 10},
                   baselines=tuple(baselines), baseline_episodes=4,
                   paper=PaperFigures(reward_ratio_guidance_vs_epsilon=1.7, steps_guidance=90,
                                      steps_epsilon=60, note="Roghair et al., Fig. 5"))


ARMS = ("epsilon", "convergence", "guidance", "epsilon_per")
SEEDS = (0, 1, 2, 3, 4)
REACTIVE = [9.0, 10.0, 11.0, 10.0]  # mean 10: below guidance's CI, above ε-greedy's
RANDOM = [-5.0, -4.0, -6.0, -5.0]


@pytest.fixture(scope="module")
def full(tmp_path_factory):
    """Four arms × five seeds and both baselines; the report written once via compare.py."""
    from mission.compare import write_report
    out = tmp_path_factory.mktemp("cmp")
    for arm in ARMS:
        for s in SEEDS:
            _trial(out, arm, s)
    for s in SEEDS:
        _baseline(out, "reactive", s, REACTIVE)
        _baseline(out, "random", s, RANDOM)
    mission = _mission(out, ARMS, SEEDS)
    table, files = write_report(mission, out, reps=REPS)
    text = (out / "summary.json").read_text()
    numbers = json.loads(text, parse_constant=lambda c: pytest.fail(f"{c} in summary.json"))
    return out, mission, table, files, numbers, (out / "summary.md").read_text()


def _sentences(numbers, **match) -> list[str]:
    return [c["sentence"] for c in numbers["comparisons"]
            if all(c[k] == v for k, v in match.items())]


def test_iqm_ci_and_mean_are_mission_stats_on_the_same_numbers(full):
    _, _, _, _, numbers, _ = full
    want = stats.score_stats(TEST_RETURN, reps=REPS)
    for arm in ARMS:
        got = numbers["arms"][arm]["test_return"]
        w = want[arm]
        assert got["scores"] == TEST_RETURN[arm]
        assert got["n"] == 5
        assert got["iqm"] == pytest.approx(w.iqm.value)
        assert got["iqm_ci"] == pytest.approx([w.iqm.low, w.iqm.high])
        assert got["mean"] == pytest.approx(w.mean.value)
        assert got["mean_ci"] == pytest.approx([w.mean.low, w.mean.high])
        assert got["iqm_ci"][0] <= got["iqm"] <= got["iqm_ci"][1]
    # last block of 10 episodes: scale · mean(20..29 + seed)
    lb = {a: [TRAIN_SCALE[a] * (24.5 + s) for s in SEEDS] for a in ARMS}
    want_lb = stats.score_stats(lb, reps=REPS)
    for arm in ARMS:
        got = numbers["arms"][arm]["last_block_reward"]
        assert got["scores"] == pytest.approx(lb[arm])
        assert got["iqm_ci"] == pytest.approx([want_lb[arm].iqm.low, want_lb[arm].iqm.high])


def test_poi_over_epsilon_is_mission_stats_on_the_same_numbers(full):
    _, _, _, _, numbers, _ = full
    want = stats.probability_of_improvement(TEST_RETURN, "epsilon", reps=REPS)
    assert numbers["arms"]["epsilon"]["poi_vs_epsilon"] is None
    for arm in ("convergence", "guidance", "epsilon_per"):
        got = numbers["arms"][arm]["poi_vs_epsilon"]["test_return"]
        assert got["value"] == pytest.approx(want[arm].poi.value)
        assert got["ci"] == pytest.approx([want[arm].poi.low, want[arm].poi.high])
    assert numbers["arms"]["guidance"]["poi_vs_epsilon"]["test_return"]["value"] == 1.0


def test_sentences_say_what_the_intervals_support(full):
    _, _, _, _, numbers, md = full
    [g] = _sentences(numbers, kind="iqm_ci", measure="test_return", arm="guidance")
    assert "guidance's IQM test return CI [" in g and "lies above ε-greedy's [" in g, g
    [c] = _sentences(numbers, kind="iqm_ci", measure="test_return", arm="convergence")
    assert "overlaps ε-greedy's [" in c and c.endswith("no difference shown"), c
    [pg] = _sentences(numbers, kind="poi", measure="test_return", arm="guidance")
    assert "lies above 0.5: improvement shown" in pg, pg
    [pc] = _sentences(numbers, kind="poi", measure="test_return", arm="convergence")
    assert "includes 0.5: improvement not shown" in pc, pc
    [per] = _sentences(numbers, kind="iqm_ci", measure="test_return", arm="epsilon_per")
    assert per.startswith("ε-greedy + PER's IQM test return CI")
    for s in (g, c, pg, pc):
        assert s in md
    assert "## What the intervals support" in md


def test_baselines_on_the_same_test_worlds_and_who_beats_them(full):
    _, _, table, _, numbers, md = full
    r = numbers["baselines"]["reactive"]
    assert r["episodes"] == 4 * len(SEEDS) and r["seeds"] == list(SEEDS)
    assert r["return_per_episode"]["mean"] == pytest.approx(10.0)
    assert r["return_per_episode"]["iqm"] == pytest.approx(
        stats.score_stats({"r": REACTIVE * 5}, reps=REPS)["r"].iqm.value)
    assert r["same_test_worlds_as_trials"] is True and r["world_seeds"] == TEST_WORLDS
    assert numbers["test_worlds_shared_by_trials"] is True
    g = numbers["arms"]["guidance"]["vs_baselines"]["reactive"]
    assert g["beats"] is True and g["relation"] == "above"
    assert g["iqm_difference"] == pytest.approx(22.0 - r["return_per_episode"]["iqm"])
    assert "the CI lies above the baseline's mean: guidance beats reactive" in g["sentence"]
    e = numbers["arms"]["epsilon"]["vs_baselines"]["reactive"]
    assert e["beats"] is False and e["relation"] == "below"
    assert numbers["arms"]["epsilon"]["vs_baselines"]["random"]["beats"] is True
    assert "| baseline: reactive | 0,1,2,3,4 | 20 | 10.00 |" in table
    assert g["sentence"] in md


def test_table_and_the_papers_measure(full):
    _, _, table, _, numbers, md = full
    assert "| guidance | 0,1,2,3,4 | 30,30,30,30,30 | 300,301,302,303,304 | 22.00 [" in table
    eps, gui = numbers["arms"]["epsilon"], numbers["arms"]["guidance"]
    assert eps["env_steps"] == [300, 301, 302, 303, 304] and eps["episodes"] == [30] * 5
    # 30 episodes < 100: the paper's block is the whole run, mean(0..29 + seed) · scale
    assert eps["paper_block_reward"]["scores"] == pytest.approx([14.5 + s for s in SEEDS])
    assert gui["paper_block_ratio_to_epsilon"] == pytest.approx(3.0)
    assert gui["ratio_to_epsilon"] == pytest.approx(3.0)
    assert eps["paper_block_ratio_to_epsilon"] == pytest.approx(1.0)
    assert numbers["paper"]["reward_ratio_guidance_vs_epsilon"] == 1.7
    assert numbers["paper"]["ours"]["reward_ratio_guidance_vs_epsilon"] == pytest.approx(3.0)
    assert "paper **1.7×**, ours 3.00×" in md and "Roghair et al., Fig. 5" in md
    assert eps["trials"][0]["test_return_source"] == "eval.csv"
    assert eps["trials"][0]["test_episodes"] == 4


def test_curves_against_env_steps_and_the_figures(full):
    out, _, _, files, numbers, md = full
    for f in ("reward.png", "steps.png", "reward_steps.png", "eval_steps.png", "summary.md",
              "summary.json"):
        assert (out / f).stat().st_size > 0, f
        assert out / f in files
    rs = numbers["curves"]["reward_steps"]
    grid = np.asarray(rs["env_steps"])
    # from the latest first episode end (10 + 4) to the earliest last one (300)
    assert len(grid) == 50 and grid[0] == 14 and grid[-1] == 300
    from mission.compare_report import trailing_mean
    want = []
    for s in SEEDS:
        x = STEPS * (np.arange(EPISODES) + 1) + s
        want.append(np.interp(grid, x, trailing_mean([3.0 * (i + s) for i in range(EPISODES)],
                                                     10)))
    w = stats.iqm_curve({"g": np.array(want)}, reps=REPS)["g"]
    got = rs["arms"]["guidance"]
    assert got["n"] == 5
    assert got["iqm"] == pytest.approx(w.iqm.tolist())
    assert got["ci_low"] == pytest.approx(w.low.tolist())
    ev = numbers["curves"]["eval_steps"]
    assert ev["env_steps"][0] == 100 and ev["env_steps"][-1] == 300
    # validation return: mean of 0.1·step·scale + (0, 1) = 0.1·step·scale + 0.5, same each seed
    assert ev["arms"]["guidance"]["iqm"][-1] == pytest.approx(0.1 * 300 * 3.0 + 0.5)
    assert "reward_steps.png" in md and "eval_steps.png" in md


def test_sources_and_provenance(full):
    out, _, _, _, numbers, md = full
    src = numbers["sources"]
    assert src["root"] == str(out.resolve())
    assert src["trials"]["trials/guidance-s3"] == ["config.toml", "episodes.csv", "eval.csv",
                                                   "summary.json"]
    assert "baselines/reactive-s0/episodes.csv" in src["baselines"]
    assert src["missing"] == [] and src["unreadable"] == {}
    assert "- `trials/guidance-s3/`: config.toml, episodes.csv, eval.csv, summary.json" in md
    p = numbers["provenance"]
    assert p["libraries"]["rliable"] and p["libraries"]["numpy"] == np.__version__
    assert p["wall_s"] >= 0 and "## Provenance" in md
    assert set(numbers) >= {"mission", "statistics", "arms", "baselines", "comparisons",
                            "curves", "paper", "sources", "files", "provenance"}
    assert numbers["statistics"]["reps"] == REPS and numbers["statistics"]["reference_arm"] == \
        "epsilon"


def test_the_report_is_reproducible(full, tmp_path):
    from mission.compare_report import build_report
    out, mission, _, _, numbers, _ = full
    again = build_report(mission, out, reps=REPS).numbers
    assert again["arms"] == numbers["arms"] and again["curves"] == numbers["curves"]


def test_old_run_directories_still_report(tmp_path):
    """eval.csv without split (all validation), episodes.csv without global_step, a
    summary.json without test_return: no test return, but the rest reports."""
    from mission.compare_report import write_report
    for arm in ("epsilon", "guidance"):
        for s in (0, 1, 2):
            _trial(tmp_path, arm, s, old=True)
    mission = _mission(tmp_path, ("epsilon", "guidance"), (0, 1, 2), baselines=())
    table, files = write_report(mission, tmp_path, reps=REPS)
    numbers = json.loads((tmp_path / "summary.json").read_text())
    g = numbers["arms"]["guidance"]
    assert g["test_return"]["n"] == 0 and g["test_return"]["iqm"] is None
    assert g["trials"][0]["test_return_source"] is None
    assert g["final_val_return"]["scores"] == pytest.approx([0.1 * 300 * 3.0 + 0.5] * 3)
    assert g["last_block_reward"]["n"] == 3
    [t] = _sentences(numbers, kind="iqm_ci", measure="test_return", arm="guidance")
    assert "not compared" in t
    [lb] = _sentences(numbers, kind="iqm_ci", measure="last_block_reward", arm="guidance")
    assert "lies above ε-greedy's" in lb, lb
    # env steps from the running sum of steps: 10, 20, … 300 for every seed
    assert numbers["curves"]["reward_steps"]["env_steps"][0] == 10
    assert numbers["curves"]["eval_steps"]["env_steps"] == pytest.approx([100, 200, 300])
    for f in ("reward.png", "steps.png", "reward_steps.png", "eval_steps.png"):
        assert (tmp_path / f).exists(), f
    assert "| guidance | 0,1,2 | 30,30,30 | 300,301,302 | – |" in table
    assert "provenance" not in numbers  # compare_report alone: only compare.py adds it


def test_one_seed_gives_values_and_undefined_intervals(tmp_path):
    from mission.compare_report import write_report
    for arm in ("epsilon", "guidance"):
        _trial(tmp_path, arm, 0)
    _baseline(tmp_path, "reactive", 0, REACTIVE)
    mission = _mission(tmp_path, ("epsilon", "guidance"), (0,), baselines=("reactive",))
    write_report(mission, tmp_path, reps=REPS)
    numbers = json.loads((tmp_path / "summary.json").read_text())
    g = numbers["arms"]["guidance"]
    assert g["test_return"]["iqm"] == 20.0 and g["test_return"]["iqm_ci"] == [None, None]
    assert g["poi_vs_epsilon"]["test_return"] == {"method": "guidance", "reference": "epsilon",
                                                  "value": 1.0, "ci": [None, None]}
    [s] = _sentences(numbers, kind="iqm_ci", measure="test_return", arm="guidance")
    assert "no difference can be shown" in s
    [p] = _sentences(numbers, kind="poi", measure="test_return", arm="guidance")
    assert "CI undefined" in p and "not shown" in p
    assert g["vs_baselines"]["reactive"]["beats"] is None
    assert numbers["curves"]["reward_steps"]["arms"]["guidance"]["ci_low"][0] is None
    assert (tmp_path / "reward_steps.png").exists()


def test_missing_trials_are_listed_not_fatal(tmp_path):
    from mission.compare_report import write_report
    _trial(tmp_path, "epsilon", 0)
    _trial(tmp_path, "epsilon", 1)
    mission = _mission(tmp_path, ("epsilon", "guidance"), (0, 1), baselines=("reactive",))
    write_report(mission, tmp_path, reps=REPS)
    numbers = json.loads((tmp_path / "summary.json").read_text())
    assert numbers["sources"]["missing"] == ["trials/guidance-s0", "trials/guidance-s1"]
    assert numbers["arms"]["guidance"]["n_seeds"] == 0
    assert numbers["baselines"] == {}
    assert "missing (no episodes.csv and config.toml)" in (tmp_path / "summary.md").read_text()
