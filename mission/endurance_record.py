"""What ``kestrel endurance`` records, and how it judges a run.

- :class:`Recorder`: a thread that every ``sample_s`` wall seconds writes one row of
  ``endurance.csv`` (:data:`FIELDS`) — the agent's link health counters, setpoint jitter,
  frame drops, latency and age, RSS / CPU / threads / open files of the agent and the bridge
  process (``mission.proc_stats``), failsafe events — and ten times a second watches the
  link's telemetry for STATUSTEXTs and flight-mode changes (``events.csv``).
- :func:`memory_growth_mb_per_h`: least-squares slope of RSS over the run after a warm-up.
- :func:`judge`: the flags of a run (memory growth above the threshold, link failure).
- :func:`summarise`, :func:`print_summary`, :func:`plot`: ``summary.json``, the table, the PNG.
"""
from __future__ import annotations

import csv
import math
import threading
import time
from array import array
from pathlib import Path

from agent.learn import atomic
from agent.link.health import LINK_COUNTERS
from mission.episode_row import EPISODE_COLUMNS
from mission.proc_stats import CpuMeter

FIELDS = (
    "elapsed_s", "episodes", "steps", "statuses",
    "agent_rss_mb", "agent_cpu_pct", "agent_threads", "agent_fds",
    "bridge_rss_mb", "bridge_cpu_pct", "bridge_threads", "bridge_fds",
    "heartbeat_age_s", "link_lost", *LINK_COUNTERS, "loss_frac", "frame_drops_period",
    "frame_latency_p50_ms", "frame_latency_p95_ms", "frame_latency_max_ms",
    "frame_age_p50_ms", "frame_age_p95_ms", "stale_steps", "late_steps",
    "step_interval_p50_ms", "step_interval_p95_ms", "step_interval_p99_ms",
    "step_interval_max_ms",
    "stream_interval_p50_ms", "stream_interval_p95_ms", "stream_interval_max_ms",
    "stream_rate_hz",
    "statustexts", "warnings", "failsafes", "mode_changes", "flight_mode",
    "bridge_restarts", "reconnects",
)
"""Columns of endurance.csv: the link's counters under their own names
(``agent.link.health.LINK_COUNTERS``) among them. Counters are cumulative over the run (over
reconnects too);
``*_period`` columns, ``loss_frac`` (lost / expected packets), ``*_cpu_pct`` and the
step-interval, frame-latency and frame-age percentiles are over the sample period; the
``stream_*`` columns are the link's window of its last ``LinkConfig.jitter_window`` (2,000)
streamed setpoints (≈ 100 s at 20 Hz)."""

EPISODE_FIELDS = (*EPISODE_COLUMNS, "start_s")
"""episodes.csv: the columns ``kestrel fly`` shares (``mission.episode_row``), plus ``start_s``
(elapsed run seconds at the episode's start). An episode still flying when the run ends has
status ``running``."""

EVENT_FIELDS = ("elapsed_s", "episode", "kind", "detail")
"""events.csv: ``statustext`` (severity: text), ``mode`` (old -> new), ``heartbeat_lost``,
``bridge_restarted``, ``reconnect``, ``link_unrecoverable``."""

WARNING_SEVERITY = 4
"""MAV_SEVERITY_WARNING: STATUSTEXTs at this level or more severe count as ``warnings``."""

MIN_FIT_SPAN_S = 300.0
"""A memory growth is judged only when the samples after the warm-up span at least this many
seconds (a shorter fit is reported, not flagged: start-up allocation dominates it)."""


def percentile(values, q: float) -> float:
    """The ``q``-th percentile (0..100, linear interpolation) of ``values``; nan if empty."""
    v = sorted(values)
    if not v:
        return math.nan
    k = (len(v) - 1) * q / 100.0
    lo = math.floor(k)
    hi = min(lo + 1, len(v) - 1)
    return v[lo] + (v[hi] - v[lo]) * (k - lo)


def _ms(x: float) -> float | str:
    return "" if x is None or not math.isfinite(x) else round(1000.0 * x, 3)


