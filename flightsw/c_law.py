"""The flight computer's C roll-rate loop (``flightsw/c``), loaded with ctypes.

``CLaw().pid_step`` has the signature and the results of ``flightsw.laws.pid.pid_step``,
computed by the C law in float32 (``flightsw/c/src/arc_pid.c``); ``CLaw().loop(cfg)`` is
the C control period (failsafe, dt clamp, sign, output scale, slew limit) configured from a
``flightsw.laws.roll.LoopConfig``, stepped as ``flightsw.core.control_step`` is. Gains, limits
and measurements are rounded to float32 on the way in, as the flight computer holds them.

``replay_step(cfg)`` is the C period in the place of ``control_step``, as ``arc-sitl replay
--controller c`` flies it (``bridge.replay.refly``).

The library is ``flightsw/c/build/libarcpid.so``, built by ``make -C flightsw/c`` (or
``build()``) with the host program ``PROGRAM``; ``build("asan")`` makes the sanitized builds.
"""

from __future__ import annotations

import ctypes
import fcntl
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

from flightsw.laws.pid import PidGains, PidInfo, PidLimits, PidState

C_DIR = Path(__file__).resolve().parent / "c"
LIBRARY = C_DIR / "build" / "libarcpid.so"
PROGRAM = C_DIR / "build" / "arc-fsw-c"  # the HIL host program
SANITIZED = C_DIR / "build" / "asan"  # arc-fsw-c and pid-driver of ``build("asan")``
ABI_VERSION = 1  # ARC_PID_ABI_VERSION of include/arc_pid.h

ANTI_WINDUP = {"none": 0, "clamp": 1, "conditional": 2}  # ARC_AW_*
FAILSAFES = ("", "stale", "not_finite", "over_range")  # ARC_FS_*, by value
STATUSES = ("", "failsafe", "cleared")  # ARC_STATUS_*, by value


class CLawError(RuntimeError):
    """The C library is missing, stale, or does not build."""


def compiler() -> str | None:
    """The C compiler ``make`` would use (``$CC``, else ``cc``), None when there is none."""
    return shutil.which(os.environ.get("CC", "cc"))


def build(*targets: str) -> None:
    """``make -C flightsw/c`` (the default target, or ``targets``) with this interpreter's
    pymavlink; a failure is a ``CLawError`` carrying make's output."""
    if not (C_DIR / "Makefile").exists():
        raise CLawError(f"no C sources in {C_DIR}: they are not installed with the package, "
                        "build them in a checkout of the project")
    # one make at a time in this tree: two at once (two shells, two test workers) would both
    # write the same objects, and one could load a library the other is still linking
    (C_DIR / "build").mkdir(exist_ok=True)
    with open(C_DIR / "build" / ".make.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        proc = subprocess.run(["make", "-C", str(C_DIR), f"PYTHON={sys.executable}",
                               *targets], capture_output=True, text=True)
    if proc.returncode != 0:
        raise CLawError(f"make -C {C_DIR} {' '.join(targets)} failed:\n"
                        f"{proc.stdout}{proc.stderr}")


def sanitizer_env() -> dict[str, str]:
    """The environment in which a sanitized build ends with an error on any report of
    AddressSanitizer (leaks included) or UndefinedBehaviorSanitizer."""
    return dict(os.environ, ASAN_OPTIONS="halt_on_error=1:detect_leaks=1:exitcode=86",
                UBSAN_OPTIONS="halt_on_error=1:print_stacktrace=1:exitcode=87")


# --- the structs of include/arc_pid.h, field for field ----------------------------------------

class _Gains(ctypes.Structure):
    _fields_ = [("kp", ctypes.c_float), ("ki", ctypes.c_float), ("kd", ctypes.c_float),
                ("tf", ctypes.c_float)]


class _Limits(ctypes.Structure):
    _fields_ = [("output_limit", ctypes.c_float), ("anti_windup", ctypes.c_int32)]


class _PidState(ctypes.Structure):
    _fields_ = [("integrator", ctypes.c_float), ("derivative", ctypes.c_float),
                ("prev_error", ctypes.c_float), ("output", ctypes.c_float),
                ("started", ctypes.c_int32)]


class _PidInfo(ctypes.Structure):
    _fields_ = [("error", ctypes.c_float), ("p", ctypes.c_float), ("i", ctypes.c_float),
                ("d", ctypes.c_float), ("output_raw", ctypes.c_float),
                ("output", ctypes.c_float), ("saturated", ctypes.c_int32),
                ("valid", ctypes.c_int32)]


class _LoopConfig(ctypes.Structure):
    _fields_ = [("gains", _Gains), ("limits", _Limits), ("reference_rad_s", ctypes.c_float),
                ("sign", ctypes.c_float), ("output_scale_rad", ctypes.c_float),
                ("output_rate_rad_s", ctypes.c_float),
                ("max_valid_rate_rad_s", ctypes.c_float), ("stale_periods", ctypes.c_int32),
                ("control_period_ns", ctypes.c_int64)]


