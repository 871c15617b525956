"""Smoke test of bench/train.py: a tiny CartPole budget (no bridge), ours and SB3's DQN."""
from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")

BENCH = Path(__file__).resolve().parents[2] / "bench" / "train.py"


def _load_bench():
    spec = importlib.util.spec_from_file_location("bench_train", BENCH)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.timeout(120)
def test_cartpole_rows(capsys):
    bench = _load_bench()
    rc = bench.main(["--env", "cartpole", "--steps", "120", "--learning-starts", "40",
                     "--in-process", "--skip-rss", "--markdown"])
    out = capsys.readouterr().out
    assert rc == 0
    rows = {m.group(1): m.group(2) for m in
            re.finditer(r"^\| (cartpole/[^|]+?) \| ([^|]*) \|", out, re.MULTILINE)}
    assert set(rows) == {"cartpole/epsilon", "cartpole/SB3 DQN"}, out
    for name, sps in rows.items():
        assert float(sps) > 0, (name, out)
    # the ratio column of our row is filled, as are the update stages of both
    ours = next(line for line in out.splitlines() if line.startswith("| cartpole/epsilon |"))
    cells = [c.strip() for c in ours.strip("|").split("|")]
    assert float(cells[3]) > 0  # × SB3
    assert "Kestrel" not in out and "kestrel/" not in out


def _row(sps: float, **stages) -> dict:
    cols = dict.fromkeys(_load_bench().STAGE_COLS)
    cols.update(stages)
    return {"n": 1, "sps": sps, "sps_learn": sps, "sps_all": [sps], "peak_rss_mb": 100.0,
            "stages": cols, "last": {}}


def test_env_alone_row_is_the_ceiling_column():
    """Each learning row's "× env alone" is its SPS over the env-alone row's, measured in the
    same run; × SB3 is left empty on the SB3 and env-alone rows; the goal line says when the
    env alone is already below the SPS goal."""
    bench = _load_bench()
    summary = {"kestrel:guidance": _row(20.0, env=10.0), "kestrel:sb3": _row(16.0, env=10.0),
               "kestrel:env": _row(40.0, env=20.0, detector=5.0)}
    head, rows = bench.throughput_rows(summary)
    by = {r[0]: dict(zip(head, r)) for r in rows}
    assert by["kestrel/guidance"]["× SB3"] == "1.25"
    assert by["kestrel/guidance"]["× env alone"] == "0.50"
    assert by["kestrel/SB3 DQN"]["× env alone"] == "0.40"
    assert by["kestrel/SB3 DQN"]["× SB3"] == ""
    alone = by["kestrel/env alone, no learner"]
    assert (alone["× SB3"], alone["× env alone"], alone["SPS"]) == ("", "", "40.0")
    summary["kestrel:guidance"]["last"] = {"q_params": 1, "updates": 1, "episodes": 1,
                                           "overlap": True}
    summary["kestrel:guidance"]["trainer_sps"] = 20.0
    summary["kestrel:guidance"]["checkpoint_s"] = 0.1
    summary["kestrel:sb3"]["last"] = {"policy": "CnnPolicy", "q_params": 1, "updates": 1,
                                      "learn_wall_s": 1.0, "learn_sps": 16.0, "resets": 1,
                                      "torch_threads": 1}
    summary["kestrel:env"]["last"] = {"resets": 3}
    goal = bench.notes(summary)[-1]
    assert "env alone (no learner) runs 40.0 SPS — below 50" in goal, goal
    summary["kestrel:env"]["sps"] = 80.0
    assert "below" not in bench.notes(summary)[-1]


def test_other_column_leaves_out_a_domain_update_that_ran_on_the_acting_thread():
    """With overlap, the domain update on the learner thread is not part of the acting step;
    on the acting thread (d3qn.explorer_learns_on = acting) it is, and "other" is what is left."""
    bench = _load_bench()
    timers = {"act": 1.0, "env": 2.0, "replay_add": 0.1, "replay_sample": 0.2,
              "learner_wait": 0.3, "sync": 0.05, "update": 4.0, "domain": 0.8}
    base = {"row": "kestrel/guidance", "steps": 1000, "timers_s": timers, "detect_s": 0.5,
            "bgmm_fit_s": 0.25, "n_fits": 10, "overlap": True, "wall_s": 5.0}
    inline = 1.0 + 2.0 + 0.3 + 0.35  # act, env, replay, wait+sync (s over 1000 steps)
    learner = bench._stage_ms(dict(base, explorer_on="learner"))
    acting = bench._stage_ms(dict(base, explorer_on="acting"))
    assert learner["other"] == pytest.approx(5.0 - inline)
    assert acting["other"] == pytest.approx(5.0 - inline - 0.8)
    assert learner["domain"] == acting["domain"] == pytest.approx(0.8)


