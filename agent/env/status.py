"""How an episode of ``KestrelAvoidEnv`` ended (``info['status']``)."""
from __future__ import annotations

import enum


class EpisodeStatus(enum.Enum):
    """Episode status; every ``info`` carries one, the last step's says why it ended."""

    RUNNING = "running"  #: episode goes on
    COLLISION = "collision"  #: the bridge reported COLLISION (terminated, reward −10)
    TIME_LIMIT = "time_limit"  #: ``max_steps`` reached (truncated)
    LINK_LOST = "link_lost"  #: no end-of-step marker / heartbeat in time (truncated)
    OUT_OF_BOUNDS = "out_of_bounds"  #: beyond the geofence or the altitude ceiling (terminated)
    MODE_LOST = "mode_lost"  #: the autopilot left OFFBOARD (failsafe, pilot) (truncated)
    BRIDGE_RESTARTED = "bridge_restarted"  #: (mission level) the bridge crashed and was restarted

    @property
    def terminal(self) -> bool:
        """True for a true MDP terminal state (no bootstrapping from the next state)."""
        return self in (EpisodeStatus.COLLISION, EpisodeStatus.OUT_OF_BOUNDS)

    @property
    def ended(self) -> bool:
        return self is not EpisodeStatus.RUNNING
