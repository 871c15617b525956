"""``kestrel endurance``: a short real-time run through the CLI, its files, its flags, clean
stops on SIGINT / SIGTERM with no bridge left behind, and one-line errors."""
from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mission import child
from mission.endurance_record import (
    EPISODE_FIELDS,
    EVENT_FIELDS,
    FIELDS,
    MIN_FIT_SPAN_S,
    judge,
    memory_growth_mb_per_h,
    percentile,
)
from mission.proc_stats import CpuMeter, read_proc
from mission.realtime_steps import FrameClock

ROOT = Path(__file__).resolve().parents[2]
STATUSES = {"collision", "time_limit", "link_lost", "out_of_bounds", "mode_lost",
            "bridge_restarted", "running"}


def _endurance(*args: str, timeout: float = 120.0):
    return subprocess.run([sys.executable, "-m", "mission.cli", "endurance", "--quiet", *args],
                          check=False, cwd=ROOT, capture_output=True, text=True,
                          timeout=timeout,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.timeout(150)
def test_a_short_endurance_run_records_sane_figures(tmp_path):
    out = tmp_path / "e"
    # without the detector: its loading (≈ 10 s on a busy 2-core machine) is kestrel fly's to
    # test; the 30-minute run in the README flew with it
    p = _endurance("--minutes", "0.3", "--sample-s", "3", "--max-steps", "25", "--no-detector",
                   "--out", str(out))
    assert p.returncode == 0, p.stdout + p.stderr
    with open(out / "endurance.csv", newline="") as f:
        assert tuple(next(csv.reader(f))) == FIELDS
    rows = _rows(out / "endurance.csv")
    assert len(rows) >= 5, rows  # 18 s at one row per 3 s
    for r in rows:
        assert float(r["agent_rss_mb"]) > 50 and float(r["bridge_rss_mb"]) > 50
        assert int(r["agent_threads"]) >= 1 and int(r["bridge_fds"]) >= 1
    cpu = [float(r["agent_cpu_pct"]) for r in rows if r["agent_cpu_pct"]]
    assert cpu and all(0 <= c <= 250 for c in cpu)
    last = rows[-1]
    assert int(last["episodes"]) >= 1
    assert int(last["packets_received"]) > 200 and int(last["frames_ok"]) > 10  # they flowed
    assert int(last["heartbeats_received"]) >= 5 and int(last["heartbeat_losses"]) == 0
    # paced, never faster than the vehicle's step (KS_STEP_S = 0.2 s) and its 20 Hz setpoint
    # stream: lower bounds only — how close to them a loaded machine keeps is the endurance
    # run's own report (README), not a test's verdict (≈ 90 steps in 18 s on a quiet machine)
    assert int(last["steps"]) >= 5
    assert float(rows[1]["step_interval_p50_ms"]) >= 150
    assert float(rows[1]["stream_interval_p50_ms"]) >= 40
    assert float(rows[1]["frame_latency_p50_ms"]) >= 0
    assert last["flight_mode"] == "offboard"
    eps = _rows(out / "episodes.csv")
    assert tuple(eps[0]) == EPISODE_FIELDS
    assert len(eps) >= 2 and {e["status"] for e in eps} <= STATUSES
    assert all(int(e["steps"]) <= 25 for e in eps)
    assert sum(e["status"] != "running" for e in eps) == int(last["episodes"])
    with open(out / "events.csv", newline="") as f:
        assert tuple(next(csv.reader(f))) == EVENT_FIELDS
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is True and s["exit_code"] == 0 and s["flags"] == []
    assert s["episodes"] == int(last["episodes"]) and set(s["statuses"]) <= STATUSES
    assert s["processes"]["agent"]["rss_growth_judged"] is False  # far too short to judge
    assert s["step_interval_ms"]["p50"] is not None and s["link"]["loss_frac"] < 0.01
    assert (out / "endurance.png").stat().st_size > 10_000
    assert "kestrel endurance" in p.stdout and "no flags" in p.stdout


def _bridge_child(pid: int) -> int | None:
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid and b"sim_bridge" in cmd:
            return int(entry)
    return None


@pytest.mark.skipif(not child.supported(), reason="PR_SET_PDEATHSIG is Linux only")
@pytest.mark.slow  # ~25 s each; the short run above covers the CLI path
@pytest.mark.timeout(120)
@pytest.mark.parametrize("signum,code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_a_signal_stops_the_run_cleanly_with_its_files(tmp_path, signum, code):
    out = tmp_path / "e"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mission.cli", "endurance", "--quiet", "--no-detector",
         "--minutes", "10", "--sample-s", "1", "--out", str(out)],
        cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None:
            if (out / "endurance.csv").exists() and len(_rows(out / "endurance.csv")) >= 2:
                break
            time.sleep(0.2)
        assert proc.poll() is None, proc.communicate()[0]
        bridge = _bridge_child(proc.pid)
        assert bridge is not None
        proc.send_signal(signum)
        output = proc.communicate(timeout=30)[0]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == code, output
    assert read_proc(bridge) is None  # the bridge is gone
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and s["exit_code"] == code
    assert len(_rows(out / "endurance.csv")) >= 2
    assert (out / "endurance.png").exists()
    assert "Traceback" not in output


@pytest.mark.parametrize("argv,words", [
    (["--minutes", "0"], "--minutes must be a number > 0"),
    (["--minutes", "nan"], "--minutes must be a number > 0"),
    (["--sample-s", "0.1"], "--sample-s must be >= 0.5"),
    (["--max-rss-growth-mb-per-h", "-5"], "--max-rss-growth-mb-per-h must be a number > 0"),
    (["--warmup-s", "-1"], "--warmup-s must be a number >= 0"),
    (["--max-steps", "0"], "--max-steps must be >= 1"),
    (["--connect", "bogus"], "not a connection URL"),
    (["--connect", "udpout:127.0.0.1:0"], "port 0: udpout needs the peer's port (1..65535)"),
    (["--policy", "no/such/run"], "not 'random', 'reactive'"),
])
def test_bad_arguments_are_one_line_errors(tmp_path, capsys, argv, words):
    from mission import endurance
    assert endurance.main(["--quiet", "--out", str(tmp_path / "o"), *argv]) == 2
    text = " ".join(capsys.readouterr().err.split())
    assert words in text and "kestrel endurance:" in text and "Traceback" not in text
    assert not (tmp_path / "o" / "bridge.log").exists()  # refused before a bridge started


def test_bad_arguments_through_the_cli_exit_2():
    p = _endurance("--minutes", "-1", timeout=60)
    assert p.returncode == 2 and "--minutes must be a number > 0" in p.stderr
    p = _endurance("--minutes", "soon", timeout=60)  # argparse's own error
    assert p.returncode == 2 and "invalid float value" in p.stderr


@pytest.mark.timeout(90)
def test_a_lockstep_bridge_is_refused(tmp_path, capsys):
    from mission import endurance
    from mission.runner import BridgeRunner
    with BridgeRunner("empty", log_path=tmp_path / "bridge.log") as br:  # lockstep
        code = endurance.main(["--quiet", "--no-detector", "--connect", br.url, "--minutes",
                               "0.2", "--out", str(tmp_path / "o")])
    assert code == 2
    assert "lockstep bridge?" in " ".join(capsys.readouterr().err.split())


# ---------------------------------------------------------------------- flags (unit)
def _samples(minutes: float, rss, sample_s: float = 10.0, bridge=lambda t: 200.0):
    n = int(minutes * 60 / sample_s) + 1
    return [{"elapsed_s": i * sample_s, "agent_rss_mb": rss(i * sample_s),
             "bridge_rss_mb": bridge(i * sample_s), "heartbeat_losses": 0} for i in range(n)]


def test_memory_growth_above_the_threshold_is_flagged():
    leak = _samples(30, lambda t: 400.0 + 30.0 * t / 3600.0)  # 30 MB/h
    growth, flags = judge(leak, {"time_limit": 10}, 20.0, 120.0)
    assert growth["agent"]["mb_per_h"] == pytest.approx(30.0, rel=1e-6)
    assert growth["agent"]["judged"] and growth["bridge"]["mb_per_h"] == pytest.approx(0.0)
    assert [f["kind"] for f in flags] == ["memory_growth"] and "agent" in flags[0]["detail"]
    assert judge(leak, {}, 40.0, 120.0)[1] == []  # under a higher threshold


def test_noise_and_warm_up_growth_are_not_flagged():
    import random
    rnd = random.Random(1)
    noisy = _samples(30, lambda t: 400.0 + rnd.uniform(-3, 3))
    assert judge(noisy, {}, 20.0, 120.0)[1] == []
    # 100 MB of start-up allocation in the first two minutes, flat after
    warm = _samples(30, lambda t: 300.0 + min(t, 120.0) / 120.0 * 100.0)
    growth, flags = judge(warm, {}, 20.0, 120.0)
    assert flags == [] and abs(growth["agent"]["mb_per_h"]) < 1e-6
    assert judge(warm, {}, 20.0, 0.0)[1][0]["kind"] == "memory_growth"  # without a warm-up


def test_a_short_fit_is_reported_not_judged():
    short = _samples(MIN_FIT_SPAN_S / 60.0 * 0.5, lambda t: 400.0 + 1000.0 * t / 3600.0)
    g = memory_growth_mb_per_h(short, "agent_rss_mb", 0.0)
    assert g["mb_per_h"] == pytest.approx(1000.0) and g["judged"] is False
    assert judge(short, {}, 20.0, 0.0)[1] == []
    assert memory_growth_mb_per_h(short[:2], "agent_rss_mb", 0.0)["mb_per_h"] is None
    assert memory_growth_mb_per_h([{"elapsed_s": 1, "agent_rss_mb": ""}] * 5, "agent_rss_mb",
                                  0.0)["mb_per_h"] is None


def test_link_failures_are_flagged():
    ok = _samples(30, lambda t: 400.0)
    assert judge(ok, {"collision": 3, "time_limit": 4, "running": 1}, 20.0, 60.0)[1] == []
    flags = judge(ok, {"link_lost": 2, "bridge_restarted": 1}, 20.0, 60.0)[1]
    assert flags[0]["kind"] == "link_failure" and "link_lost: 2" in flags[0]["detail"]
    hb = [dict(r, heartbeat_losses=1 if r["elapsed_s"] > 600 else 0) for r in ok]
    assert judge(hb, {}, 20.0, 60.0)[1] == [{"kind": "link_failure",
                                             "detail": "1 heartbeat loss(es)"}]
    assert judge(ok, {}, 20.0, 60.0, "gone")[1][0]["detail"] == "gone"


def test_percentile_and_proc_stats():
    assert percentile([3, 1, 2], 50) == 2 and percentile([0, 10], 95) == pytest.approx(9.5)
    assert math.isnan(percentile([], 50))
    s = read_proc(os.getpid())
    assert s is not None and s.rss_mb > 10 and s.threads >= 1 and s.open_fds >= 3
    assert read_proc(2 ** 22 + 12345) is None
    assert CpuMeter(None).sample() == (None, None)


def _bracketed_cpu_pct(work) -> tuple[float, float, float]:
    """A CpuMeter's CPU % of this process over ``work()``, and the least and the most it may
    be: this process's own CPU time (``time.process_time``: all threads, as /proc's utime +
    stime) and wall time read just before and after each of the meter's two readings, with
    three clock ticks of slack for /proc's rounding and the kernel's accounting lag. The bounds
    hold however busy the machine is (a preempted process gets less CPU, and the meter must
    say so); what they check is the meter's source and arithmetic."""
    w0, c0 = time.monotonic(), time.process_time()
    meter = CpuMeter(os.getpid())  # its first reading
    c1, w1 = time.process_time(), time.monotonic()
    work()
    w2, c2 = time.monotonic(), time.process_time()
    _, pct = meter.sample()
    c3, w3 = time.process_time(), time.monotonic()
    slack = 3.0 / os.sysconf("SC_CLK_TCK")
    low = 100.0 * max(0.0, c2 - c1 - slack) / (w3 - w0)
    high = 100.0 * (c3 - c0 + slack) / (w2 - w1)
    assert pct is not None  # readings >= 0.5 s apart
    return pct, low, high


def test_the_cpu_meter_reports_the_share_the_process_got():
    def busy():  # until this process has had 0.6 s of CPU, however long that takes
        c = time.process_time()
        while time.process_time() - c < 0.6:
            pass

    pct, low, high = _bracketed_cpu_pct(busy)
    assert low <= pct <= high, (low, pct, high)
    pct, low, high = _bracketed_cpu_pct(lambda: time.sleep(0.6))  # idle: near 0 %
    assert low <= pct <= high, (low, pct, high)


def test_frame_clock_takes_the_fastest_telemetry_as_reference():
    from types import SimpleNamespace as NS
    c = FrameClock(window=3)
    for arrival, ms in ((10.010, 5000), (10.051, 5050), (10.150, 5100)):
        c.observe(NS(local=NS(time_boot_ms=ms), received_wall_s=arrival))
    assert c.offset_s == pytest.approx(10.001 - 5.0)
    assert c.vehicle_time_s(11.0) == pytest.approx(5.999)


class _FakeClock:
    """A wall clock the test owns: ``sleep`` advances it by exactly what was asked."""

    def __init__(self, t0: float = 1000.0) -> None:
        self.t = t0

    def __call__(self) -> float:
        return self.t

    def sleep(self, dt: float) -> None:
        self.t += max(0.0, dt)


class _FakeLink:
    """Just enough of a real-time link for the stepper: frames every other call."""

    def __init__(self, refuse_reset: bool = False, clock=time.monotonic) -> None:
        from types import SimpleNamespace as NS
        self.clock = clock
        self.NS = NS
        self.refuse_reset = refuse_reset
        self.sent = []
        self.calls = 0
        self.collision = None

    def start_setpoint_stream(self, sp) -> None:
        self.sent.append(sp)

    def sim_reset(self, seed=None, start_state=None, episode=None):
        from agent.link import SimResetUnsupported
        if self.refuse_reset:
            raise SimResetUnsupported()
        return self.NS(frames=())

    def health(self):
        return self.NS(link_lost=False)

    def telemetry(self):
        now = self.clock()
        return self.NS(local=self.NS(time_boot_ms=int(now * 1000) - 1000),
                       attitude=self.NS(time_boot_ms=0), received_wall_s=now,
                       last_collision=self.collision, statustexts=())

    def latest_frame(self, stream):
        from agent.link import Stream
        self.calls += 1
        k = self.calls // 4  # a new pair of frames every other step
        now = self.clock()
        return self.NS(stream=stream, index=k, capture_time_s=now - 1.0 - 0.01,
                       received_wall_s=now - 0.005) if stream is Stream.DEPTH else None

    def get_param(self, name):
        return 0.2


class _SteppingLink(_FakeLink):
    """A link that steps in real time itself (as ``MavlinkLink`` with ``step_s``): it
    waits one ``step_s`` on the test's clock and returns the newest depth frame."""

    def step(self, setpoint=None, timeout_s=None):
        from agent.link import StepResult, Stream
        self.sent.append(setpoint)
        self.clock.sleep(0.02)
        snap = self.telemetry()
        f = self.latest_frame(Stream.DEPTH)
        frames = () if f.index == self.last_index else (f,)
        self.last_index = f.index
        return StepResult(snap, frames, (), (), 1.0, 0.02)

    last_index = -1


def test_the_stepper_measures_a_link_that_steps_in_real_time_itself():
    from agent.link import SimResetUnsupported, VelocitySetpoint
    from mission.realtime_steps import RealtimeStepper, RunDeadline

    clock = _FakeClock()
    link = _SteppingLink(clock=clock)
    st = RealtimeStepper(link, step_s=0.02, now=clock)
    st.sim_reset(seed=1)
    assert link.sent[-1] == VelocitySetpoint()  # zero streamed across the reset
    for _ in range(3):
        st.step(VelocitySetpoint.body(0.5, 0.0, 0.0))
    clock.sleep(0.05)  # the agent late for this one: 0.07 s after the last, > 1.5 step_s
    st.step()
    clock.sleep(0.009)  # 0.029 s after the last: under 1.5 step_s (0.03), not late
    st.step()
    assert st.get_param("KS_STEP_S") == 0.2  # the link's
    p = st.take_period()
    assert link.sent[1].vx_m_s == 0.5 and link.sent[-1] == VelocitySetpoint()  # None → zero
    assert p["steps"] == 5
    assert p["intervals_s"] == pytest.approx([0.02, 0.02, 0.07, 0.029], abs=1e-9)
    assert p["late_steps"] == 1
    assert p["stale_steps"] == 3  # new depth frames at steps 1 and 4 only (the fake link)
    assert p["latency_s"] == pytest.approx([0.005] * len(p["latency_s"]), abs=1e-6)
    st.deadline_s = clock()
    with pytest.raises(RunDeadline):
        st.step()
    refusing = RealtimeStepper(_FakeLink(refuse_reset=True), step_s=0.05)
    with pytest.raises(SimResetUnsupported):
        refusing.sim_reset()
    assert refusing.reset_unsupported


def test_the_endurance_mission_sets_the_flags_not_given():
    import argparse

    from mission import endurance
    p = argparse.ArgumentParser()
    endurance.add_arguments(p)
    a = p.parse_args(["--mission", "endurance", "--seed", "3", "--minutes", "5"])
    endurance.apply_mission(a)
    assert (a.minutes, a.policy, a.world, a.seed) == (5.0, "reactive", "simple", 3)


@pytest.mark.parametrize("table,words", [
    ("minutes = 0.2\nspeed = 4", "endurance.speed: unknown key"),
    ("minutes = 'long'", "endurance.minutes = 'long': must be a number"),
    ("monitor_only = 1", "endurance.monitor_only = 1: must be true or false"),
    ("minutes = -2", "--minutes must be a number > 0"),
])
def test_a_bad_endurance_mission_is_refused_naming_the_key(tmp_path, capsys, table, words):
    from mission import endurance
    f = tmp_path / "m.toml"
    f.write_text(f'[mission]\nname = "m"\n\n[endurance]\n{table}\n')
    assert endurance.main(["--quiet", "--mission", str(f), "--out", str(tmp_path / "o")]) == 2
    text = " ".join(capsys.readouterr().err.split())
    assert words in text and "Traceback" not in text
