"""Reports of a check run: a table on the terminal, JSON and JUnit XML files.

JUnit follows the common Jenkins/GitLab schema: one ``<testsuite>`` with a ``<testcase>`` per
check (``classname`` ``kestrel.check.GROUP``), ``<failure>`` for a failed check, ``<skipped>``
for a skipped one; written with the standard library's ``xml.etree``.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from mission.check.registry import CheckResult, Outcome

EXIT_OK = 0
"""Nothing failed."""
EXIT_FAILED = 1
"""At least one check failed."""
EXIT_USAGE = 2
"""Bad arguments, or no vehicle answered."""


@dataclass
class RunReport:
    """Everything a run produced."""

    url: str
    """The connection string used."""
    vehicle: dict[str, object]
    """Who answered: sysid, compid, autopilot, type."""
    results: list[CheckResult]
    warnings: list[str] = field(default_factory=list)
    """Problems outside any check (the post-flight landing)."""
    wall_s: float = 0.0

    @property
    def counts(self) -> dict[str, int]:
        c = Counter(r.outcome for r in self.results)
        return {o.value: c.get(o, 0) for o in Outcome}

    @property
    def exit_code(self) -> int:
        failed = any(r.outcome is Outcome.FAILED for r in self.results)
        return EXIT_FAILED if failed or self.warnings else EXIT_OK

    def as_dict(self) -> dict[str, object]:
        return {"tool": "kestrel check", "connect": self.url, "vehicle": self.vehicle,
                "summary": self.counts, "exit_code": self.exit_code,
                "warnings": self.warnings, "wall_s": round(self.wall_s, 2),
                "checks": [r.as_dict() for r in self.results]}


def write_json(report: RunReport, path: str | Path) -> None:
    Path(path).write_text(json.dumps(report.as_dict(), indent=2) + "\n")


def write_junit(report: RunReport, path: str | Path) -> None:
    counts = report.counts
    suite = ET.Element("testsuite", name="kestrel check",
                       tests=str(len(report.results) + len(report.warnings)),
                       failures=str(counts[Outcome.FAILED.value] + len(report.warnings)), errors="0",
                       skipped=str(counts[Outcome.SKIPPED.value]), time=f"{report.wall_s:.3f}")
    props = ET.SubElement(suite, "properties")
    ET.SubElement(props, "property", name="connect", value=report.url)
    for key, value in report.vehicle.items():
        ET.SubElement(props, "property", name=f"vehicle.{key}", value=str(value))
    for r in report.results:
        case = ET.SubElement(suite, "testcase", classname=f"kestrel.check.{r.group}", name=r.name,
                             time=f"{r.duration_s:.3f}")
        if r.outcome is Outcome.FAILED:
            failure = ET.SubElement(case, "failure", message=r.seen[:500])
            failure.text = f"expected: {r.expected}\nseen: {r.seen}"
        elif r.outcome is Outcome.SKIPPED:
            ET.SubElement(case, "skipped", message=r.seen)
        out = ET.SubElement(case, "system-out")
        out.text = f"{r.description}\nexpected: {r.expected}\nseen: {r.seen}"
    for warning in report.warnings:
        case = ET.SubElement(suite, "testcase", classname="kestrel.check.run", name="cleanup")
        ET.SubElement(case, "failure", message=warning)
    root = ET.Element("testsuites", name="kestrel check", tests=suite.get("tests"),
                      failures=suite.get("failures"), errors="0", skipped=suite.get("skipped"),
                      time=suite.get("time"))
    root.append(suite)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)


_MARK = {Outcome.PASSED: "PASS", Outcome.FAILED: "FAIL", Outcome.SKIPPED: "SKIP"}
_STYLE = {Outcome.PASSED: "green", Outcome.FAILED: "bold red", Outcome.SKIPPED: "yellow"}


def summary_line(report: RunReport) -> str:
    c = report.counts
    return (f"kestrel check: {c['pass']} passed, {c['fail']} failed, {c['skipped']} skipped "
            f"in {report.wall_s:.1f} s against {report.url} ({report.vehicle.get('autopilot')})")


def print_table(report: RunReport, *, plain: bool = False, quiet: bool = False) -> None:
    """The results table: rich when installed (and not ``plain``), else fixed-width text;
    ``quiet``: only the failed checks and the summary line. What the vehicle said (a
    STATUSTEXT in ``seen``, a URL) is printed as it is, never read as rich markup."""
    if quiet:
        failed = [r for r in report.results if r.outcome is Outcome.FAILED]
        for r in failed:
            print(f"FAIL  {r.group}/{r.name}: expected {r.expected}; seen {r.seen}")
        for warning in report.warnings:
            print(warning)
        print(summary_line(report))
        return
    try:
        if plain:
            raise ImportError
        from rich.console import Console
        from rich.table import Table
        from rich.text import Text
    except ImportError:
        print(plain_table(report))
        return
    table = Table(title=Text(f"kestrel check — {report.url}"), show_lines=False)
    for col in ("check", "expected", "seen", "result"):
        table.add_column(col, overflow="fold")
    for r in report.results:
        table.add_row(Text(r.name), Text(r.expected), Text(r.seen),
                      Text(_MARK[r.outcome], style=_STYLE[r.outcome]))
    console = Console()
    console.print(table)
    for warning in report.warnings:
        console.print(Text(warning, style="bold red"))
    console.print(Text(summary_line(report)))


def plain_table(report: RunReport, width: int = 60) -> str:
    """The table as text: check, result, expected / seen on their own lines."""
    lines = [f"kestrel check — {report.url}"]
    for r in report.results:
        lines.append(f"{_MARK[r.outcome]:4}  {r.group}/{r.name}")
        lines.append(f"      expected: {r.expected}")
        lines.append(f"      seen:     {r.seen}")
    lines += report.warnings
    lines.append(summary_line(report))
    return "\n".join(lines)
