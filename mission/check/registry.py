"""The checks' registry, their context and their outcomes.

A check is a small function ``f(ctx: CheckContext) -> None`` registered with :func:`check`:
its name is the function's, its description the first line of its docstring (which also says
which MAVLink/PX4 rule it verifies). It records what it saw with :meth:`CheckContext.saw`,
fails with :meth:`CheckContext.require` / :meth:`CheckContext.fail`, skips with
:meth:`CheckContext.skip`; returning normally is a pass.
"""

from __future__ import annotations

import enum
import inspect
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from mission.check.facts import Facts
    from mission.check.link import VehicleLink


class Group(enum.Enum):
    """Check groups, in the order they run."""

    IDENTITY = "identity"
    PARAMS = "parameters"
    COMMANDS = "commands"
    INTERVALS = "intervals"
    CAMERA = "camera"
    SIGNING = "signing"
    KESTREL = "kestrel"
    FLIGHT = "flight"


class Outcome(enum.Enum):
    """What a check came to."""

    PASSED = "pass"
    FAILED = "fail"
    SKIPPED = "skipped"


class CheckFailed(Exception):
    """The vehicle did not do what the check expects (the message says what it did)."""


class CheckSkipped(Exception):
    """The check does not apply to this vehicle or run (the message says why)."""


@dataclass(frozen=True)
class Check:
    """One registered check."""

    name: str
    """Unique name (``--only NAME``)."""
    group: Group
    """Its group (``--only GROUP`` selects all of a group)."""
    func: Callable[[CheckContext], None]
    """The check itself."""
    expected: str
    """What a conforming vehicle does, in a line (the table's "expected" column)."""
    timeout_s: float
    """Its own time limit, wall s (``--timeout-s`` replaces it)."""
    destructive: bool = False
    """It arms or flies the vehicle: runs only with ``--fly``."""
    streaming: bool = False
    """It needs telemetry streamed in real time (skipped on a lockstep simulator)."""

    @property
    def description(self) -> str:
        """The first paragraph of the check's docstring, on one line."""
        doc = inspect.getdoc(self.func) or ""
        return " ".join(doc.split("\n\n")[0].split()) or self.name


@dataclass
class CheckResult:
    """A check's outcome, as reported."""

    name: str
    group: str
    description: str
    outcome: Outcome
    expected: str
    seen: str
    """What was observed (for a failure: what was seen instead; for a skip: the reason)."""
    duration_s: float
    """Wall seconds it took."""

    def as_dict(self) -> dict[str, object]:
        return {"name": self.name, "group": self.group, "description": self.description,
                "outcome": self.outcome.value, "expected": self.expected, "seen": self.seen,
                "duration_s": round(self.duration_s, 3)}


@dataclass
class CheckContext:
    """What a check works with: the link, the shared facts, the run's options, its notes."""

    link: VehicleLink
    facts: Facts
    fly: bool = False
    """Destructive checks allowed (``--fly``)."""
    signing_key: bytes | None = None
    """The ``--signing-key`` (32 bytes), or None."""
    notes: list[str] = field(default_factory=list)
    """What the check saw, in order (joined for the report)."""

    def saw(self, text: str) -> None:
        """Record an observation (shown in the "seen" column)."""
        self.notes.append(text)

    def require(self, condition: bool, failure: str) -> None:
        """Fail with ``failure`` unless ``condition``."""
        if not condition:
            raise CheckFailed(failure)

    def fail(self, failure: str) -> None:
        raise CheckFailed(failure)

    def skip(self, reason: str) -> None:
        raise CheckSkipped(reason)


REGISTRY: dict[str, Check] = {}
"""Every check, by name, in registration (= run) order within its group."""


def check(group: Group, expected: str, *, timeout_s: float = 15.0, destructive: bool = False,
          streaming: bool = False) -> Callable:
    """Register the decorated function as a check named after it."""

    def register(func: Callable[[CheckContext], None]) -> Callable[[CheckContext], None]:
        name = func.__name__
        if name in REGISTRY:
            raise ValueError(f"check {name!r} registered twice")
        REGISTRY[name] = Check(name, group, func, expected, timeout_s, destructive, streaming)
        return func

    return register


def all_checks() -> list[Check]:
    """Every check (all check modules imported), in run order: by group, then registration."""
    from mission.check import (  # noqa: F401 - importing registers the checks
        checks_camera,
        checks_commands,
        checks_flight,
        checks_identity,
        checks_intervals,
        checks_kestrel,
        checks_params,
        checks_signing,
    )
    order = list(Group)
    return sorted(REGISTRY.values(), key=lambda c: order.index(c.group))


class SelectionError(ValueError):
    """``--only`` named something that is neither a check nor a group."""


def select(names: list[str] | None) -> list[Check]:
    """The checks ``--only`` names (check names or group names, comma-separated or repeated),
    in run order; all of them when ``names`` is empty."""
    checks = all_checks()
    if not names:
        return checks
    wanted: set[str] = set()
    groups = {g.value: g for g in Group}
    for item in names:
        for name in filter(None, (n.strip() for n in item.split(","))):
            if name in REGISTRY:
                wanted.add(name)
            elif name in groups:
                wanted.update(c.name for c in checks if c.group is groups[name])
            else:
                raise SelectionError(f"--only {name!r}: no such check or group "
                                     "(kestrel check --list shows them)")
    return [c for c in checks if c.name in wanted]
