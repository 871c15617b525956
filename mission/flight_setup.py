"""What ``kestrel fly`` and ``kestrel endurance`` check and build before anything flies.

The policy (:func:`make_policy`: random, reactive, a trained checkpoint, a TorchScript file)
and the env config it learnt on, the detector, the ``--connect`` URL and the ``--world``, and
the output folder (:func:`claim_out`: locked, an earlier run refused without ``--overwrite``).
Each refusal is a :class:`FlyError`: one line, exit code 2, before ``--out`` is touched.
"""
from __future__ import annotations

import csv
import io
import os
import socket
from pathlib import Path

from agent.learn import atomic
from mavlink_contract.urls import LinkUrlError, Scheme, parse_link_url


class FlyError(RuntimeError):
    """A user-facing error: printed without a traceback, exit code 2."""

def make_policy(spec: str, seed: int, n_actions: int, max_altitude_m: float | None = None):
    """random | reactive | a `kestrel train` run directory or checkpoint (.pt: its greedy
    policy) | a TorchScript module path (obs → Q-values, act = argmax). ``max_altitude_m``:
    the flight's ceiling, below which the reactive policy keeps its climbs (0.4 m under it,
    cruising 0.2 m lower still, as its defaults do under the env's 3 m)."""
    from agent.policies import RandomPolicy, ReactivePolicy
    if spec == "random":
        return RandomPolicy(n_actions, seed=seed)
    if spec == "reactive":
        if max_altitude_m is None or max_altitude_m <= 0:
            return ReactivePolicy()
        from agent.policies.reactive import ReactiveConfig
        base = ReactiveConfig()
        climb = min(base.max_climb_altitude_m, max_altitude_m - 0.4)
        return ReactivePolicy(ReactiveConfig(max_climb_altitude_m=climb,
                                             cruise_altitude_m=min(base.cruise_altitude_m,
                                                                   climb - 0.2)))
    path = Path(spec)
    if not path.exists():
        raise FlyError(f"--policy {spec!r}: not 'random', 'reactive', a run directory or an "
                       "existing checkpoint file")
    from agent.learn.checkpoint import CheckpointError
    from agent.learn.policy import GreedyPolicy
    try:
        policy = GreedyPolicy.load(path)
    except CheckpointError as exc:
        if path.is_dir():
            raise FlyError(f"--policy {spec}: {exc}") from None
        return TorchScriptPolicy.load(path)  # not a Kestrel checkpoint: maybe TorchScript
    if policy.net.n_actions != n_actions:
        raise FlyError(f"--policy {spec}: the network has {policy.net.n_actions} actions, "
                       f"the env {n_actions}")
    return policy

class TorchScriptPolicy:
    """A TorchScript module mapping obs (1, stack, H, W) float32 → Q-values (1, n)."""

    def __init__(self, module) -> None:
        self.module = module

    @classmethod
    def load(cls, path: Path) -> "TorchScriptPolicy":
        try:
            import torch
            module = torch.jit.load(str(path), map_location="cpu")
            module.eval()
        except Exception as exc:  # noqa: BLE001 - anything but TorchScript
            raise FlyError(f"{path}: not a TorchScript module ({type(exc).__name__}); "
                           "checkpoint policies arrive with the trainer") from None
        return cls(module)

    def act(self, obs, info) -> int:
        import torch
        with torch.no_grad():
            q = self.module(torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0))
        return int(torch.as_tensor(q).reshape(-1).argmax())

def flight_env_config(args, policy_env=None):
    """The EnvConfig of a flight: ``policy_env`` — a trained policy's own training EnvConfig
    (:func:`policy_env_config`: the observations it learnt on) — or the defaults, with this
    command's ``--max-steps`` and ``--clock``."""
    import dataclasses

    from agent.env import EnvConfig
    clock = getattr(args, "clock", "lockstep")
    over = {"max_steps": args.max_steps, "clock": clock}
    if getattr(args, "max_altitude_m", None) is not None:
        over["max_altitude_m"] = float(args.max_altitude_m)
    if policy_env is None:
        return EnvConfig(**over)
    return dataclasses.replace(policy_env, **over)

def policy_env_config(policy, spec: str):
    """The EnvConfig a trained GreedyPolicy learnt on (None for the others); FlyError when its
    stored config does not load."""
    from agent.learn.checkpoint import CheckpointError
    if not hasattr(policy, "train_env_config"):
        return None
    try:
        return policy.train_env_config()
    except CheckpointError as exc:
        raise FlyError(f"--policy {spec}: {exc}") from None

def check_policy_fits(policy, env, spec: str) -> None:
    """FlyError, before anything flies, when a trained network's input is not the env's
    observation (e.g. a policy of a run with another state size or frame stack)."""
    want = getattr(policy, "obs_shape", None)
    got = tuple(env.observation_space.shape)
    if want is not None and tuple(want) != got:
        raise FlyError(f"--policy {spec}: the network takes observations {tuple(want)}, this "
                       f"env gives {got} (its training config is not with it)")

