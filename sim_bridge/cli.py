"""``kestrel bridge``: run the simulated vehicle behind MAVLink until Ctrl-C.

Output: one line on stdout when it listens (``kestrel bridge: world …; MAVLink …``), one when
it stops (``kestrel bridge: stopped; {counters as JSON}``), config errors as
``kestrel bridge: …`` on stderr (exit 2); everything else is :mod:`logging` (loggers
``sim_bridge.*``) on stderr at ``--log-level`` (default info): unexpected exceptions with their
traceback, partners, ignored senders, JSBSim's own messages (at debug).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import signal
import sys

from sim_bridge.camera import CameraConfig
from sim_bridge.config import PX4_SITL_URLS, BridgeConfig, ClockMode
from sim_bridge.mavlink_io.codec import SigningKeyError
from sim_bridge.mavlink_io.endpoint import (
    DEFAULT_MAX_DATAGRAM,
    EndpointUrl,
    EndpointUrlError,
    check_max_datagram,
)


def _camera_size(text: str, flag: str = "--camera") -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{flag} {text!r}: expected WxH, e.g. 84x84") from None
    if not (8 <= w <= 1024 and 8 <= h <= 1024):
        raise argparse.ArgumentTypeError(f"{flag} {text!r}: width and height must be 8..1024")
    return w, h


def _rgb_size(text: str) -> tuple[int, int]:
    return _camera_size(text, "--rgb")


def _speed(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speed {text!r}: not a number") from None
    if not (0.01 <= v <= 1000):
        raise argparse.ArgumentTypeError(f"--speed {v}: must be between 0.01 and 1000")
    return v


def _url(text: str) -> str:
    try:
        EndpointUrl.parse(text)
    except EndpointUrlError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _max_datagram(text: str) -> int:
    try:
        return check_max_datagram(int(text), "--max-datagram")
    except ValueError as exc:
        if not text.strip().isdigit():
            raise argparse.ArgumentTypeError(f"--max-datagram {text!r}: not a whole number of bytes") from None
        raise argparse.ArgumentTypeError(str(exc)) from None


LOG_LEVELS = ("debug", "info", "warning", "error")
LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def configure_logging(level: str) -> None:
    """The bridge process' log: ``sim_bridge.*`` loggers at ``level`` to stderr (which
    ``kestrel fly``'s runner keeps in its bridge log file)."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter(LOG_FORMAT))
    root = logging.getLogger("sim_bridge")
    root.handlers[:] = [handler]
    root.setLevel(getattr(logging, level.upper()))
    root.propagate = False


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", default="simple", help="empty | simple | complex | path to a TOML/JSON world file (default: simple)")
    p.add_argument("--seed", type=int, default=0, help="world seed (default 0)")
    p.add_argument("--clock", choices=[c.value for c in ClockMode], default="realtime",
                   help="realtime (default) or lockstep (one KS_STEP_S per setpoint)")
    p.add_argument("--speed", type=_speed, default=1.0, help="real-time speed factor (default 1)")
    p.add_argument("--mavlink", type=_url, action="append", metavar="URL",
                   help="udpout:HOST:PORT or udpin:HOST:PORT, options ?max_datagram=N, "
                        "&partner_timeout_s=X (udpin: wall seconds of silence before another "
                        "client may take the first one's place, default 10); repeatable "
                        "(default: PX4 SITL ports 14540, 14550)")
    p.add_argument("--max-datagram", type=_max_datagram, default=DEFAULT_MAX_DATAGRAM, metavar="N",
                   help=f"largest UDP datagram sent, bytes, 280..65507 (default {DEFAULT_MAX_DATAGRAM}, "
                        "the Ethernet MTU; MAVLink packets are packed whole, frames span datagrams); "
                        "an endpoint's ?max_datagram=N overrides it. The lockstep step reply is "
                        "one datagram when it fits 65507")
    p.add_argument("--camera", type=_camera_size, default=None, metavar="WxH",
                   help="depth camera resolution (default 84x84); RGB keeps its own size")
    p.add_argument("--rgb", type=_rgb_size, default=None, metavar="WxH", help="RGB camera resolution (default 160x160, the person detector's input size)")
    p.add_argument("--no-camera", action="store_true", help="do not render or send frames")
    p.add_argument("--depth-unit-mm", type=float, default=None, metavar="MM",
                   help="depth PNG unit in millimetres (default 1; 5 sends 84x84 frames in "
                        "10 instead of 14 MAVLink packets)")
    p.add_argument("--render-threads", type=int, default=0, metavar="N",
                   help="numba threads for rendering (0: all cores, default; 1: serial — faster when "
                        "the agent runs on the same cores, as `kestrel fly` does)")
    p.add_argument("--signing-key", metavar="FILE", help="MAVLink 2 signing key (32 bytes or 64 hex chars)")
    p.add_argument("--airborne", action="store_true", help="start hovering, armed, in Hold")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="PX4 parameter override")
    p.add_argument("--log-level", choices=LOG_LEVELS, default="info",
                   help="what the bridge logs to stderr (default info: unexpected errors with "
                        "their traceback, warnings, partners; debug adds resets, crashes and "
                        "JSBSim's messages)")


