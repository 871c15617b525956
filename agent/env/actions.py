"""The 10 discrete actions (paper, 'Training Setup'): explicit body-frame setpoints.

Frames: body FRD as the bridge/PX4 interpret ``BODY_OFFSET_NED`` velocities — x forward,
y right, z down, rotated by the current yaw only; yaw rate rad/s, positive = clockwise seen
from above (turn right). See docs/env.md for the table and the reasons.
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from agent.link import VelocitySetpoint

FAST_M_S = 1.2
"""Fast forward speed (m/s), paper."""
SLOW_M_S = 0.6
"""Slow forward speed (m/s), paper."""
TURN_RATE_RAD_S = math.pi / 6
"""Turn rate (rad/s), paper."""
TURN_ANGLE_RAD = math.pi / 6
"""Angle of a vertical 'turn' (up/down): the velocity vector is tilted this much (rad)."""


class ActionTable(enum.Enum):
    """Reading of the paper's 'turn in any forward facing direction' actions."""

    SLOW_TURNS = "slow_turns"
    """Turns fly forward at the slow speed (0.6 m/s) while yawing/climbing (default)."""
    FAST_TURNS = "fast_turns"
    """Turns fly forward at the fast speed (1.2 m/s) while yawing/climbing."""


@dataclass(frozen=True)
class Action:
    """One discrete action: a name and its body-frame setpoint."""

    name: str
    forward_m_s: float
    down_m_s: float  #: + down (NED/FRD): climbing is negative
    yaw_rate_rad_s: float  #: + = turn right (clockwise from above)

    def setpoint(self) -> VelocitySetpoint:
        """The link setpoint (BODY_OFFSET_NED, velocity + yaw rate)."""
        return VelocitySetpoint.body(self.forward_m_s, 0.0, self.down_m_s, self.yaw_rate_rad_s)


_TURNS = (  # (name, vertical sign: -1 up / +1 down / 0, yaw sign: -1 left / +1 right / 0)
    ("yaw_left", 0, -1), ("yaw_right", 0, +1), ("up", -1, 0), ("down", +1, 0),
    ("up_left", -1, -1), ("up_right", -1, +1), ("down_left", +1, -1), ("down_right", +1, +1),
)


def action_table(kind: ActionTable = ActionTable.SLOW_TURNS) -> tuple[Action, ...]:
    """The 10 actions for ``kind``: 0 fast forward, 1 slow forward, 2..9 the eight turns."""
    kind = ActionTable(kind)
    v_turn = SLOW_M_S if kind is ActionTable.SLOW_TURNS else FAST_M_S
    acts = [Action("forward_fast", FAST_M_S, 0.0, 0.0),
            Action("forward_slow", SLOW_M_S, 0.0, 0.0)]
    for name, vz_sign, yaw_sign in _TURNS:
        if vz_sign:  # tilt the velocity vector by TURN_ANGLE_RAD, keep the speed v_turn
            fwd = v_turn * math.cos(TURN_ANGLE_RAD)
            down = vz_sign * v_turn * math.sin(TURN_ANGLE_RAD)
        else:
            fwd, down = v_turn, 0.0
        acts.append(Action(name, fwd, down, yaw_sign * TURN_RATE_RAD_S))
    return tuple(acts)


def action_index(name: str, table: tuple[Action, ...] | None = None) -> int:
    """Index of the action called ``name`` in ``table`` (default table)."""
    table = table or action_table()
    for i, a in enumerate(table):
        if a.name == name:
            return i
    raise KeyError(name)
