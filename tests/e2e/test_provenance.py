"""mission.provenance: commit, versions, machine and cost — and no crash without git."""
from __future__ import annotations

import json
import os
import subprocess
import time

from mission import provenance as prov


def test_provenance_here():
    t0, c0 = time.time(), time.process_time()
    sum(i * i for i in range(200_000))  # some CPU time
    p = prov.provenance(t0, c0)
    json.dumps(p, allow_nan=False)  # JSON-safe
    assert p["python"].count(".") == 2
    assert set(p["libraries"]) == set(prov.LIBRARIES)
    assert p["libraries"]["numpy"] and p["libraries"]["kestrel"]
    assert p["cpu_count"] == os.cpu_count() and p["cpu_affinity"] == len(os.sched_getaffinity(0))
    assert p["cpu_model"]
    assert p["device"]["name"] is not None and isinstance(p["device"]["torch_cuda_available"],
                                                          bool)
    assert p["hostname"]
    assert p["wall_s"] >= 0 and p["cpu_s"] > 0 and p["children_cpu_s"] >= 0
    assert p["started_utc"].endswith("+00:00") and p["started_utc"] <= p["recorded_utc"]
    head = subprocess.run(["git", "-C", str(prov.REPO_ROOT), "rev-parse", "HEAD"],
                          capture_output=True, text=True)
    if head.returncode == 0:
        assert p["git_commit"] == head.stdout.strip() and isinstance(p["git_dirty"], bool)


def test_no_repository_no_git_no_crash(tmp_path, monkeypatch):
    assert prov.git_state(tmp_path) == {"commit": None, "dirty": None}
    p = prov.provenance(time.time(), time.process_time(), repo=tmp_path)
    assert p["git_commit"] is None and p["git_dirty"] is None
    monkeypatch.setenv("PATH", str(tmp_path))  # no git executable at all
    assert prov.git_state() == {"commit": None, "dirty": None}


def test_git_commit_and_dirty_of_a_fresh_repository(tmp_path):
    env = dict(os.environ, GIT_AUTHOR_NAME="t", GIT_AUTHOR_EMAIL="t@t", GIT_COMMITTER_NAME="t",
               GIT_COMMITTER_EMAIL="t@t")
    run = lambda *a: subprocess.run(["git", "-C", str(tmp_path), *a], check=True, env=env,  # noqa: E731
                                    capture_output=True, text=True).stdout
    run("init", "-q")
    (tmp_path / "f").write_text("1")
    run("add", "f")
    run("commit", "-qm", "x")
    head = run("rev-parse", "HEAD").strip()
    assert prov.git_state(tmp_path) == {"commit": head, "dirty": False}
    (tmp_path / "untracked").write_text("u")
    assert prov.git_state(tmp_path)["dirty"] is False
    (tmp_path / "f").write_text("2")
    assert prov.git_state(tmp_path) == {"commit": head, "dirty": True}


def test_cpu_model_falls_back(tmp_path, monkeypatch):
    f = tmp_path / "cpuinfo"
    f.write_text("processor\t: 0\nmodel name\t: Test CPU 9000\n")
    assert prov.cpu_model(f) == "Test CPU 9000"
    monkeypatch.setattr(prov.platform, "processor", lambda: "x86_64")
    assert prov.cpu_model(tmp_path / "absent") == "x86_64"
    monkeypatch.setattr(prov.platform, "processor", lambda: "")
    assert prov.cpu_model(tmp_path / "absent") is None


def test_missing_library_is_none():
    assert prov.library_versions(("numpy", "no-such-distribution-kestrel")) == {
        "numpy": prov.library_versions(("numpy",))["numpy"], "no-such-distribution-kestrel": None}
