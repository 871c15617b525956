"""The link's health as the env and the commands report it: ``LinkHealth.counters()`` (the
names of ``agent.link.health.LINK_COUNTERS``), read from a link or from an env's link, and
summed over the links of a run."""
from __future__ import annotations

LINK_GAUGES = ("link_lost", "heartbeat_age_s")
"""What ``info["link"]`` adds to the counters: the link's state at that moment (not summed):
``link_lost`` (bool: nothing from the autopilot for ``heartbeat_timeout_s``) and
``heartbeat_age_s`` (seconds since the autopilot's last packet; inf before the first)."""


def _health(link):
    try:
        return link.health()
    except Exception:  # noqa: BLE001 - no link, or a closed one: no health
        return None


def link_info(link) -> dict:
    """``info["link"]``: the counters of ``link`` and its :data:`LINK_GAUGES` ({} when the
    link cannot report)."""
    h = _health(link) if link is not None else None
    if h is None:
        return {}
    return {"link_lost": bool(h.link_lost), "heartbeat_age_s": float(h.heartbeat_age_s),
            **h.counters()}


def env_link_counters(env) -> dict[str, int]:
    """The counters of the link of ``env`` (through its wrappers: ``env.unwrapped.link``);
    {} for an env without a link, or with a closed one."""
    link = getattr(getattr(env, "unwrapped", env), "link", None)
    h = _health(link) if link is not None else None
    return h.counters() if h is not None else {}


def add_counters(total: dict[str, int], counters: dict[str, int]) -> dict[str, int]:
    """Add ``counters`` into ``total`` (in place; the run's totals over several links)."""
    for k, v in counters.items():
        total[k] = total.get(k, 0) + v
    return total
