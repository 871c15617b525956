"""docker/: the Dockerfile copies every package pyproject.toml declares; compose.yaml's
services run commands the kestrel CLI accepts, and the bridge and agent commands fly end to end
here without Docker (there is no Docker engine to run the files themselves: the image is
checked statically)."""
from __future__ import annotations

import argparse
import csv
import importlib
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker" / "compose.yaml"
DOCKERFILE = ROOT / "docker" / "Dockerfile"


def _compose() -> dict:
    yaml = pytest.importorskip("yaml", reason="PyYAML is not installed: compose.yaml unparsed")
    return yaml.safe_load(COMPOSE.read_text())


def _services() -> dict:
    return _compose()["services"]


def _kestrel_parser(sub: str) -> argparse.ArgumentParser:
    from mission.cli import COMMANDS
    table = {name: module for name, module, _ in COMMANDS}
    assert sub in table, f"kestrel {sub}: not a subcommand ({', '.join(table)})"
    p = argparse.ArgumentParser(prog=f"kestrel {sub}")
    importlib.import_module(table[sub]).add_arguments(p)
    return p


def _parse(command: list[str]) -> tuple[str, argparse.Namespace]:
    assert command[0] == "kestrel", command
    sub, rest = command[1], command[2:]
    try:
        return sub, _kestrel_parser(sub).parse_args(rest)
    except SystemExit:
        raise AssertionError(f"kestrel {sub} refuses {rest}") from None


def test_compose_has_the_services_and_the_px4_profile():
    c = _compose()
    s = c["services"]
    assert {"bridge", "agent", "tensorboard", "px4", "agent-px4"} <= set(s)
    assert "runs" in c["volumes"]
    for name in ("bridge", "agent", "tensorboard", "agent-px4"):
        assert s[name]["build"]["dockerfile"] == "docker/Dockerfile"
        assert (COMPOSE.parent / s[name]["build"]["context"] / "docker" / "Dockerfile").exists()
        assert any(v.startswith("runs:/opt/kestrel/runs") for v in s[name]["volumes"])
    assert "profiles" not in s["bridge"] and "profiles" not in s["agent"]
    assert s["px4"]["profiles"] == ["px4"] and s["agent-px4"]["profiles"] == ["px4"]
    assert "px4" in s["px4"]["image"] and s["px4"]["network_mode"] == "host"
    assert s["agent-px4"]["network_mode"] == "host"  # PX4 SITL sends to localhost:14540
    assert "bridge" in s["agent"]["depends_on"] and "px4" in s["agent-px4"]["depends_on"]


def test_every_kestrel_command_is_one_the_cli_accepts():
    from mission.endurance import _check_args
    from sim_bridge.cli import config_from_args
    s = _services()
    commands = {n: v["command"] for n, v in s.items() if v.get("command", [""])[0] == "kestrel"}
    assert set(commands) == {"bridge", "agent", "agent-px4"}
    sub, ns = _parse(commands["bridge"])
    assert sub == "bridge" and ns.clock == "realtime"
    cfg = config_from_args(ns)  # the bridge's own checks of its flags
    assert [u.rsplit(":", 1)[1] for u in cfg.mavlink_urls] == ["14540", "14550"]  # PX4 SITL's
    for name in ("agent", "agent-px4"):
        sub, ns = _parse(commands[name])
        assert sub == "endurance"
        if ns.connect and "bridge:" in ns.connect:  # the service name resolves in compose only
            ns.connect = ns.connect.replace("bridge:", "127.0.0.1:")
        _check_args(ns)  # endurance's own checks
        assert ns.out.startswith("runs/")  # in the volume (WORKDIR /opt/kestrel)
    _, agent = _parse(commands["agent"])
    assert agent.connect == "udpout:bridge:14540" and not agent.monitor_only
    _, px4 = _parse(commands["agent-px4"])
    assert px4.monitor_only and px4.connect == "udpin:0.0.0.0:14540"


@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_the_tensorboard_service_reads_the_runs_volume():
    tb = _services()["tensorboard"]["command"]
    assert tb[0] == "tensorboard"
    assert tb[tb.index("--logdir") + 1] == "/opt/kestrel/runs"
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    assert any(d.startswith("tensorboard") for d in deps)  # installed in the image
    from tensorboard import program
    try:
        program.TensorBoard().configure(argv=tb)  # TensorBoard's own flag parser
    except SystemExit:
        raise AssertionError(f"tensorboard refuses {tb[1:]}") from None


def declared_packages() -> list[str]:
    """The top-level packages pyproject.toml declares ([tool.setuptools.packages.find]
    ``include`` patterns, matched against the checkout's package directories)."""
    import fnmatch
    find = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"]["find"]
    tops = sorted({pat.split(".")[0].rstrip("*") for pat in find["include"]})
    found = [d.name for d in ROOT.iterdir()
             if (d / "__init__.py").is_file()
             and any(fnmatch.fnmatch(d.name, pat) for pat in find["include"])]
    assert sorted(found) == tops, (found, tops)  # every pattern names a real package
    return tops


