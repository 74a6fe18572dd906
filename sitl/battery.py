"""Battery model for the ground-station telemetry (SYS_STATUS, BATTERY_STATUS): a LiPo pack
drained by the rotors' power. Functional core; it never acts on the flight (the paper's
vehicle has no battery limits), it only makes the reported numbers true to the flight.

    P_mech = sum_i k_M omega_i^3            (rotor drag torque k_M omega^2 times omega)
    I = (P_mech / efficiency + P_avionics) / V
    SoC' = -I / capacity;   V = n_cells (OCV(SoC) - R_cell I)

OCV: a typical LiPo cell's open-circuit voltage against state of charge (piecewise linear,
4.20 V full, 3.27 V empty). Defaults: 4S 5000 mAh, which hovers the 1.5 kg Firefly
(~130 W mechanical) for about 20 minutes.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

# (state of charge, cell open-circuit voltage V)
OCV_TABLE = (
    (0.0, 3.27), (0.05, 3.50), (0.10, 3.61), (0.20, 3.69), (0.30, 3.74), (0.40, 3.77),
    (0.50, 3.80), (0.60, 3.84), (0.70, 3.90), (0.80, 3.98), (0.90, 4.08), (1.0, 4.20),
)  # fmt: skip
_SOC = [s for s, _ in OCV_TABLE]


def cell_ocv_v(soc: float) -> float:
    """Open-circuit voltage of one cell at state of charge `soc` (clipped to 0..1)."""
    soc = min(1.0, max(0.0, soc))
    k = min(len(_SOC) - 1, max(1, bisect.bisect_left(_SOC, soc)))
    (s0, v0), (s1, v1) = OCV_TABLE[k - 1], OCV_TABLE[k]
    return v0 + (v1 - v0) * (soc - s0) / (s1 - s0)


@dataclass
class BatteryConfig:
    cells: int = 4
    capacity_mah: float = 5000.0
    cell_resistance_ohm: float = 0.008
    efficiency: float = 0.7  # motor + ESC + propeller losses beyond the rotor drag torque
    avionics_w: float = 5.0
    initial_soc: float = 1.0


class Battery:
    """State of one pack; `step(omega_rad_s, k_M_N_m_s2, dt_s)` drains it."""

    def __init__(self, config: BatteryConfig | None = None) -> None:
        self.cfg = c = config or BatteryConfig()
        self.soc = float(c.initial_soc)
        self.current_a = 0.0
        self.consumed_mah = 0.0
        self.energy_j = 0.0
        self.voltage_v = c.cells * cell_ocv_v(self.soc)

    def power_w(self, omega_rad_s, k_M_N_m_s2: float) -> float:
        """Electrical power drawn at rotor speeds `omega_rad_s` (rad/s)."""
        mech = sum(k_M_N_m_s2 * w * w * w for w in omega_rad_s if math.isfinite(w) and w > 0)
        return mech / self.cfg.efficiency + self.cfg.avionics_w

    def step(self, omega_rad_s, k_M_N_m_s2: float, dt_s: float) -> None:
        c = self.cfg
        p = self.power_w(omega_rad_s, k_M_N_m_s2)
        ocv = c.cells * cell_ocv_v(self.soc)
        r = c.cells * c.cell_resistance_ohm
        # V = ocv - r I and P = V I  ->  r I^2 - ocv I + P = 0 (the smaller root)
        disc = ocv * ocv - 4.0 * r * p
        i = (ocv - math.sqrt(disc)) / (2.0 * r) if disc > 0 else ocv / (2.0 * r)
        self.current_a = i
        self.voltage_v = ocv - r * i
        self.consumed_mah += i * dt_s / 3.6
        self.energy_j += p * dt_s
        self.soc = max(0.0, self.soc - i * dt_s / (c.capacity_mah * 3.6))

    @property
    def remaining_pct(self) -> int:
        return int(round(100.0 * self.soc))

    @property
    def cell_voltage_v(self) -> float:
        return self.voltage_v / self.cfg.cells

    def time_remaining_s(self) -> int:
        """At the present current; 0 when not drawing (unknown, as BATTERY_STATUS says)."""
        if self.current_a <= 0.1:
            return 0
        return int(self.soc * self.cfg.capacity_mah * 3.6 / self.current_a)