class Recorder:
    """Samples the run into ``OUT/endurance.csv`` and ``OUT/events.csv`` from a thread.

    ``stepper``: the ``RealtimeStepper`` (its ``link`` is the current link; its period
    measurements are taken at each sample); ``bridge_pid``: a callable returning the bridge
    process's pid or None (``--connect``: no process of ours). The main thread reports
    episodes (:meth:`episode_done`), reconnects (:meth:`retire_link`) and events."""

    def __init__(self, out: Path, sample_s: float, stepper, agent_pid: int, bridge_pid,
                 t0: float | None = None) -> None:
        self.out = Path(out)
        self.sample_s = float(sample_s)
        self.stepper = stepper
        self.bridge_pid = bridge_pid
        self.t0 = time.monotonic() if t0 is None else t0
        self.agent = CpuMeter(agent_pid)
        self.bridge = CpuMeter(bridge_pid())
        self.last_sample: dict | None = None
        self.n_samples = 0
        self.episode = 0  #: the episode flying (for events)
        self.episodes = 0
        self.statuses: dict[str, int] = {}
        self.bridge_restarts = 0
        self.reconnects = 0
        self.events = {"statustexts": 0, "warnings": 0, "failsafes": 0, "mode_changes": 0}
        # whole-run distributions for the summary, 4 bytes a value (the recorder must not be
        # what grows: ≈ 0.2 MB per hour at 5 steps/s); the rows themselves are read back from
        # endurance.csv at the end (:meth:`rows`)
        self.step_intervals_s = array("f")
        self.frame_latency_s = array("f")
        self.frame_age_s = array("f")
        self._retired = dict.fromkeys(LINK_COUNTERS, 0)
        self._prev = dict.fromkeys(LINK_COUNTERS, 0)
        self._last_text_wall = time.monotonic()
        self._mode = None
        self._hb_losses_seen = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._csv = open(self.out / "endurance.csv", "w", newline="")
        self._w = csv.DictWriter(self._csv, fieldnames=FIELDS)
        self._w.writeheader()
        self._csv.flush()
        self._ev_f = open(self.out / "events.csv", "w", newline="")
        self._ev = csv.DictWriter(self._ev_f, fieldnames=EVENT_FIELDS)
        self._ev.writeheader()
        self._ev_f.flush()

    # ------------------------------------------------------------------ main thread
    def elapsed_s(self) -> float:
        return time.monotonic() - self.t0

    def episode_done(self, row: dict) -> None:
        with self._lock:
            self.episodes += row["status"] != "running"  # the one cut by the end: not counted
            self.statuses[row["status"]] = self.statuses.get(row["status"], 0) + 1

    def event(self, kind: str, detail: str = "") -> None:
        with self._lock:
            self._ev.writerow({"elapsed_s": round(self.elapsed_s(), 3), "episode": self.episode,
                               "kind": kind, "detail": detail})
            self._ev_f.flush()

    def replace_link(self, link) -> None:
        """The stepper flies ``link`` from now on (None: no link for a while, during a
        reconnect); the counters of the link it replaces stay in the run's totals."""
        with self._lock:
            old = self.stepper.link
            if old is not None:
                try:
                    h = old.health()
                except Exception:  # noqa: BLE001 - a link that cannot report: counts lost
                    h = None
                if h is not None:
                    for k, v in h.counters().items():
                        self._retired[k] += v
            self._hb_losses_seen = 0
            self.stepper.swap_link(link)
            self._mode = None

    def start(self) -> Recorder:
        self._thread = threading.Thread(target=self._loop, name="kestrel-endurance-recorder",
                                        daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread, take a last sample, close the files (idempotent)."""
        if self._csv.closed:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        self._watch()
        last = self.last_sample
        if last is None or self.elapsed_s() - float(last["elapsed_s"]) >= 1.0:
            self.sample()  # the final counts (unless a sample was just taken)
        with self._lock:
            self._csv.close()
            self._ev_f.close()

    # ------------------------------------------------------------------ thread
    def _loop(self) -> None:
        next_sample = self.t0 + self.sample_s
        while not self._stop.wait(0.1):
            self._watch()
            if time.monotonic() >= next_sample:
                self.sample()
                next_sample += self.sample_s
                if next_sample < time.monotonic():
                    next_sample = time.monotonic() + self.sample_s

    def _watch(self) -> None:
        """New STATUSTEXTs and flight-mode changes seen on the link → events."""
        try:
            snap = self.stepper.link.telemetry()
        except Exception:  # noqa: BLE001 - between links
            return
        for t in snap.statustexts:
            if t.received_wall_s <= self._last_text_wall:
                continue
            self._last_text_wall = t.received_wall_s
            sev = int(t.severity)
            with self._lock:
                self.events["statustexts"] += 1
                self.events["warnings"] += sev <= WARNING_SEVERITY
                self.events["failsafes"] += "failsafe" in t.text.lower()
            self.event("statustext", f"{getattr(t.severity, 'name', sev)}: {t.text}")
        mode = snap.flight_mode
        if mode.value == "unknown":  # no heartbeat yet (a new link)
            return
        if self._mode is not None and mode is not self._mode:
            with self._lock:
                self.events["mode_changes"] += 1
            self.event("mode", f"{self._mode.value} -> {mode.value}")
        self._mode = mode

    def sample(self) -> dict:
        """Write one row now (also from the main thread at the end)."""
        row = dict.fromkeys(FIELDS, "")
        row["elapsed_s"] = round(self.elapsed_s(), 3)
        s, pct = self.agent.sample()
        self._proc_columns(row, "agent", s, pct)
        self.bridge.retarget(self.bridge_pid())
        s, pct = self.bridge.sample()
        self._proc_columns(row, "bridge", s, pct)
        p = self.stepper.take_period()
        with self._lock:
            cur, h = dict.fromkeys(LINK_COUNTERS, 0), None
            try:
                h = self.stepper.link.health()
                cur = h.counters()
            except Exception:  # noqa: BLE001, S110 - no link (a reconnect): retired counts
                pass
            tot = {k: self._retired[k] + cur[k] for k in LINK_COUNTERS}
            d_recv = tot["packets_received"] - self._prev["packets_received"]
            d_lost = tot["packets_lost"] - self._prev["packets_lost"]
            row.update(tot)
            row["loss_frac"] = round(d_lost / (d_recv + d_lost), 6) if d_recv + d_lost else 0.0
            row["frame_drops_period"] = tot["frame_drops"] - self._prev["frame_drops"]
            self._prev = tot
            row["episodes"] = self.episodes
            row["statuses"] = " ".join(f"{k}={v}" for k, v in sorted(self.statuses.items()))
            row.update(self.events)
            row["bridge_restarts"] = self.bridge_restarts
            row["reconnects"] = self.reconnects
            self.step_intervals_s.extend(p["intervals_s"])
            self.frame_latency_s.extend(p["latency_s"])
            self.frame_age_s.extend(p["age_s"])
        if h is not None:
            row["heartbeat_age_s"] = round(h.heartbeat_age_s, 3) if math.isfinite(
                h.heartbeat_age_s) else ""
            row["link_lost"] = int(h.link_lost)
            j = h.setpoint_jitter
            row["stream_interval_p50_ms"] = _ms(j.median_interval_s)
            row["stream_interval_p95_ms"] = _ms(j.p95_interval_s)
            row["stream_interval_max_ms"] = _ms(j.max_interval_s)
            row["stream_rate_hz"] = (round(j.mean_rate_hz, 3) if math.isfinite(j.mean_rate_hz)
                                     else "")
            if h.heartbeat_losses > self._hb_losses_seen:
                self._hb_losses_seen = h.heartbeat_losses
                self.event("heartbeat_lost", f"heartbeat {h.heartbeat_age_s:.1f} s old")
            if self._mode is not None:
                row["flight_mode"] = self._mode.value
        iv, lat, age = p["intervals_s"], p["latency_s"], p["age_s"]
        row["steps"], row["late_steps"], row["stale_steps"] = (p["steps"], p["late_steps"],
                                                               p["stale_steps"])
        for q in (50, 95, 99):
            row[f"step_interval_p{q}_ms"] = _ms(percentile(iv, q))
        row["step_interval_max_ms"] = _ms(max(iv) if iv else math.nan)
        row["frame_latency_p50_ms"] = _ms(percentile(lat, 50))
        row["frame_latency_p95_ms"] = _ms(percentile(lat, 95))
        row["frame_latency_max_ms"] = _ms(max(lat) if lat else math.nan)
        row["frame_age_p50_ms"] = _ms(percentile(age, 50))
        row["frame_age_p95_ms"] = _ms(percentile(age, 95))
        with self._lock:
            if not self._csv.closed:
                self._w.writerow(row)
                self._csv.flush()
            self.last_sample = row
            self.n_samples += 1
        return row

    def rows(self) -> list[dict]:
        """endurance.csv's rows, read back (strings, as the file has them)."""
        with open(self.out / "endurance.csv", newline="") as f:
            return list(csv.DictReader(f))

    @staticmethod
    def _proc_columns(row: dict, who: str, s, pct) -> None:
        if s is None:
            return
        row[f"{who}_rss_mb"] = round(s.rss_mb, 3)
        row[f"{who}_threads"] = s.threads
        row[f"{who}_fds"] = s.open_fds
        if pct is not None:
            row[f"{who}_cpu_pct"] = round(pct, 2)


# ---------------------------------------------------------------------- judging a run
def _num(v) -> float | None:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def memory_growth_mb_per_h(samples: list[dict], column: str, warmup_s: float) -> dict:
    """Least-squares slope (MB per hour) of ``column`` (RSS, MB) against ``elapsed_s`` over
    the samples after ``warmup_s``. Returns {"mb_per_h", "span_s", "n", "judged"}: mb_per_h
    None with fewer than 3 samples; ``judged`` False when they span < MIN_FIT_SPAN_S."""
    pts = [(t, y) for r in samples
           if (t := _num(r.get("elapsed_s"))) is not None and t >= warmup_s
           and (y := _num(r.get(column))) is not None]
    n = len(pts)
    span = (pts[-1][0] - pts[0][0]) if n >= 2 else 0.0
    if n < 3 or span <= 0:
        return {"mb_per_h": None, "span_s": span, "n": n, "judged": False}
    mt = sum(t for t, _ in pts) / n
    my = sum(y for _, y in pts) / n
    sxx = sum((t - mt) ** 2 for t, _ in pts)
    sxy = sum((t - mt) * (y - my) for t, y in pts)
    slope_per_s = sxy / sxx if sxx > 0 else 0.0
    return {"mb_per_h": slope_per_s * 3600.0, "span_s": span, "n": n,
            "judged": span >= MIN_FIT_SPAN_S}


def judge(samples: list[dict], statuses: dict[str, int], threshold_mb_per_h: float,
          warmup_s: float, link_unrecoverable: str | None = None) -> tuple[dict, list[dict]]:
    """(memory growth per process, flags). A flag is {"kind", "detail"}:

    - ``memory_growth``: a process's RSS slope after the warm-up above ``threshold_mb_per_h``
      (only when the fit spans ≥ MIN_FIT_SPAN_S);
    - ``link_failure``: episodes that ended ``link_lost`` or ``bridge_restarted``, heartbeat
      losses counted by the link, or a link that could not be re-established."""
    growth = {who: memory_growth_mb_per_h(samples, f"{who}_rss_mb", warmup_s)
              for who in ("agent", "bridge")}
    flags = []
    for who, g in growth.items():
        if g["judged"] and g["mb_per_h"] is not None and g["mb_per_h"] > threshold_mb_per_h:
            flags.append({"kind": "memory_growth",
                          "detail": f"{who} RSS grows {g['mb_per_h']:.1f} MB/h (threshold "
                                    f"{threshold_mb_per_h:g} MB/h, fit over "
                                    f"{g['span_s'] / 60:.1f} min after {warmup_s:g} s warm-up)"})
    bad = {k: v for k, v in statuses.items() if k in ("link_lost", "bridge_restarted") and v}
    if bad:
        flags.append({"kind": "link_failure", "detail": "episodes " + ", ".join(
            f"{k}: {v}" for k, v in sorted(bad.items()))})
    hb = max((int(x) for r in samples if (x := _num(r.get("heartbeat_losses"))) is not None),
             default=0)
    if hb:
        flags.append({"kind": "link_failure", "detail": f"{hb} heartbeat loss(es)"})
    if link_unrecoverable:
        flags.append({"kind": "link_failure", "detail": link_unrecoverable})
    return growth, flags


def _stats(values: list[float], scale: float = 1.0, ndigits: int = 3) -> dict:
    return {f"p{q}": (round(percentile(values, q) * scale, ndigits) if values else None)
            for q in (50, 95, 99)} | {
        "max": round(max(values) * scale, ndigits) if values else None, "n": len(values)}


def _col(samples, name) -> list[float]:
    return [x for r in samples if (x := _num(r.get(name))) is not None]


def summarise(rec: Recorder, samples: list[dict], args, growth: dict, flags: list[dict],
              complete: bool, duration_s: float, exit_code: int) -> dict:
    """summary.json's content (``samples``: endurance.csv's rows)."""
    last = samples[-1] if samples else {}
    procs = {}
    for who in ("agent", "bridge"):
        rss = _col(samples, f"{who}_rss_mb")
        cpu = _col(samples, f"{who}_cpu_pct")
        procs[who] = {
            "rss_mb_first": rss[0] if rss else None, "rss_mb_last": rss[-1] if rss else None,
            "rss_mb_max": max(rss) if rss else None,
            "rss_growth_mb_per_h": (round(growth[who]["mb_per_h"], 3)
                                    if growth[who]["mb_per_h"] is not None else None),
            "rss_growth_judged": growth[who]["judged"],
            "cpu_pct_mean": round(sum(cpu) / len(cpu), 2) if cpu else None,
            "cpu_pct_p95": round(percentile(cpu, 95), 2) if cpu else None,
            "threads_last": _num(last.get(f"{who}_threads")),
            "fds_last": _num(last.get(f"{who}_fds"))}
    recv = _num(last.get("packets_received")) or 0
    lost = _num(last.get("packets_lost")) or 0
    link = {k: _num(last.get(k)) for k in LINK_COUNTERS}
    link["loss_frac"] = lost / (recv + lost) if recv + lost else 0.0
    link["stale_steps"] = _num(last.get("stale_steps"))
    link["late_steps"] = _num(last.get("late_steps"))
    stream_p95 = _col(samples, "stream_interval_p95_ms")
    stream_max = _col(samples, "stream_interval_max_ms")
    return {
        "policy": args.policy if not args.monitor_only else None,
        "monitor_only": bool(args.monitor_only), "world": args.world if not args.connect else None,
        "connect": args.connect, "seed": args.seed, "minutes": args.minutes,
        "sample_s": args.sample_s, "max_steps": args.max_steps,
        "duration_s": round(duration_s, 3), "samples": len(samples),
        "episodes": rec.episodes, "steps": _num(last.get("steps")),
        "statuses": dict(sorted(rec.statuses.items())),
        "processes": procs, "link": link,
        "step_interval_ms": _stats(rec.step_intervals_s, 1000.0),
        "setpoint_stream_interval_ms": {
            "p95_of_windows_max": max(stream_p95) if stream_p95 else None,
            "max": max(stream_max) if stream_max else None},
        "frame_latency_ms": _stats(rec.frame_latency_s, 1000.0),
        "frame_age_ms": _stats(rec.frame_age_s, 1000.0),
        "events": dict(rec.events), "bridge_restarts": rec.bridge_restarts,
        "reconnects": rec.reconnects,
        "memory_threshold_mb_per_h": args.max_rss_growth_mb_per_h,
        "warmup_s": args.warmup_s, "flags": flags, "complete": complete,
        "exit_code": exit_code,
    }


def print_summary(console, s: dict, out: Path) -> None:
    from rich.table import Table

    def f(v) -> str:
        if v is None:
            return "—"
        if isinstance(v, float):
            return str(int(v)) if v.is_integer() and abs(v) < 1e15 else f"{v:.3g}"
        return str(v)

    def judged(p) -> str:
        return "" if p["rss_growth_judged"] else " (not judged)"

    what = "monitor only" if s["monitor_only"] else s["policy"]
    t = Table(title=f"kestrel endurance — {what}, {s['duration_s'] / 60:.1f} min")
    t.add_column("metric")
    t.add_column("agent", justify="right")
    t.add_column("bridge", justify="right")
    a, b = s["processes"]["agent"], s["processes"]["bridge"]
    t.add_row("RSS first → last (MB)", f"{f(a['rss_mb_first'])} → {f(a['rss_mb_last'])}",
              f"{f(b['rss_mb_first'])} → {f(b['rss_mb_last'])}")
    t.add_row("RSS growth (MB/h)", f(a["rss_growth_mb_per_h"]) + judged(a),
              f(b["rss_growth_mb_per_h"]) + judged(b))
    t.add_row("CPU mean / p95 (% of a core)", f"{f(a['cpu_pct_mean'])} / {f(a['cpu_pct_p95'])}",
              f"{f(b['cpu_pct_mean'])} / {f(b['cpu_pct_p95'])}")
    console.print(t)
    t2 = Table(show_header=False)
    t2.add_column("metric")
    t2.add_column("value", justify="right")
    ln = s["link"]
    si, fl, fa = s["step_interval_ms"], s["frame_latency_ms"], s["frame_age_ms"]
    rows = [
        ("episodes", str(s["episodes"])),
        ("statuses", ", ".join(f"{k}: {v}" for k, v in s["statuses"].items()) or "—"),
        ("packets received / lost", (f"{f(ln['packets_received'])} / {f(ln['packets_lost'])} "
                                     f"({100 * ln['loss_frac']:.3g} %)")),
        ("bad CRC packets / unparsed bytes",
         f"{f(ln['packets_bad_crc'])} / {f(ln['unparsed_bytes'])}"),
        ("frames ok / dropped", f"{f(ln['frames_ok'])} / {f(ln['frame_drops'])}"),
        ("heartbeat losses", f(ln["heartbeat_losses"])),
        ("step interval p50/p95/p99/max (ms)",
         f"{f(si['p50'])} / {f(si['p95'])} / {f(si['p99'])} / {f(si['max'])}"),
        ("frame latency p50/p95/max (ms)", f"{f(fl['p50'])} / {f(fl['p95'])} / {f(fl['max'])}"),
        ("frame age p50/p95 (ms)", f"{f(fa['p50'])} / {f(fa['p95'])}"),
        ("late / stale steps", f"{f(ln['late_steps'])} / {f(ln['stale_steps'])}"),
        ("statustexts / warnings / failsafes / mode changes",
         " / ".join(str(s["events"][k]) for k in ("statustexts", "warnings", "failsafes",
                                                  "mode_changes"))),
        ("bridge restarts / reconnects", f"{s['bridge_restarts']} / {s['reconnects']}"),
    ]
    for k, v in rows:
        t2.add_row(k, v)
    console.print(t2)
    for fl_ in s["flags"]:
        console.print(f"[bold red]FLAG {fl_['kind']}: {fl_['detail']}[/]", soft_wrap=True)
    if not s["flags"]:
        console.print("[green]no flags: memory growth within "
                      f"{s['memory_threshold_mb_per_h']:g} MB/h, no link failure[/]")
    console.print(f"results in {out}")


def plot(samples: list[dict], path: Path, title: str = "") -> Path | None:
    """endurance.png: RSS growth and CPU of both processes, link loss and frame drops,
    setpoint jitter, frame latency and age, over time."""
    if not samples:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [(_num(r["elapsed_s"]) or 0.0) / 60.0 for r in samples]

    def series(name):
        return [_num(r.get(name)) if _num(r.get(name)) is not None else math.nan
                for r in samples]

    fig, ax = plt.subplots(5, 1, figsize=(9, 12), sharex=True)
    for who in ("agent", "bridge"):
        rss = series(f"{who}_rss_mb")
        first = next((x for x in rss if x == x), None)
        if first is not None:  # growth is what matters: RSS relative to the first sample
            ax[0].plot(t, [x - first for x in rss], label=f"{who} (first {first:.0f} MB)")
        ax[1].plot(t, series(f"{who}_cpu_pct"), label=who)
    ax[0].set_ylabel("RSS − first (MB)")
    ax[1].set_ylabel("CPU (% of a core)")
    ax[2].plot(t, [100 * x for x in series("loss_frac")], label="packet loss (%)")
    ax[2].set_ylabel("loss (%)")
    a2 = ax[2].twinx()
    a2.plot(t, series("frame_drops_period"), color="tab:red", ls="--", label="frame drops")
    a2.set_ylabel("frame drops / sample")
    for q in ("p50", "p95", "max"):
        ax[3].plot(t, series(f"step_interval_{q}_ms"), label=f"agent step {q}")
    ax[3].plot(t, series("stream_interval_p95_ms"), label="link stream p95", ls=":")
    ax[3].set_ylabel("setpoint interval (ms)")
    for q, c in (("p50", "tab:blue"), ("p95", "tab:orange")):
        ax[4].plot(t, series(f"frame_latency_{q}_ms"), color=c, label=f"latency {q}")
        ax[4].plot(t, series(f"frame_age_{q}_ms"), color=c, ls="--", label=f"age at use {q}")
    ax[4].set_ylabel("frame (ms)")
    ax[4].set_xlabel("elapsed (min)")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(loc="upper left", fontsize=8)
    a2.legend(loc="upper right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    atomic.save_figure(fig, path, dpi=90)
    plt.close(fig)
    return path
