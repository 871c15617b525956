"""``kestrel train``: train D3QN with ε-greedy, convergence or guidance exploration.

Without ``--connect`` (and without ``--env-id``) it starts and supervises its own lockstep
bridge on a free loopback port, as ``kestrel fly`` does: a crashed bridge is restarted and the
episode marked ``bridge_restarted``. ``--env-id ID`` trains on any registered gymnasium env
with a Discrete action space instead. SIGINT/SIGTERM stop cleanly with a checkpoint;
``--resume`` goes on from the newest readable checkpoint of ``--run-dir``.

Exit codes: 0 done (or a finished run resumed: nothing to do), 2 bad config/flag/run
directory (including one locked by another process, or a resume that cannot continue
exactly), 3 diverged (NaN/Inf; last good checkpoint kept), 4 file-system fault (disk full,
read-only run directory: nothing already written is lost; free space and ``--resume``),
5 the budget ended without a single gradient update, 130 stopped on request (or aborted by
a second Ctrl-C).
"""
from __future__ import annotations

import argparse
import json
import logging
import signal
import statistics
import sys
import tomllib
from datetime import datetime
from pathlib import Path

from rich.console import Console
from rich.table import Table

from mission import cli_output as say

log = logging.getLogger("kestrel.train")

DEFAULT_MISSION = "quickstart"
"""What ``kestrel train`` with no --config (alias --mission) trains
(mission/missions/quickstart.toml)."""

EXIT_CODES = {"completed": 0, "stopped": 130, "diverged": 3, "no_updates": 5}


