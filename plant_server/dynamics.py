"""The vehicle model: 3-DOF point-mass flight plus 1-DOF roll, integrated with a fixed step.

Equations (thesis ch. 2 and 4; flat earth, velocity frame, zero angle of attack)::

    dV/dt     = (T - D) / m - g sin(gamma)          D = qbar S CD(M),  qbar = rho V^2 / 2
    dgamma/dt = -(g / V) cos(gamma)                 (held at the launch angle on the rail)
    dx/dt     = V cos(gamma),   dh/dt = V sin(gamma)
    dp/dt     = qbar / I1 * ( -(l^2 S_stab / (2 V)) Clp p + sign * l_a S_a Cl_da delta + e )
    dphi/dt   = p
    T         = T_sl(t) + (P_sl - P(h)) A_exit      (back-pressure correction, while burning)
    I1        = m r^2 / 2                           (homogeneous cylinder, updated with mass)

``Clp = (Cl_alpha + Cd0) Cr / (24 S_stab) (1 + 3 lambda)`` is positive; the minus sign in the
roll equation makes the damping moment oppose p. ``qbar / (2V)`` is written ``rho V / 4`` so the
term stays finite on the pad.

The plant owns simulated time, as ArduPilot's vehicles do: ``advance(fin, steps)`` integrates a
whole number of fixed steps (classical RK4, in ``kernel.py``) and nothing here reads a clock.
Pacing against the wall clock, and waiting for the flight software, are the node's business.
"""

from __future__ import annotations

import math

import numpy as np

from bridge.contract import ImuSample, VehicleTruth
from bridge.scenario import Roll, Scenario

from . import kernel as kn
from .aero import read_drag_table
from .atmosphere import _BASES
from .motor import read_eng

G = kn.G


class Plant:
    """The vehicle of a scenario. Not thread-safe; one owner steps it."""

    def __init__(self, sc: Scenario):
        self.sc = sc
        v, r, m = sc.vehicle, sc.roll, sc.motor
        self.curve = read_eng(m.thrust_curve)
        drag = read_drag_table(sc.aero.drag_table)
        self.step_ns = sc.timing.physics_step_ns
        k = np.zeros(kn.N_PARAM)
        k[kn.K_WET], k[kn.K_DRY], k[kn.K_BURN] = v.wet_mass_kg, v.dry_mass_kg, m.burn_time_s
        k[kn.K_EXIT_AREA] = m.nozzle_exit_area_m2
        k[kn.K_REF_AREA] = v.reference_area_m2
        k[kn.K_RAIL] = v.launch_rail_m
        k[kn.K_RADIUS] = v.outer_diameter_m / 2.0
        k[kn.K_DAMPING], k[kn.K_CONTROL] = roll_coefficients(r)
        k[kn.K_MISALIGN] = r.misalignment
        self.k = k
        self.curve_t = np.array(self.curve.times_s)
        self.curve_f = np.array(self.curve.thrusts_n)
        self.mach_tab = np.array(drag.mach)
        self.cd_tab = np.array(drag.cd)
        self.layers = np.array(_BASES, dtype=float)
        self.max_fin_rad = sc.fins.max_deflection_rad
        self.t_ns = 0
        self.y = np.zeros(kn.N_STATE)
        self.y[kn.Y_GAMMA] = math.radians(v.launch_angle_deg)
        self.y[kn.Y_P] = r.initial_roll_rate_rad_s
        self.out = np.zeros(kn.N_OUT)
        self._scratch = np.zeros((5, kn.N_STATE))
        self.fin_cmd_rad = 0.0
        self.fin_pos_rad = 0.0
        self.imu_seq = 0
        self.truth_seq = 0
        self.advance(0.0, 0)

    @property
    def apogee_m(self) -> float:
        return float(self.out[kn.O_APOGEE])

    def advance(self, fin_cmd_rad: float, steps: int) -> None:
        """Hold the fin command for ``steps`` fixed steps and integrate."""
        self.fin_cmd_rad = fin_cmd_rad
        fin = min(max(fin_cmd_rad, -self.max_fin_rad), self.max_fin_rad)
        self.fin_pos_rad = fin
        kn.advance(self.y, self.t_ns, self.step_ns, steps, fin, self.k, self.curve_t,
                   self.curve_f, self.mach_tab, self.cd_tab, self.layers, self.out, self._scratch)
        self.t_ns += steps * self.step_ns

    # --- what leaves the plant ---------------------------------------------------------------

    def ended(self, until: str) -> str | None:
        """Why the flight is over, or None. Apogee as the thesis's loop detected it: the
        altitude has fallen 0.1 m below its maximum."""
        h = self.y[kn.Y_H]
        if self.t_ns * 1e-9 >= self.sc.timing.max_time_s:
            return "max_time"
        if until == "apogee" and self.apogee_m > 1.0 and h <= self.apogee_m - 0.1:
            return "apogee"
        if h < 0.0 and self.y[kn.Y_RAIL] >= self.sc.vehicle.launch_rail_m:
            return "landing"
        return None

    def imu_sample(self) -> ImuSample:
        y, o = self.y, self.out
        sample = ImuSample(
            seq=self.imu_seq,
            t_ns=self.t_ns,
            gyro_rad_s=(float(y[kn.Y_P]), float(o[kn.O_DGAMMA]), 0.0),
            accel_m_s2=(float(o[kn.O_DV] + G * math.sin(y[kn.Y_GAMMA])), 0.0, 0.0),
            baro_alt_m=float(y[kn.Y_H]),
        )
        self.imu_seq += 1
        return sample

    def truth(self) -> VehicleTruth:
        y, o = self.y.tolist(), self.out.tolist()
        out = VehicleTruth(
            seq=self.truth_seq,
            t_ns=self.t_ns,
            altitude_m=y[kn.Y_H],
            downrange_m=y[kn.Y_X],
            speed_m_s=y[kn.Y_V],
            flight_path_deg=math.degrees(y[kn.Y_GAMMA]),
            mach=o[kn.O_MACH],
            qbar_pa=o[kn.O_QBAR],
            mass_kg=o[kn.O_MASS],
            thrust_n=o[kn.O_THRUST],
            drag_n=o[kn.O_DRAG],
            roll_rate_rad_s=y[kn.Y_P],
            roll_angle_rad=y[kn.Y_PHI],
            fin_cmd_rad=self.fin_cmd_rad,
            fin_pos_rad=self.fin_pos_rad,
        )
        self.truth_seq += 1
        return out