class _LoopState(ctypes.Structure):
    _fields_ = [("pid", _PidState), ("last_t_ns", ctypes.c_int64), ("steps", ctypes.c_uint32),
                ("invalid_samples", ctypes.c_uint32), ("stale_periods", ctypes.c_int32),
                ("failsafe", ctypes.c_int32), ("fin_rad", ctypes.c_float)]


class _LoopInfo(ctypes.Structure):
    _fields_ = [("pid", _PidInfo), ("measurement_rad_s", ctypes.c_float),
                ("dt_s", ctypes.c_float), ("fin_rad", ctypes.c_float),
                ("failsafe", ctypes.c_int32), ("status", ctypes.c_int32)]


class LoopInfo(NamedTuple):
    """One C control period: what the law computed (``pid.valid`` False when it did not run),
    the clamped dt, the command, the failsafe in force and the STATUSTEXT of a change."""
    pid: PidInfo
    measurement_rad_s: float
    dt_s: float
    fin_rad: float
    failsafe: str  # one of FAILSAFES
    status: str  # the text flightsw.core.control_step gives, "" when nothing changed


class LoopState(NamedTuple):
    pid: PidState
    last_t_ns: int
    steps: int
    invalid_samples: int
    stale_periods: int
    failsafe: str
    fin_rad: float


def _pid_state(s: _PidState) -> PidState:
    return PidState(s.integrator, s.derivative, s.prev_error, s.output, bool(s.started))


def _pid_info(i: _PidInfo) -> PidInfo:
    return PidInfo(i.error, i.p, i.i, i.d, i.output_raw, i.output, bool(i.saturated),
                   bool(i.valid))


def _gains_limits(gains: PidGains, limits: PidLimits) -> tuple[_Gains, _Limits]:
    if gains.form != "parallel":
        raise ValueError(f"the C law has the parallel form only, not {gains.form!r} (the "
                         "thesis's derivative is a defect it does not copy)")
    if limits.anti_windup not in ANTI_WINDUP:
        raise ValueError(f"anti_windup {limits.anti_windup!r}: expected one of "
                         f"{', '.join(ANTI_WINDUP)}")
    return (_Gains(gains.kp, gains.ki, gains.kd, gains.tf),
            _Limits(limits.output_limit, ANTI_WINDUP[limits.anti_windup]))


def why_text(failsafe: str, stale_periods: int, measurement: float) -> str:
    """Why the failsafe holds, worded as ``flightsw.core.control_step`` words it."""
    if not failsafe:
        return ""
    return {"stale": f"no gyro for {stale_periods} periods", "not_finite": "gyro not finite",
            "over_range": f"gyro {measurement:+.0f} rad/s over range"}[failsafe]


def status_text(status: str, failsafe: str, stale_periods: int, measurement: float) -> str:
    """The STATUSTEXT of a change, worded as ``flightsw.core.control_step`` words it (and
    the host program, ``arc_fsw_c.c``)."""
    if status == "cleared":
        return "FAILSAFE cleared: control resumed"
    if status != "failsafe":
        return ""
    return f"FAILSAFE {why_text(failsafe, stale_periods, measurement)}: fins neutral"


class CLaw:
    """The C library. Missing, or of another ABI: ``CLawError`` saying how to build it."""

    def __init__(self, path: Path | str = LIBRARY):
        path = Path(path)
        if not path.exists():
            raise CLawError(f"{path} is missing: build it with `make -C {C_DIR}`")
        lib = ctypes.CDLL(str(path))
        lib.arc_pid_abi_version.restype = ctypes.c_int32
        if lib.arc_pid_abi_version() != ABI_VERSION:
            raise CLawError(f"{path} has ABI {lib.arc_pid_abi_version()}, this binding "
                            f"{ABI_VERSION}: rebuild it with `make -C {C_DIR}`")
        lib.arc_pid_step.restype = None
        lib.arc_pid_step.argtypes = [ctypes.POINTER(_Gains), ctypes.POINTER(_Limits),
                                     ctypes.POINTER(_PidState), ctypes.c_float,
                                     ctypes.c_float, ctypes.c_float, ctypes.POINTER(_PidInfo)]
        lib.arc_loop_init.restype = None
        lib.arc_loop_init.argtypes = [ctypes.POINTER(_LoopState)]
        lib.arc_loop_step.restype = ctypes.c_float
        lib.arc_loop_step.argtypes = [ctypes.POINTER(_LoopConfig), ctypes.POINTER(_LoopState),
                                      ctypes.c_int32, ctypes.c_int64, ctypes.c_float,
                                      ctypes.POINTER(_LoopInfo)]
        self.lib = lib
        self.path = path

    def pid_step(self, gains: PidGains, limits: PidLimits, state: PidState, reference: float,
                 measurement: float, dt: float) -> tuple[PidState, PidInfo]:
        """``flightsw.laws.pid.pid_step``, in C."""
        g, lim = _gains_limits(gains, limits)
        s = _PidState(state.integrator, state.derivative, state.prev_error, state.output,
                      int(state.started))
        info = _PidInfo()
        self.lib.arc_pid_step(g, lim, s, reference, measurement, dt, info)
        return _pid_state(s), _pid_info(info)

    def loop(self, cfg) -> CLoop:
        """The C control period configured from a ``flightsw.laws.roll.LoopConfig``."""
        return CLoop(self, cfg)


