"""LICENSE matches pyproject's licence; CITATION.cff cites Kestrel and the paper it implements."""
from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_license_file_is_the_mit_licence_pyproject_names():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "MIT" and project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "The Kestrel authors" in text
    assert "THE SOFTWARE IS PROVIDED \"AS IS\"" in text


def test_citation_cff_names_the_software_and_the_paper():
    yaml = pytest.importorskip("yaml")
    c = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert c["cff-version"] == "1.2.0" and c["type"] == "software"
    assert {"message", "title", "authors"} <= set(c)  # CFF 1.2.0's required keys
    assert c["version"] == project["version"] and c["license"] == project["license"]
    paper = c["preferred-citation"]
    assert paper["title"] == ("A Vision Based Deep Reinforcement Learning Algorithm for UAV "
                              "Obstacle Avoidance")
    assert [a["family-names"] for a in paper["authors"]] == [
        "Roghair", "Ko", "Niaraki Asli", "Jannesari"]
    assert paper["year"] == 2021
    assert any(i["value"] == "arXiv:2103.06403" for i in paper["identifiers"])
