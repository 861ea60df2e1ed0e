"""The roll law's named presets: the thesis's gains (SPEC section 4), with their units.

``output_scale_rad`` says what one controller output unit means at the fin: the KSP gains
command a fraction of 10 deg, the Vanguard gains command radians.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from flightsw.laws.pid import GainSchedule, PidGains

KSP_UNIT_RAD = math.radians(10.0)
OPEN_LOOP = "open-loop"


class Preset(NamedTuple):
    gains: PidGains
    output_scale_rad: float  # fin deflection [rad] per controller output unit
    note: str
    schedule: GainSchedule | None = None  # Kp and Ki over dynamic pressure instead of fixed


# dynamic pressures of the thesis's six identification points (table 4.1), increasing
SCHEDULE_QBAR_PA = (194.0, 2561.0, 2983.0, 5319.0, 14517.0, 23372.0)


def _scheduled(request: str, kp: tuple[float, ...], ki: tuple[float, ...]) -> Preset:
    """A Vanguard PI scheduled over qbar; its fixed gains (used by nothing but a plain
    reading of the preset) are those of the lowest point."""
    return Preset(PidGains(kp=kp[0], ki=ki[0]), 1.0,
                  f"Vanguard PI scheduled over qbar, {request} at every point",
                  GainSchedule(SCHEDULE_QBAR_PA, kp, ki))


PRESETS: dict[str, Preset] = {
    "p-ksp": Preset(PidGains(kp=5.53), KSP_UNIT_RAD, "KSP P: stops the spin, steady-state error"),
    "pd-ksp": Preset(PidGains(kp=0.635, kd=0.325), KSP_UNIT_RAD, "KSP PD: fins chatter"),
    "pi-ksp": Preset(PidGains(kp=1.11, ki=0.666), KSP_UNIT_RAD, "KSP PI: chosen"),
    "pid-ksp": Preset(PidGains(kp=0.499, ki=0.6707, kd=0.338, tf=0.778), KSP_UNIT_RAD,
                      "KSP PID, derivative filtered as its transfer function says"),
    "pid-ksp-thesis": Preset(PidGains(kp=0.499, ki=0.6707, kd=0.338, tf=0.778, form="thesis"),
                             KSP_UNIT_RAD, "KSP PID as the thesis coded it, (Kd/Tf) de/dt: "
                             "like PI, fins beyond +-10 deg"),
    "pi-vanguard": Preset(PidGains(kp=2.89, ki=1.877), 1.0,
                          "Vanguard PI, Ts = 1.2 s, 7 % OS: chosen for the flight computer"),
    "pi-vanguard-slow": Preset(PidGains(kp=1.733, ki=0.4667), 1.0,
                               "Vanguard PI, Ts = 2 s, 5 % OS: underpowered"),
    "pi-vanguard-strong": Preset(PidGains(kp=1.576, ki=1.714), 1.0,
                                 "Vanguard PI, Ts = 2.2 s, 15 % OS: integral too strong"),
    # The same three requests designed again at each of the six fixed-condition points the
    # plant identifies (``arc-sitl identify --fixed-points``, then ``arc-sitl design schedule
    # --overshoot OS --settling TS``; gains that meet the overshoot with the closed-loop
    # zero included), scheduled over the pitot's dynamic pressure.
    "pi-vanguard-scheduled": _scheduled(
        "7 % OS, Ts = 1.2 s",
        (0.756552, 0.0574581, 0.0559409, 0.027709, 0.0101096, 0.00628597),
        (0.508292, 0.0387887, 0.0377714, 0.0187617, 0.00689141, 0.0043055)),
    "pi-vanguard-slow-scheduled": _scheduled(
        "5 % OS, Ts = 2 s",
        (0.453892, 0.0344638, 0.0335535, 0.0166176, 0.00606093, 0.00376769),
        (0.120448, 0.00924854, 0.00900812, 0.00449053, 0.00166349, 0.00104549)),
    "pi-vanguard-strong-scheduled": _scheduled(
        "15 % OS, Ts = 2.2 s",
        (0.41262, 0.0313282, 0.0305007, 0.0151052, 0.00550883, 0.00342428),
        (0.439451, 0.0334997, 0.0326198, 0.0161928, 0.00593896, 0.00370654)),
    OPEN_LOOP: Preset(PidGains(kp=0.0), 1.0,
                      "no control: fins held at neutral, or at --fin-deg"),
}


class UnknownPreset(ValueError):
    pass


def get(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise UnknownPreset(
            f"unknown controller '{name}' (known: {', '.join(sorted(PRESETS))})"
        ) from None