def test_the_dockerfile_copies_every_package_pyproject_declares():
    """``mission.cli`` imports every subcommand, and they import all four packages: one
    package missing from the image (mavlink_contract was) breaks every command."""
    text = DOCKERFILE.read_text()
    packages = declared_packages()
    assert "mavlink_contract" in packages and len(packages) >= 4
    for pkg in packages:
        assert f"COPY {pkg} {pkg}" in text, f"docker/Dockerfile does not copy {pkg}/"
    copy_lines = [ln.split() for ln in text.splitlines() if ln.startswith("COPY ")]
    # and the install comes after every package is in place
    install = text.index('pip install --no-cache-dir -e ".[dev]"')
    assert all(text.index(f"COPY {pkg} {pkg}") < install for pkg in packages)
    assert ["COPY", "pyproject.toml", "README.md", "./"] in copy_lines


def test_the_dockerfile_installs_what_the_services_run():
    text = DOCKERFILE.read_text()
    assert "WORKDIR /opt/kestrel" in text and 'pip install --no-cache-dir -e ".[dev]"' in text
    assert "14540/udp" in text and "6006" in text


def test_the_dockerfile_installs_the_cpu_torch_by_default():
    """PyPI's Linux torch wheel is the CUDA build: the image's default index is PyTorch's
    CPU one, the same pin as the README's, before the project's own install."""
    text = DOCKERFILE.read_text()
    assert "ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu" in text
    assert 'torch==2.13.0 --index-url "$TORCH_INDEX_URL"' in text
    assert text.index("torch==2.13.0") < text.index('pip install --no-cache-dir -e ".[dev]"')


# ---------------------------------------------------------------------- the commands, run
def _free_port() -> int:
    from mission.runner import free_udp_port
    return free_udp_port()


def _swap(cmd: list[str], old: str, new: str) -> list[str]:
    return [a.replace(old, new) for a in cmd]


def _set(cmd: list[str], flag: str, value: str) -> list[str]:
    cmd = list(cmd)
    cmd[cmd.index(flag) + 1] = value
    return cmd


def _run(cmd: list[str], timeout: float):
    assert cmd[0] == "kestrel"
    return subprocess.run([sys.executable, "-m", "mission.cli", *cmd[1:]], cwd=ROOT,
                          check=False, capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)))


def _start_bridge(cmd: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "mission.cli", *cmd[1:]], cwd=ROOT,
                            env=dict(os.environ, PYTHONPATH=str(ROOT)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@pytest.mark.timeout(150)
def test_the_bridge_and_agent_services_fly_without_docker(tmp_path):
    """The compose bridge command on free loopback ports instead of 14540/14550, and the
    agent command pointed at it, for 15 s instead of 30 min (without the detector, to save
    its loading time: the endurance tests fly it)."""
    s = _services()
    p1, p2 = _free_port(), _free_port()
    bridge_cmd = _swap(_swap(s["bridge"]["command"], "0.0.0.0:14540", f"127.0.0.1:{p1}"),
                       "0.0.0.0:14550", f"127.0.0.1:{p2}")
    agent_cmd = _swap(s["agent"]["command"], "bridge:14540", f"127.0.0.1:{p1}")
    agent_cmd = _set(_set(agent_cmd, "--minutes", "0.25"), "--out", str(tmp_path / "e"))
    bridge = _start_bridge(bridge_cmd)
    try:
        p = _run([*agent_cmd, "--max-steps", "25", "--sample-s", "3", "--no-detector"],
                 timeout=120)
    finally:
        _stop(bridge)
    assert p.returncode == 0, p.stdout + p.stderr
    summary = json.loads((tmp_path / "e" / "summary.json").read_text())
    assert summary["connect"] == f"udpout:127.0.0.1:{p1}" and summary["episodes"] >= 1
    assert summary["processes"]["bridge"]["rss_mb_last"] is None  # not our process
    rows = list(csv.DictReader(open(tmp_path / "e" / "episodes.csv")))
    assert rows and int(rows[0]["steps"]) >= 1


@pytest.mark.slow  # ~30 s; the bridge+agent services test above runs by default
@pytest.mark.timeout(120)
def test_the_px4_profile_agent_command_against_a_px4_like_sender(tmp_path):
    """PX4 SITL sends MAVLink to the API port (14540); Kestrel's bridge does the same with
    ``--mavlink udpout:127.0.0.1:PORT``. The agent-px4 command listens there and records the
    link without flying (PX4 refuses the sim reset, and so would need --monitor-only)."""
    s = _services()
    port = _free_port()
    agent_cmd = _swap(s["agent-px4"]["command"], "0.0.0.0:14540", f"127.0.0.1:{port}")
    agent_cmd = _set(_set(agent_cmd, "--minutes", "0.2"), "--out", str(tmp_path / "e"))
    bridge = _start_bridge(["kestrel", "bridge", "--world", "empty", "--no-camera",
                            "--mavlink", f"udpout:127.0.0.1:{port}"])
    try:
        p = _run([*agent_cmd, "--sample-s", "3"], timeout=100)
    finally:
        _stop(bridge)
    assert p.returncode == 0, p.stdout + p.stderr
    summary = json.loads((tmp_path / "e" / "summary.json").read_text())
    assert summary["monitor_only"] and summary["episodes"] == 0
    assert summary["link"]["heartbeats_received"] >= 5 and summary["link"]["heartbeat_losses"] == 0