class TrainCliError(RuntimeError):
    """A user-facing error: printed without a traceback, exit code 2."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", "--mission", dest="config", metavar="FILE|NAME",
                   help="what to train: a TOML config (a run's config.toml works) or a mission "
                        "(a shipped name, e.g. paper-simple, or a mission file: its [train] "
                        f"setup with its first seed); --mission is the same flag (default: "
                        f"the {DEFAULT_MISSION} mission)")
    p.add_argument("--world", help="empty | simple | complex | world file (default simple)")
    p.add_argument("--env-id", metavar="ID", help="a registered gymnasium id, e.g. CartPole-v1")
    p.add_argument("--explore", choices=["epsilon", "convergence", "guidance"],
                   help="exploration strategy (default guidance)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--episodes", type=int, metavar="N", help="training episodes (default 100)")
    g.add_argument("--total-steps", type=int, metavar="N", help="training env steps instead")
    p.add_argument("--seed", type=int, help="seed of everything (default 0)")
    p.add_argument("--out", "--run-dir", dest="run_dir", metavar="DIR",
                   help="run directory (default runs/train-…); --run-dir is the same flag")
    p.add_argument("--resume", action="store_true",
                   help="go on from the newest readable checkpoint in --run-dir")
    p.add_argument("--allow-config-change", action="store_true",
                   help="with --resume: accept a config.toml or flags that differ from the "
                        "checkpoint's config (each change is recorded in config-changes.log)")
    p.add_argument("--connect", metavar="URL", help="a running lockstep bridge instead of our own")
    p.add_argument("--device", choices=["cpu", "cuda", "auto"], help="default auto")
    p.add_argument("--no-detector", action="store_true", help="train without the person detector")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config field, e.g. --set d3qn.learning_rate=3e-4 (repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    say.add_log_level(p, "info")


def _literal(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


_FLAG_KEYS = (("world", "kestrel.world"), ("env_id", "env_id"), ("explore", "explore.kind"),
              ("episodes", "episodes"), ("total_steps", "total_steps"), ("seed", "seed"),
              ("connect", "kestrel.connect"), ("device", "device"))
"""Command-line flags → the config field each sets."""


def _overrides(args: argparse.Namespace) -> dict:
    """The config fields the command line sets (flags, then ``--set``)."""
    if args.env_id is not None:  # flags of the Kestrel env: a gymnasium env has none of them
        for flag, given in (("--world", args.world), ("--connect", args.connect),
                            ("--no-detector", args.no_detector)):
            if given:
                raise TrainCliError(f"{flag} configures the Kestrel env; --env-id "
                                    f"{args.env_id} flies a gymnasium env, which has no such "
                                    "setting")
    overrides: dict = {key: getattr(args, attr) for attr, key in _FLAG_KEYS
                       if getattr(args, attr) is not None}
    if args.episodes is not None:
        overrides["total_steps"] = None
    if args.total_steps is not None:
        overrides["episodes"] = None
    if args.no_detector:
        overrides["kestrel.detector"] = False
    for item in args.set:
        if "=" not in item:
            raise TrainCliError(f"--set {item!r}: expected KEY=VALUE")
        k, v = item.split("=", 1)
        overrides[k.strip()] = _literal(v.strip())
    return overrides


def _is_mission_file(path: Path) -> bool:
    """True for a readable TOML file with a ``[mission]`` table (anything else is read as a
    config, which says what is wrong with it)."""
    try:
        return isinstance(tomllib.loads(path.read_text(encoding="utf-8")).get("mission"), dict)
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False


def load_setup(name_or_file: str):
    """What ``--config`` (alias ``--mission``) names → TrainConfig: a TOML config (a run's
    ``config.toml``), or a mission — a shipped mission's name, or a file with a ``[mission]``
    table — whose ``[train]`` setup is taken with its first seed. ConfigError or MissionError
    saying what is wrong."""
    from agent.learn.config import load_config
    from mission.mission_file import load_mission
    p = Path(name_or_file)
    if not p.is_file() and p.suffix != ".toml" and len(p.parts) == 1:
        mission = load_mission(name_or_file)  # a shipped name (the error lists them)
    elif _is_mission_file(p):
        mission = load_mission(p)
    else:
        return load_config(p)
    return mission.train_config(seed=mission.seeds[0])


def resolve_config(args: argparse.Namespace):
    """Config or mission (or the run's config.toml on --resume) → flags → --set overrides."""
    from agent.learn.config import ConfigError, TrainConfig, apply_overrides
    base_file = args.config
    if args.resume and not base_file:
        if not args.run_dir:
            raise TrainCliError("--resume needs --run-dir (the run to go on with)")
        cand = Path(args.run_dir) / "config.toml"
        if not cand.exists():
            raise TrainCliError(f"--resume: {cand} does not exist (the run never started): "
                                "start it without --resume")
        base_file = str(cand)
    from mission.mission_file import MissionError
    try:
        if base_file:
            cfg = load_setup(base_file)  # with --env-id too: the file's setup is kept
        else:
            # --env-id alone trains that env from the config's defaults (quickstart's [train]
            # is the Kestrel env's)
            cfg = load_setup(DEFAULT_MISSION) if not args.env_id else TrainConfig()
        overrides = _overrides(args)
        if overrides:
            cfg = apply_overrides(cfg, overrides)
    except MissionError as exc:
        raise TrainCliError(f"mission: {exc}") from None
    except ConfigError as exc:
        raise TrainCliError(f"config: {exc}") from None
    return cfg


def config_diff(old, new) -> list[tuple[str, object, object]]:
    """(dotted field, old value, new value) for every field where two configs differ."""
    from agent.learn.config import config_to_dict

    def flat(d: dict, prefix: str = "") -> dict:
        out = {}
        for k, v in d.items():
            key = f"{prefix}{k}"
            out.update(flat(v, key + ".") if isinstance(v, dict) else {key: v})
        return out

    a, b = flat(config_to_dict(old)), flat(config_to_dict(new))
    return [(k, a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]


def resolve_resume(args: argparse.Namespace, run_dir: Path):
    """``--resume``: (config, the checkpoint found or None, the changes asked for).

    The newest readable checkpoint's own config is the run's; ``config.toml`` (or what
    ``--config``/``--mission`` names) and the flags must agree with it: a field that differs is refused, naming
    it, unless ``--allow-config-change`` (then the change is returned, to be recorded). With
    no checkpoint: refused when the directory holds episodes; else a fresh start from
    ``config.toml`` and the flags."""
    from agent.learn.checkpoint import CheckpointError, CheckpointManager
    from agent.learn.config import ConfigError, apply_overrides, config_from_toml
    from agent.learn.trainer import count_rows
    from mission.mission_file import MissionError
    if not run_dir.is_dir():
        raise TrainCliError(f"--resume: {run_dir} is not a run directory")
    try:
        found = CheckpointManager(run_dir).load_latest()
    except CheckpointError as exc:
        found = None
        bad = str(exc)
    else:
        bad = "" if found is not None else "no periodic checkpoint (checkpoints/ckpt-*.pt)"
    if found is None:
        n = count_rows(run_dir / "episodes.csv")
        if n:
            raise TrainCliError(f"--resume: {run_dir} holds {n} episodes but {bad}: nothing to go "
                                f"on from exactly; start fresh with another --run-dir (or delete "
                                f"{run_dir})")
        return resolve_config(args), None, []
    try:
        ckpt_cfg = config_from_toml(found[1]["config"], found[0])
    except (KeyError, TypeError, ConfigError) as exc:
        raise TrainCliError(f"--resume: {found[0]} carries no usable config ({exc}): start "
                            "fresh with another --run-dir") from None
    run_file = run_dir / "config.toml"
    source = args.config or (str(run_file) if run_file.exists() else None)
    try:
        asked = load_setup(source) if source else ckpt_cfg
        overrides = _overrides(args)
        if overrides:
            asked = apply_overrides(asked, overrides)
    except (ConfigError, MissionError) as exc:
        fix = "drop --config" if args.config else f"remove {run_file}"
        raise TrainCliError(f"config: {exc} (the checkpoint holds the run's config: {fix} to "
                            "use it)") from None
    changes = config_diff(ckpt_cfg, asked)
    if changes and not args.allow_config_change:
        fields = ", ".join(f"{k} ({a!r} -> {b!r})" for k, a, b in changes)
        raise TrainCliError(f"--resume: {Path(source).name if source else 'the flags'}"
                            f"{' and flags' if overrides and source else ''} "
                            f"differ from the checkpoint's config in {fields}: drop those "
                            "flags (or restore config.toml), or pass --allow-config-change "
                            "to change them (recorded in config-changes.log)")
    return (asked if changes else ckpt_cfg), found, changes


def record_changes(run_dir: Path, changes: list, step: int) -> list[dict]:
    """Append the config changes of a resume to ``RUN/config-changes.log`` (one line each)
    and return them with what came before (for summary.json's ``config_changes``)."""
    from agent.learn import atomic
    log_path = run_dir / "config-changes.log"
    old = log_path.read_text() if log_path.exists() else ""
    stamp = datetime.now().isoformat(timespec="seconds")
    lines = [f"{stamp} step {step}: {k} {a!r} -> {b!r}\n" for k, a, b in changes]
    if lines:
        atomic.write_text(log_path, old + "".join(lines))
    return [{"line": ln.rstrip("\n")} for ln in (old + "".join(lines)).splitlines()]


class KestrelEnvSource:
    """The avoidance env over a lockstep bridge this process starts and supervises (or
    ``connect``); the frame stack is the env's FrameStackObservation wrapper."""

    def __init__(self, cfg, run_dir: Path) -> None:
        self.cfg = cfg
        self.spec = cfg.kestrel
        self.frame_stack = int(cfg.env.frame_stack)
        self.runner = None
        self.run_dir = run_dir

    @property
    def url(self) -> str:
        return self.spec.connect or self.runner.url

    def _ensure_bridge(self) -> None:
        from mission.runner import BridgeRunner, BridgeStartError
        if self.spec.connect or self.runner is not None:
            return
        self.runner = BridgeRunner(
            self.spec.world, seed=self.cfg.seed, log_path=self.run_dir / "bridge.log",
            extra_args=("--render-threads", str(self.spec.bridge_render_threads)))
        try:
            self.runner.start()
        except BridgeStartError as exc:
            self.runner = None
            raise TrainCliError(str(exc)) from None

    def reset_options(self, world_seed: int, episode: int | None) -> dict:
        opts: dict = {} if episode is None else {"episode": episode}
        if self.spec.layout_per_episode:
            opts["layout"] = int(world_seed)
        return opts

    def make(self):
        from agent.env import make_avoid_env
        self._ensure_bridge()
        return make_avoid_env(self.url, config=self.cfg.env,
                              detector="auto" if self.spec.detector else False,
                              frame_stack=self.frame_stack)

    def recover(self) -> bool:
        if self.runner is None:
            return False
        return self.runner.ensure_running()

    def close(self) -> None:
        if self.runner is not None:
            self.runner.stop()
            self.runner = None


class _StopFlag:
    """SIGINT/SIGTERM → a clean stop after the current step (a second SIGINT aborts)."""

    def __init__(self) -> None:
        self.requested = False
        self.finishing = False
        """True once training has returned: signals then only mark the stop, so a second
        Ctrl-C cannot cut the writing of summary.json and the plot."""
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.requested and signum == signal.SIGINT and not self.finishing:
            raise KeyboardInterrupt
        self.requested = True

    def __call__(self) -> bool:
        return self.requested

    def __exit__(self, *exc) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def default_run_dir(cfg) -> Path:
    what = cfg.env_id or Path(cfg.kestrel.world).stem
    return Path("runs") / (f"train-{cfg.explore.kind.value}-{what}-s{cfg.seed}-"
                           f"{datetime.now():%Y%m%d-%H%M%S}")


def exploration_summary(rows) -> dict:
    """What the exploration did over the run, from the episodes' diagnostics: the share of
    each action among exploration choices and among all choices, the normalised entropy of
    the exploration choices, the altitude range and the coverage (see
    agent/learn/diagnostics.py; added up by mission.exploration_report.episode_totals)."""
    import math

    from agent.learn.diagnostics import normalised_entropy
    from mission.exploration_report import episode_totals

    t = episode_totals([r.diag for r in rows])
    exp, act = t.explore_counts, t.action_counts

    def opt(v: float):
        return v if math.isfinite(v) else None

    return {
        "explore_share_by_action": ([round(float(v), 4) for v in exp / exp.sum()]
                                    if exp.sum() else []),
        "action_share_by_action": ([round(float(v), 4) for v in act / act.sum()]
                                   if act.sum() else []),
        "explore_choices": int(exp.sum()), "explore_entropy": normalised_entropy(exp),
        "explore_top_share": float(exp.max() / exp.sum()) if exp.sum() else float("nan"),
        "guided_choices": t.guided, "repicks": t.repicks, "all_converged": t.all_converged,
        "alt_min_m": opt(t.alt_min_m), "alt_max_m": opt(t.alt_max_m),
        "coverage_cells_mean": opt(t.coverage_cells_mean),
    }


def summarise(result, cfg, timers: dict, steps_per_s: float) -> dict:
    """The numbers a reader wants from a run (also written to summary.json)."""
    from mission.mission_file import arm_of
    rows = result.rows
    n = min(20, len(rows))

    def mean(xs):
        xs = list(xs)
        return statistics.fmean(xs) if xs else float("nan")

    b = cfg.block_episodes
    blocks = [rows[i:i + b] for i in range(0, len(rows), b)]
    return {
        "status": result.status.value, "message": result.message,
        "explore": cfg.explore.kind.value,
        "arm": arm_of(cfg.explore.kind.value, bool(cfg.replay.prioritized)),
        "env": cfg.env_id or cfg.kestrel.world,
        "seed": cfg.seed, "episodes": result.episodes, "global_step": result.global_step,
        "first20_reward": mean(r.reward for r in rows[:n]),
        "last20_reward": mean(r.reward for r in rows[-n:]),
        "first20_steps": mean(r.steps for r in rows[:n]),
        "last20_steps": mean(r.steps for r in rows[-n:]),
        "block_episodes": b,
        "block_reward": [mean(r.reward for r in blk) for blk in blocks],
        "block_steps": [mean(r.steps for r in blk) for blk in blocks],
        "best_eval_return": result.best_eval_return,
        "test_return": result.test_return,
        "exploration": exploration_summary(rows),
        "steps_per_s": steps_per_s,
        "stage_s": {k: round(v, 3) for k, v in timers.items()},
    }


def plot_curve(rows, path: Path, title: str, window: int = 20) -> Path | None:
    """Episode return and steps with a rolling mean → PNG."""
    if not rows:
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    ep = np.array([r.episode for r in rows])
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for ax, key, label in ((axes[0], "reward", "episode return"), (axes[1], "steps", "steps")):
        y = np.array([getattr(r, key) for r in rows], float)
        ax.plot(ep, y, alpha=0.3, lw=0.8, label=label)
        w = min(window, len(y))
        roll = np.convolve(y, np.ones(w) / w, mode="valid")
        ax.plot(ep[w - 1:], roll, lw=2, label=f"mean of {w}")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="best")
    axes[1].set_xlabel("episode")
    axes[0].set_title(title)
    fig.tight_layout()
    from agent.learn import atomic
    try:
        atomic.save_figure(fig, path, dpi=110)  # a whole plot or the old one
    finally:
        plt.close(fig)
    return path


def run(args: argparse.Namespace) -> int:
    from agent.learn.run_lock import RunLocked
    console = Console()
    try:
        return _run(args, console)
    except (TrainCliError, RunLocked) as exc:
        _say(console, f"kestrel train: {exc}")
        return 2
    except OSError as exc:
        from agent.learn.atomic import describe_os_error
        _say(console, f"kestrel train: {describe_os_error(exc)}")
        return EXIT_IO
    except KeyboardInterrupt:
        _say(console, "kestrel train: aborted by a second Ctrl-C; what was written is kept: "
                      "go on with --resume from the last checkpoint")
        return 130


EXIT_IO = 4
"""Exit code of a file-system fault (disk full, read-only run directory)."""


def _say(console: Console, line: str) -> None:
    """One line on stderr, never wrapped nor read as markup (the cause and the fix stay on
    it; ``console`` is the results' console, unused here)."""
    print(" ".join(line.splitlines()), file=sys.stderr, flush=True)


def check_inputs(cfg) -> None:
    """Everything that can be checked before the run directory is touched: the device, the
    env id (its extras: Box2D, MuJoCo…), the ``--connect`` URL."""
    from agent.learn.trainer import resolve_device
    try:
        resolve_device(cfg.device)
    except ValueError as exc:
        raise TrainCliError(f"--device: {exc}") from None
    if cfg.env_id:
        import gymnasium as gym
        try:
            gym.make(cfg.env_id).close()
        except (ImportError, gym.error.DependencyNotInstalled) as exc:
            name = getattr(exc, "name", None) or str(exc).splitlines()[0][:120]
            raise TrainCliError(f"--env-id {cfg.env_id}: needs a package that is not installed "
                                f"({name}): install the env's extra (e.g. pip install "
                                f"'gymnasium[box2d]') or pick another env") from None
        except gym.error.Error:
            pass  # not registered: GymEnvSource says so
    elif cfg.kestrel.connect:
        from mission.flight_setup import FlyError, check_connect_url
        try:
            check_connect_url(cfg.kestrel.connect)
        except FlyError as exc:
            raise TrainCliError(str(exc)) from None


def _finished(run_dir: Path, cfg, found) -> bool:
    """A run whose summary says completed and whose checkpoint reached the budget."""
    if found is None:
        return False
    try:
        done = json.loads((run_dir / "summary.json").read_text()).get("status") == "completed"
    except (OSError, ValueError):
        return False
    c = found[1]["counters"]
    return done and ((cfg.episodes is not None and int(c["episode"]) >= cfg.episodes) or
                     (cfg.total_steps is not None and int(c["global_step"]) >= cfg.total_steps))


def _run(args, console: Console) -> int:
    from agent.learn.run_lock import RunLock
    from agent.learn.trainer import GymEnvSource
    say.setup_logging(getattr(args, "log_level", "info"))
    found, changes = None, []
    if args.resume:
        if not args.run_dir:
            raise TrainCliError("--resume needs --run-dir (the run to go on with)")
        run_dir = Path(args.run_dir)
        if not run_dir.is_dir():
            raise TrainCliError(f"--resume: {run_dir} is not a run directory")
        lock = RunLock(run_dir, "kestrel train").acquire()  # before reading: no resume races
        try:
            cfg, found, changes = resolve_resume(args, run_dir)
        except BaseException:
            lock.release()
            raise
    else:
        cfg = resolve_config(args)
        run_dir = Path(args.run_dir) if args.run_dir else default_run_dir(cfg)
        lock = None
    try:
        if not args.resume and (run_dir / "episodes.csv").exists():
            raise TrainCliError(f"{run_dir} already holds a run: pass --resume to go on with "
                                "it, or another --run-dir")
        check_inputs(cfg)
        if cfg.env_id:  # checked before anything is written
            try:
                envs = GymEnvSource(cfg.env_id)
            except ValueError as exc:
                raise TrainCliError(str(exc)) from None
        if args.resume and not changes and _finished(run_dir, cfg, found):
            console.print(f"{run_dir} is already complete ({found[1]['counters']['episode']} "
                          f"episodes, {found[1]['counters']['global_step']} steps): nothing to "
                          "do", markup=False, highlight=False, soft_wrap=True)
            return 0
        if lock is None:
            created = not run_dir.exists()
            try:
                run_dir.mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise TrainCliError(f"--run-dir {run_dir}: {exc.strerror or exc}") from None
            try:
                lock = RunLock(run_dir, "kestrel train").acquire()
            except OSError as exc:
                if created:
                    run_dir.rmdir()
                raise TrainCliError(f"--run-dir {run_dir}: cannot write there "
                                    f"({exc.strerror or exc})") from None
            if (run_dir / "episodes.csv").exists():  # another process started it meanwhile
                raise TrainCliError(f"{run_dir} already holds a run: pass --resume to go on "
                                    "with it, or another --run-dir")
        return _train(args, console, cfg, run_dir, envs if cfg.env_id else None, found,
                      changes)
    finally:
        if lock is not None:
            lock.release()


def _train(args, console: Console, cfg, run_dir: Path, envs, found, changes) -> int:
    import time

    from agent.learn import atomic
    from agent.learn.checkpoint import CheckpointError
    from agent.learn.trainer import Trainer
    from mission.provenance import provenance
    if envs is None:
        envs = KestrelEnvSource(cfg, run_dir)
    step = int(found[1]["counters"]["global_step"]) if found else 0
    history = record_changes(run_dir, changes, step)
    t_wall, t_cpu = time.time(), time.process_time()
    with _StopFlag() as stop:
        trainer = Trainer(cfg, run_dir, envs, resume=args.resume, progress=not args.quiet,
                          should_stop=stop, resume_state=found)
        try:
            result = trainer.run()
        except CheckpointError as exc:
            raise TrainCliError(f"resume: {exc}") from None
        except (ValueError, RuntimeError) as exc:  # ResumeError, a bad env, a lost bridge
            raise TrainCliError(str(exc)) from None
        stop.finishing = True
        # the end, still under the stop flag: a second Ctrl-C here cannot cut summary.json
        summary = summarise(result, cfg, trainer.timers.s, trainer.steps_per_s)
        summary["provenance"] = provenance(t_wall, t_cpu)
        if history:
            summary["config_changes"] = [h["line"] for h in history]
        atomic.write_text(run_dir / "summary.json", json.dumps(summary, indent=2))
        png = plot_curve(result.rows, run_dir / "curve.png",
                         f"{cfg.explore.kind.value} on {cfg.env_id or cfg.kestrel.world}, "
                         f"seed {cfg.seed}")
    _print_summary(console, summary, run_dir, png)
    return EXIT_CODES[result.status.value]


def _print_summary(console: Console, s: dict, run_dir: Path, png: Path | None) -> None:
    t = Table(title=f"kestrel train — {s['explore']} on {s['env']} (seed {s['seed']}): {s['status']}")
    t.add_column("metric")
    t.add_column("value", justify="right")
    for k in ("episodes", "global_step", "steps_per_s", "first20_reward", "last20_reward", "first20_steps",
              "last20_steps", "best_eval_return", "test_return"):
        v = s[k]
        t.add_row(k, f"{v:.3f}" if isinstance(v, float) else str(v))
    console.print(t)
    if s["message"]:
        console.print(f"[yellow]{s['message']}[/]")
    console.print(f"run directory: {run_dir}  (episodes.csv, eval.csv, summary.json, "
                  f"config.toml, checkpoints/{', curve.png' if png else ''})")
    console.print(f"  tensorboard --logdir {run_dir / 'tb'}")
    console.print(f"  kestrel fly --policy {run_dir}")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="kestrel train", description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