def roll_coefficients(r: Roll) -> tuple[float, float]:
    """(k_d, k_c) of the roll equation ``I1 dp/dt = -rho V k_d p + qbar (k_c delta + e)``.

    ``qbar l^2 S / (2V) Clp`` is written ``rho V (l^2 S Clp / 4)`` so it stays finite on the pad;
    ``Clp`` (thesis eq. 4-2) is positive and the minus sign makes the damping oppose p."""
    clp = (r.cl_alpha_per_rad + r.cd0_per_rad) * r.root_chord_m / (
        24.0 * r.stabiliser_area_m2) * (1.0 + 3.0 * r.taper_ratio)
    k_d = r.reference_length_m**2 * r.stabiliser_area_m2 * clp / 4.0
    k_c = r.fin_moment_sign * r.fin_arm_m * r.fin_area_m2 * r.cl_delta_per_rad
    return k_d, k_c


def roll_first_order(sc: Scenario, mass_kg: float, speed_m_s: float,
                     qbar_pa: float) -> tuple[float, float]:
    """The roll equation at a fixed flight condition as ``A / (tau s + 1)``: the gain from fin
    deflection [rad] to steady roll rate [rad/s] (sign included) and the time constant [s].

    With V, qbar and m held, the roll equation is linear in p:
    ``dp/dt = -(rho V k_d / I1) p + (qbar k_c / I1) delta``, so ``tau = I1 / (rho V k_d)`` and
    ``A = qbar k_c / (rho V k_d)``. This is how the thesis's table 4.2 was made (fixed-condition
    runs, first-order fits)."""
    k_d, k_c = roll_coefficients(sc.roll)
    radius = sc.vehicle.outer_diameter_m / 2.0
    inertia = 0.5 * mass_kg * radius * radius
    rho = 2.0 * qbar_pa / (speed_m_s * speed_m_s)
    tau = inertia / (rho * speed_m_s * k_d)
    return qbar_pa * k_c / (rho * speed_m_s * k_d), tau
