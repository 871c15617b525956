"""The flight battery of the simulated vehicle: a 4S LiPo discharged by armed time.

Part of the simulation (:class:`sim_bridge.simulation.Simulation` owns one and updates it every
control period); SYS_STATUS and BATTERY_STATUS report it.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Battery"]


@dataclass
class Battery:
    """A 4S LiPo discharged by flight time (for BATTERY_STATUS and SYS_STATUS)."""

    capacity_mah: float = 5000.0
    """Capacity, mAh."""
    hover_current_a: float = 12.0
    """Current drawn while armed, A."""
    consumed_mah: float = 0.0
    """Charge used so far, mAh."""

    def update(self, dt_s: float, armed: bool) -> None:
        """``dt_s`` simulated seconds passed, armed (drawing current) or not."""
        if armed:
            self.consumed_mah += self.hover_current_a * dt_s / 3.6

    @property
    def remaining(self) -> float:
        """State of charge, 0…1."""
        return max(0.0, 1.0 - self.consumed_mah / self.capacity_mah)

    @property
    def voltage_v(self) -> float:
        """Pack voltage, V (3.5…4.2 V per cell by the state of charge)."""
        return 4 * (3.5 + 0.7 * self.remaining)