def config_from_args(args: argparse.Namespace) -> BridgeConfig:
    cam = CameraConfig()
    if args.camera:
        cam = dataclasses.replace(cam, depth_width_px=args.camera[0], depth_height_px=args.camera[1])
    if args.rgb:
        cam = dataclasses.replace(cam, rgb_width_px=args.rgb[0], rgb_height_px=args.rgb[1])
    if args.depth_unit_mm is not None:
        try:
            cam = dataclasses.replace(cam, depth_unit_m=args.depth_unit_mm / 1000.0)
        except ValueError as exc:
            raise SystemExit(f"kestrel bridge: --depth-unit-mm {args.depth_unit_mm:g}: {exc}")
    if args.render_threads < 0:
        raise SystemExit(f"kestrel bridge: --render-threads {args.render_threads}: must be >= 0")
    if args.render_threads == 1:
        cam = dataclasses.replace(cam, parallel=False)
    elif args.render_threads > 1:
        import numba

        numba.set_num_threads(min(args.render_threads, numba.config.NUMBA_NUM_THREADS))
    params = {}
    for item in args.param:
        name, sep, value = item.partition("=")
        try:
            params[name.strip().upper()] = float(value)
        except ValueError:
            raise SystemExit(f"kestrel bridge: --param {item!r}: expected NAME=NUMBER")
        if not sep:
            raise SystemExit(f"kestrel bridge: --param {item!r}: expected NAME=NUMBER")
    return BridgeConfig(
        world=args.world,
        seed=args.seed,
        clock=ClockMode(args.clock),
        speed=args.speed,
        mavlink_urls=tuple(args.mavlink or PX4_SITL_URLS),
        camera=cam,
        signing_key_path=args.signing_key,
        params=params,
        start_airborne=args.airborne,
        camera_enabled=not args.no_camera,
        max_datagram_bytes=args.max_datagram,
    )


def run(args: argparse.Namespace) -> int:
    from sim_bridge.autopilot.params import ParamError
    from sim_bridge.bridge import Bridge
    from sim_bridge.world import WorldFileError

    configure_logging(getattr(args, "log_level", "info"))
    try:
        config = config_from_args(args)
    except SystemExit as exc:  # a config error: its message, exit 2 like the others
        if not isinstance(exc.code, str):
            raise
        print(exc.code, file=sys.stderr)
        return 2
    try:
        bridge = Bridge(config)
    except (WorldFileError, SigningKeyError, ParamError, EndpointUrlError, OSError) as exc:
        print(f"kestrel bridge: {exc}", file=sys.stderr)
        return 2
    ports = ", ".join(f"{ep.url} (local port {ep.local_port})" for ep in bridge.endpoints)
    print(f"kestrel bridge: world {config.world} seed {config.seed}, clock {config.clock.value}"
          f"{'' if config.clock is ClockMode.LOCKSTEP else f' x{config.speed:g}'}; MAVLink {ports}", flush=True)
    signal.signal(signal.SIGTERM, lambda *_: bridge.stop())
    # Ctrl-C stops the vehicle cleanly even when a shell started it in the background, which
    # leaves SIGINT ignored (and Python then installs no KeyboardInterrupt handler).
    signal.signal(signal.SIGINT, lambda *_: bridge.stop())
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    finally:
        bridge.close()
        print("kestrel bridge: stopped; " + json.dumps(bridge.stats.as_dict()), flush=True)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="kestrel bridge", description=__doc__)
    add_arguments(p)
    return run(p.parse_args(argv))
