"""Run checks in order against a connected vehicle, each within its time limit.

A check passes by returning, fails by :class:`~mission.check.registry.CheckFailed` (or by
running past its limit: :class:`~mission.check.link.CheckTimeout`, reported with what arrived
meanwhile), and is skipped by :class:`~mission.check.registry.CheckSkipped`, by needing
``--fly``, or by needing streamed telemetry on a lockstep simulator. An exception from a
check's own code is a failure too, named as such. After the flight group, the vehicle is
landed and disarmed whatever state it was left in.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from mission.check.facts import Facts
from mission.check.link import CheckTimeout, Seen, VehicleLink
from mission.check.registry import (
    Check,
    CheckContext,
    CheckFailed,
    CheckResult,
    CheckSkipped,
    Group,
    Outcome,
)

CLEANUP_S = 90.0
"""Wall seconds the post-flight landing may take."""


@dataclass
class RunOptions:
    """What the command line asked for."""

    fly: bool = False
    """Run destructive checks (arm, take off, offboard, land)."""
    signing_key: bytes | None = None
    """MAVLink 2 signing key (32 bytes), or None."""
    timeout_s: float | None = None
    """Every check's time limit, wall s; None: each check's own."""


def _skip_reason(check: Check, ctx: CheckContext, options: RunOptions) -> str | None:
    if check.destructive and not options.fly:
        return "destructive: runs only with --fly"
    if check.streaming:
        from mavlink_contract.clock import ClockMode

        if ctx.facts.clock_mode() is ClockMode.LOCKSTEP:
            return "lockstep simulator: telemetry comes only in step replies (run it --clock realtime)"
    return None


def run_one(check: Check, link: VehicleLink, facts: Facts, options: RunOptions) -> CheckResult:
    """Run ``check`` within its limit; its result."""
    ctx = CheckContext(link, facts, fly=options.fly, signing_key=options.signing_key)
    limit = options.timeout_s if options.timeout_s is not None else check.timeout_s
    t0 = link.clock()
    link.seen = Seen()
    link.deadline = t0 + limit
    outcome = Outcome.PASSED
    detail = ""
    try:
        reason = _skip_reason(check, ctx, options)
        if reason is not None:
            raise CheckSkipped(reason)
        check.func(ctx)
    except CheckSkipped as exc:
        outcome, detail = Outcome.SKIPPED, f"skipped: {exc}"
    except CheckFailed as exc:
        outcome, detail = Outcome.FAILED, str(exc)
    except CheckTimeout:
        outcome = Outcome.FAILED
        detail = f"timed out after {limit:g} s; {link.seen.summary()}"
    except Exception as exc:  # noqa: BLE001 - a check's own error is reported, the run goes on
        outcome, detail = Outcome.FAILED, f"check error {type(exc).__name__}: {exc}"
    finally:
        link.deadline = float("inf")
    notes = "; ".join(ctx.notes)
    if outcome is Outcome.SKIPPED:
        seen = detail
    elif outcome is Outcome.FAILED:
        seen = f"{detail} — {notes}" if notes else detail
    else:
        seen = notes
    return CheckResult(check.name, check.group.value, check.description, outcome, check.expected,
                       seen, link.clock() - t0)


def _cleanup_flight(link: VehicleLink, facts: Facts) -> str | None:
    """Land and disarm after the flight group; an error text if that failed."""
    from mission.check import flight

    ctx = CheckContext(link, facts, fly=True)
    link.deadline = link.clock() + CLEANUP_S
    try:
        flight.land_and_disarm(ctx)
    except (CheckFailed, CheckTimeout) as exc:
        return f"post-flight landing failed: {exc or 'timed out'}"
    finally:
        link.deadline = float("inf")
        link.setpoint = None
    return None


def run_checks(link: VehicleLink, checks: list[Check], options: RunOptions,
               progress: Callable[[CheckResult], None] | None = None) -> tuple[list[CheckResult], list[str]]:
    """Every check in ``checks`` in order; (results, warnings)."""
    facts = Facts(link)
    results: list[CheckResult] = []
    warnings: list[str] = []
    flew = False
    for i, check in enumerate(checks):
        result = run_one(check, link, facts, options)
        results.append(result)
        if progress is not None:
            progress(result)
        flew = flew or (check.group is Group.FLIGHT and result.outcome is not Outcome.SKIPPED)
        last_flight = check.group is Group.FLIGHT and (
            i + 1 == len(checks) or checks[i + 1].group is not Group.FLIGHT)
        if flew and last_flight:
            problem = _cleanup_flight(link, facts)
            if problem:
                warnings.append(problem)
            flew = False
    return results, warnings
