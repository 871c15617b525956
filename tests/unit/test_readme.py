"""The README stays short and true: the two first commands as they are, the CPU-torch line,
its Stable-Baselines3 snippet is the example the tests run, and every relative link in it and
in the docs it points to leads to a file."""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"


def test_the_readme_is_short():
    assert len(README.read_text().splitlines()) <= 170


def test_the_first_commands_are_as_they_were():
    text = README.read_text()
    assert "pip install torch==2.13.0 && pip install -e . && kestrel train\n" in text
    assert 'pip install torch==2.13.0 && pip install -e ".[dev]" && python -m pytest -q\n' in text
    cpu = "pip install torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu"
    assert cpu in text
    assert "python3 -m venv" in text and "Python ≥ 3.11" in text and "Linux" in text


def _python_blocks(text: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", text, flags=re.S)


def test_the_sb3_snippet_is_the_example_the_tests_run():
    (snippet,) = [b for b in _python_blocks(README.read_text()) if "stable_baselines3" in b]
    example = (ROOT / "examples" / "sb3_dqn.py").read_text().splitlines()
    for line in snippet.splitlines():
        if line.strip() and not line.startswith("steps ="):
            assert line in example, f"README line not in examples/sb3_dqn.py: {line!r}"


def _links(md: Path) -> list[str]:
    return [t for t in re.findall(r"\]\(([^)\s]+)\)", md.read_text())
            if not re.match(r"[a-z]+:", t) and not t.startswith("#")]


def test_every_relative_link_leads_to_a_file():
    docs = [README, ROOT / "docs" / "usage.md", ROOT / "docs" / "results.md"]
    for md in docs:
        for target in _links(md):
            path = (md.parent / target.split("#")[0]).resolve()
            assert path.exists(), f"{md.relative_to(ROOT)}: {target} does not exist"


def test_the_evidence_names_its_runs_and_says_what_it_shows():
    import re
    text = (ROOT / "docs" / "results.md").read_text()
    assert re.search(r"\*\*What the evidence says \(\d{4}-\d{2}-\d{2}, [^)]+\)\.\*\*", text)
    links = re.findall(r"\]\((results/[^)]+)\)", text)
    assert len(links) >= 4
    for link in links:  # every claim's run directory is in the repository
        assert (ROOT / "docs" / link).exists(), link
    assert "guidance does **not** beat ε-greedy" in text  # what it shows, said plainly
    assert "docs/results.md" in README.read_text()