class CLoop:
    """The C control period and the state it keeps. A gain schedule or fixed open-loop fins
    are the Python loop's alone: a configuration with either is a ``ValueError``."""

    def __init__(self, law: CLaw, cfg):
        if cfg.schedule is not None or cfg.fixed_fin_rad is not None:
            raise ValueError(f"controller {cfg.controller!r}: the C loop has fixed gains, "
                             "no gain schedule and no fixed fin deflection")
        if cfg.sign not in (1, -1):
            raise ValueError(f"sign {cfg.sign}: expected 1 or -1")
        g, lim = _gains_limits(cfg.gains, cfg.limits)
        self.cfg = cfg
        self.law = law
        self._cfg = _LoopConfig(g, lim, cfg.reference_rad_s, cfg.sign, cfg.output_scale_rad,
                                cfg.output_rate_rad_s, cfg.max_valid_rate_rad_s,
                                cfg.stale_periods, cfg.control_period_ns)
        self._state = _LoopState()
        law.lib.arc_loop_init(self._state)

    def step(self, roll_rate_rad_s: float | None, t_ns: int) -> tuple[float, LoopInfo]:
        """Run the period at ``t_ns`` with a sample's roll rate [rad/s], or None when no
        sample came (``flightsw.laws.roll.roll_rate_of`` gives it from an ``ImuSample``)."""
        info = _LoopInfo()
        has = roll_rate_rad_s is not None
        fin = self.law.lib.arc_loop_step(self._cfg, self._state, int(has), t_ns,
                                         roll_rate_rad_s if has else math.nan, info)
        status = STATUSES[info.status]
        failsafe = FAILSAFES[info.failsafe]
        text = status_text(status, failsafe, self.cfg.stale_periods, info.measurement_rad_s)
        return fin, LoopInfo(_pid_info(info.pid), info.measurement_rad_s, info.dt_s,
                             info.fin_rad, failsafe, text)

    def step_sample(self, sample, t_ns: int | None = None
                    ) -> tuple[float, LoopInfo]:
        """``step`` with an IMU sample in its sensor's own axes and unit, or None (then
        ``t_ns`` says when the period is), as ``flightsw.core.control_step`` takes them."""
        from flightsw.laws.roll import roll_rate_of

        if sample is None:
            return self.step(None, t_ns)
        return self.step(roll_rate_of(self.cfg, sample), sample.t_ns)

    @property
    def state(self) -> LoopState:
        s = self._state
        return LoopState(_pid_state(s.pid), s.last_t_ns, s.steps, s.invalid_samples,
                         s.stale_periods, FAILSAFES[s.failsafe], s.fin_rad)


def replay_step(cfg, law: CLaw | None = None):
    """The C period in the place of ``flightsw.core.control_step`` for a roll-law
    configuration: ``step(cfg, state, sample, t_ns)`` returns (the C loop's ``LoopState``,
    the fin commands, the roll law's ``ControlInfo``, the status text); the C loop keeps its
    own state, the one passed in is not read. A gain schedule or fixed fins are a
    ``ValueError`` (``CLoop``); a library that is missing a ``CLawError``."""
    from flightsw.laws.roll import ControlInfo

    loop = (law or CLaw()).loop(cfg)
    scale = cfg.sign * cfg.output_scale_rad

    def step(_cfg, _state, sample, t_ns: int | None = None):
        before = loop.state
        fin, info = loop.step_sample(sample, t_ns)
        pid = info.pid
        t = sample.t_ns if sample is not None else t_ns
        if pid.valid:
            error, p, i, d = pid.error, pid.p, pid.i, pid.d
            raw, saturated, why = pid.output_raw * scale, pid.saturated, ""
        else:  # the law did not run: held, or the failsafe
            error, p, i, d = math.nan, 0.0, before.pid.integrator, 0.0
            raw, saturated = fin, False
            why = why_text(info.failsafe, cfg.stale_periods, info.measurement_rad_s)
        record = ControlInfo(
            seq=before.steps, sample_seq=sample.seq if sample is not None else -1, t_ns=t,
            reference_rad_s=cfg.reference_rad_s, measurement_rad_s=info.measurement_rad_s,
            error_rad_s=error, p=p, i=i, d=d, output_raw_rad=raw, output_rad=fin,
            saturated=saturated, failsafe=why)
        return loop.state, (fin,) * cfg.n_fins, record, info.status

    return step
