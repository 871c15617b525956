"""A wheel of the project, installed into a fresh venv, runs ``kestrel`` and finds the shipped
missions and configs from the installed package — not from this checkout.

The venv sees the system's site-packages (``--system-site-packages``: torch, numpy … are not
downloaded again) and the wheel is installed with ``--no-deps --no-index``: no network. The
checkout's own editable install is on that path too, so the test asserts that what ran came
from the venv. Runs from a temporary working directory with no ``PYTHONPATH``.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _source_files() -> list[str]:
    """Tracked and untracked-but-not-ignored files (what a clone plus local edits holds)."""
    out = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [f for f in out.splitlines() if (ROOT / f).is_file()]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The project's wheel, built from a copy of the source (the checkout stays clean)."""
    if shutil.which("git") is None:
        pytest.skip("git is needed to list the source files")
    src = tmp_path_factory.mktemp("src")
    for f in _source_files():
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, src / f)
    dist = tmp_path_factory.mktemp("dist")
    p = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                        "--no-index", "-q", "-w", str(dist), str(src)],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    (whl,) = dist.glob("kestrel-*.whl")
    return whl


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    v = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(v)],
                   check=True, timeout=60)
    p = subprocess.run([str(v / "bin" / "python"), "-m", "pip", "install", "-q", "--no-deps",
                        "--no-index", str(wheel)], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stdout + p.stderr
    return v


def _env() -> dict:
    return {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME")}


def test_the_wheel_holds_the_missions_configs_worlds_and_weights(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for folder in ("mission/missions", "mission/configs", "sim_bridge/worlds"):
        for f in (ROOT / folder).glob("*.toml"):
            assert f"{folder}/{f.name}" in names, f"{folder}/{f.name} not in the wheel"
    assert "agent/perception/weights/person_detector.pt" in names
    tops = {n.split("/")[0] for n in names if n.endswith("/__init__.py")}
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"]["find"]["include"]
    assert tops == {pat.rstrip("*") for pat in declared}
    assert any(n.endswith(".dist-info/licenses/LICENSE") or n.endswith("/LICENSE")
               for n in names), "no LICENSE in the wheel"


@pytest.mark.timeout(120)
def test_a_fresh_venv_runs_kestrel_and_finds_the_quickstart(venv, tmp_path):
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    kestrel = venv / "bin" / "kestrel"
    assert kestrel.exists(), "the wheel installed no `kestrel` script"
    p = subprocess.run([str(kestrel), "train", "--help"], cwd=cwd, env=_env(),
                       capture_output=True, text=True, timeout=90)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "--mission" in p.stdout
    # what a bare `kestrel train` does before it starts anything: its config from the
    # default mission, looked up in the installed package
    code = (
        "import argparse, json, mission, mission.mission_file as mf, mission.train as t\n"
        "p = argparse.ArgumentParser(); t.add_arguments(p)\n"
        "cfg = t.resolve_config(p.parse_args([]))\n"
        "print(json.dumps({'pkg': mission.__file__, 'path': str(mf.find_mission(t.DEFAULT_MISSION)),"
        " 'world': cfg.kestrel.world, 'steps': cfg.total_steps,"
        " 'shipped': sorted(p.stem for p in mf.MISSIONS_DIR.glob('*.toml')),"
        " 'configs': sorted(p.name for p in (mf.MISSIONS_DIR.parent / 'configs').glob('*'))}))\n")
    p = subprocess.run([str(venv / "bin" / "python"), "-c", code], cwd=cwd, env=_env(),
                       capture_output=True, text=True, timeout=90)
    assert p.returncode == 0, p.stdout + p.stderr
    got = json.loads(p.stdout.strip().splitlines()[-1])
    assert Path(got["pkg"]).is_relative_to(venv), got  # the installed copy, not the checkout
    assert Path(got["path"]).is_relative_to(venv) and got["path"].endswith("quickstart.toml")
    quick = tomllib.loads((ROOT / "mission" / "missions" / "quickstart.toml").read_text())
    assert got["world"] == quick["train"]["kestrel"]["world"]
    assert set(got["shipped"]) == {f.stem for f in (ROOT / "mission" / "missions").glob("*.toml")}
    assert "cartpole.toml" in got["configs"]
    assert not list(cwd.iterdir()), "the lookup wrote into the working directory"
