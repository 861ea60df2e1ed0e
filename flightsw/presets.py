"""Named controller presets: the thesis's gains (SPEC section 4), with their units.

``output_scale_rad`` says what one controller output unit means at the fin: the KSP gains
command a fraction of 10 deg, the Vanguard gains command radians.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from .controller import PidGains

KSP_UNIT_RAD = math.radians(10.0)
OPEN_LOOP = "open-loop"


class Preset(NamedTuple):
    gains: PidGains
    output_scale_rad: float  # fin deflection [rad] per controller output unit
    note: str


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