def load_detector(args, env_config):
    """The detector every env of the run shares: NoDetector for --no-detector, else the
    trained PersonDetector (FlyError when it cannot load: no silent flying without it)."""
    from agent.env import DetectorUnavailable, resolve_detector
    try:
        return resolve_detector(False if args.no_detector else "auto",
                                env_config.detector_threads)
    except DetectorUnavailable as exc:
        raise FlyError(str(exc)) from None


def check_connect_url(url: str) -> str:
    """``--connect`` URL → itself (stripped), or FlyError saying what is wrong with it: any
    form :func:`mavlink_contract.urls.parse_link_url` reads, on a port 1..65535; udpout and
    tcp need a HOST that resolves (and a tcp server that answers); a serial device must exist
    and needs pyserial."""
    u = url.strip()
    try:
        link = parse_link_url(u)
    except LinkUrlError as exc:
        raise FlyError(f"--connect {exc}") from None
    if link.scheme is Scheme.SERIAL:
        if not os.path.exists(link.device):
            raise FlyError(f"--connect {url!r}: no such serial device {link.device}")
        try:
            import serial  # noqa: F401 - what mavutil needs for a serial port
        except ImportError:
            raise FlyError(f"--connect {url!r}: a serial port needs pyserial "
                           "(pip install 'kestrel[serial]')") from None
        return u
    if link.port == 0:  # a bound port nobody knows: no vehicle could find us
        raise FlyError(f"--connect {url!r}: port 0 is not in 1..65535")
    if not link.scheme.binds:
        if not link.host:
            raise FlyError(f"--connect {url!r}: {link.scheme.value} needs a HOST")
        try:
            socket.getaddrinfo(link.host, link.port)
        except (socket.gaierror, UnicodeError) as exc:
            raise FlyError(f"--connect {url!r}: unknown host {link.host!r} "
                           f"({getattr(exc, 'strerror', None) or exc})") from None
    if link.scheme is Scheme.TCP:  # pymavlink would retry and print; say it once
        try:
            socket.create_connection((link.host, link.port), timeout=5.0).close()
        except OSError as exc:
            raise FlyError(f"cannot connect to {u}: {exc.strerror or exc}") from None
    return u


BUILTIN_WORLDS = ("empty", "simple", "complex")
"""The bridge's built-in worlds (``kestrel bridge --world``); anything else is a file."""

def check_world(world: str) -> str:
    """``--world`` → what the bridge is given: a built-in world's name, or an existing file's
    absolute path (the bridge runs in the checkout, not in the caller's folder; a path
    relative to the checkout is passed on as it is). FlyError for anything else, before
    anything is written; whether the file can be flown the bridge says when it starts."""
    from mission.launch import ROOT
    if world in BUILTIN_WORLDS:
        return world
    if Path(world).is_file():
        return str(Path(world).resolve())
    if (ROOT / world).is_file():
        return world
    raise FlyError(f"--world {world!r}: no such world file (built-in worlds: "
                   f"{', '.join(BUILTIN_WORLDS)})")

def claim_out(out: Path, fields: tuple[str, ...], overwrite: bool, what: str,
              stale: tuple[str, ...] = ("summary.json",)):
    """Lock the output folder (``agent.learn.run_lock``), refuse one that holds an earlier
    run unless ``overwrite``, then write episodes.csv's header (atomically) and remove the
    ``stale`` results of an earlier run. Returns the lock, held until the caller releases it.
    FlyError (exit 2) naming the cause and the fix."""
    from agent.learn.run_lock import RunLock, RunLocked
    from agent.learn.trainer import count_rows
    try:
        lock = RunLock(out, what).acquire()
    except RunLocked as exc:
        raise FlyError(str(exc)) from None
    except OSError as exc:
        raise FlyError(f"--out {out}: cannot write there: {exc.strerror or exc}") from None
    try:
        n = count_rows(out / "episodes.csv")
        if not overwrite and (n or (out / "summary.json").exists()):
            raise FlyError(f"--out {out} holds an earlier run ({n} episodes): pass --overwrite "
                           "to replace it, or give another --out")
        buf = io.StringIO(newline="")
        csv.DictWriter(buf, fieldnames=fields).writeheader()
        atomic.write_text(out / "episodes.csv", buf.getvalue())
        for name in stale:
            (out / name).unlink(missing_ok=True)
    except OSError as exc:
        lock.release()
        why = exc.strerror or str(exc)
        where = f" ({exc.filename})" if exc.filename and str(exc.filename) != str(out) else ""
        raise FlyError(f"--out {out}: cannot write there: {why}{where}") from None
    except BaseException:
        lock.release()
        raise
    return lock