@pytest.mark.timeout(180)
def test_variant_rows_and_thread_busy_columns(capsys):
    """--variant adds the same exploration with other settings as its own row of the same
    run; every row of ours and SB3's has the threads' busy ms per env step."""
    bench = _load_bench()
    rc = bench.main(["--env", "cartpole", "--steps", "120", "--learning-starts", "40",
                     "--in-process", "--skip-rss", "--markdown",
                     "--variant", "helper:d3qn.helper_thread=true"])
    out = capsys.readouterr().out
    assert rc == 0
    head = next(line for line in out.splitlines() if line.startswith("| row |"))
    cols = [c.strip() for c in head.strip("|").split("|")]
    rows = {}
    for line in out.splitlines():
        if line.startswith("| cartpole/"):
            cells = [c.strip() for c in line.strip("|").split("|")]
            rows[cells[0]] = dict(zip(cols, cells))
    assert set(rows) == {"cartpole/epsilon", "cartpole/epsilon [helper]", "cartpole/SB3 DQN"}
    for name, r in rows.items():
        assert float(r["learner busy"]) > 0 and float(r["acting busy"]) > 0, (name, r)
        assert float(r["CPU ms/step"]) > 0, (name, r)  # read from /proc around the window
    assert float(rows["cartpole/epsilon [helper]"]["helper busy"]) >= 0  # the helper ran
    assert rows["cartpole/epsilon"]["helper busy"] == ""  # the default has no helper


def test_busy_columns_come_from_the_threads_timers():
    bench = _load_bench()
    timers = {"act": 1.0, "env": 2.0, "learner_wait": 0.5, "update": 3.0, "helper_busy": 0.4}
    r = {"row": "epsilon", "steps": 1000, "timers_s": timers, "detect_s": 0.0, "bgmm_fit_s": 0.0,
         "overlap": True, "wall_s": 4.0, "learner_busy_s": 2.8, "helper": True}
    cols = bench._stage_ms(r)
    assert cols["learner busy"] == pytest.approx(2.8)
    assert cols["helper busy"] == pytest.approx(0.4)
    assert cols["acting busy"] == pytest.approx(3.5)  # wall less the waits for the learner
    assert bench._stage_ms(dict(r, helper=False))["helper busy"] is None
    # the final join after the last step is outside the timed window: only the waits inside
    # it count (a short run's last wait once made acting busy negative, -0.08 ms per step)
    tail = dict(r, timers_s=dict(timers, learner_wait=4.2), learner_wait_in_window_s=0.5)
    assert bench._stage_ms(tail)["acting busy"] == pytest.approx(3.5)


@pytest.mark.timeout(180)
def test_guidance_row_times_its_mixture_fits(capsys):
    """The bench's hooks on the trainer's explorer attach (a renamed build step once left
    the mixture-fit column at 0.00 while the fits ran inside "act")."""
    bench = _load_bench()
    rc = bench.main(["--env", "kestrel", "--explore", "guidance", "--steps", "200",
                     "--learning-starts", "40", "--in-process", "--skip-rss", "--markdown",
                     "--no-sb3", "--no-env-alone", "--set", "explore.familiarity.min_points=32",
                     "--set", "explore.familiarity.window=128"])
    out = capsys.readouterr().out
    assert rc == 0
    head = next(line for line in out.splitlines() if line.startswith("| row |"))
    cols = [c.strip() for c in head.strip("|").split("|")]
    row = next(line for line in out.splitlines() if line.startswith("| kestrel/guidance |"))
    r = dict(zip(cols, [c.strip() for c in row.strip("|").split("|")]))
    assert float(r["BGMM fit"]) > 0, r


def test_cpu_budget_says_whether_overlap_could_reach_a_goal():
    """The CPU ceiling is CPUs × 1000 / CPU ms per step; a goal above it is reported as
    needing less work per step, one within it as reachable by overlap."""
    bench = _load_bench()
    assert bench.cpu_ceiling_sps(25.0, 2) == pytest.approx(80.0)
    summary = {"kestrel:epsilon": dict(_row(50.0, **{"learner busy": 18.0,
                                                     "acting busy": 15.0}), cpu_ms=36.0),
               "kestrel:guidance": dict(_row(35.0), cpu_ms=40.0),
               "kestrel:sb3": dict(_row(30.0), cpu_ms=50.0),
               "kestrel:env": dict(_row(90.0), cpu_ms=15.0)}
    lines = bench.budget_lines(summary, cpus=2)
    assert len(lines) == 3, lines
    eps, g_sb3, g_alone = lines
    # ε ≥ 2× SB3 needs 60 SPS; 36 ms per step allows 55.6 on 2 CPUs: above the ceiling
    assert "needs 60.0 SPS" in eps and "at most 55.6 SPS" in eps and "≤ 33.3 CPU ms" in eps
    # the learner thread alone (18 ms per step) allows 55.6 SPS: below the 60 needed
    assert "busiest thread (learner, 18.0 ms per step) alone allows at most 55.6 SPS" in eps
    assert "unless work moves off that thread" in eps
    assert "busiest thread" not in g_sb3  # no thread columns in that row
    # guidance ≥ 1.5× SB3 needs 45 SPS; 40 ms allows 50: within
    assert "needs 45.0 SPS" in g_sb3 and "within it" in g_sb3
    # guidance ≥ 0.6× the env alone needs 54 SPS: above 50
    assert "needs 54.0 SPS" in g_alone and "less work" in g_alone
    head, rows = bench.throughput_rows(summary, cpus=2)
    by = {r[0]: dict(zip(head, r)) for r in rows}
    assert by["kestrel/epsilon"]["CPU ms/step"] == "36.00"
    assert by["kestrel/epsilon"]["SPS ceiling (2 CPUs)"] == "55.6"
