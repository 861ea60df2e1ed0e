"""Fixed-condition identification runs: the thesis's table 4.2, made again through the plant.

The thesis froze its simulation at six points of the Vanguard's flight (table 4.1: mass,
speed, dynamic pressure), stepped the fins by 5 deg and fitted ``A / (tau s + 1)`` to each roll
response (table 4.2). ``arc-sitl identify --fixed-points`` does the same: for each point it
flies the plant (``plant_server.vehicles._rocket_plant.RocketPlant``, the same physics, servo
and kernel as every flight) with the scenario's ``[fixed_condition]`` set to the point, the
misalignment moment off and the fins stepped at ``STEP_AT_S``; it records the plant's truth to
an MCAP log, which ``arc-sitl identify`` can read like any other, and fits it with
``bridge.tools.identify.fit``.

Each run lasts ``DURATION_TAUS`` time constants of the point, as the roll model of the
scenario predicts them (``roll_first_order``); that only sets how long to record, the fit
does not see it. The roll time constants are long (about 100 s to 1,150 s: the roll damping is
weak), so the runs integrate at ``RATE_HZ`` rather than the flight's 1 kHz: the time
constants are four orders of magnitude longer than the step.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from bridge import logs
from bridge.recorder import Recorder
from bridge.tools.identify import RollModel, fit, series
from bridge.wire import contract as c
from bridge.wire import scenario as scn
from plant_server.vehicles.rocket import FixedCondition

# thesis table 4.1: (mass kg, speed m/s, qbar Pa)
TABLE_4_1 = (
    (5.669, 69.94, 2983.0),
    (5.0, 198.4, 23372.0),
    (5.0, 160.0, 14517.0),
    (5.0, 99.7, 5319.0),
    (5.0, 70.0, 2561.0),
    (5.0, 19.47, 194.0),
)
# thesis table 4.2, the same points: (A for a 5 deg step [rad/s], tau [s])
TABLE_4_2 = ((3150.0, 305.0), (8960.0, 97.0), (7230.0, 127.0), (4500.0, 216.0),
             (3157.0, 314.0), (870.0, 1150.0))
THESIS_AVERAGE = (811.5, 368.2)  # the model the thesis designed on

STEP_DEG = 5.0
STEP_AT_S = 1.0
DURATION_TAUS = 5.0
RATE_HZ = 100
TRUTH_EVERY_S = 0.1


@dataclass(frozen=True)
class PointResult:
    mass_kg: float
    speed_m_s: float
    qbar_pa: float
    model: RollModel  # identified from the run's log
    predicted_gain: float  # the scenario's roll model at this point, per step unit
    predicted_tau_s: float
    thesis_gain: float | None  # table 4.2 (magnitude: the thesis tabulates |A|)
    thesis_tau_s: float | None
    log: Path

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["model"] = self.model.to_json()
        d["log"] = str(self.log)
        return d


def fixed_scenario(sc: scn.Scenario, mass_kg: float, speed_m_s: float,
                   qbar_pa: float) -> scn.Scenario:
    """The scenario frozen at one condition, no misalignment, no initial spin."""
    if sc.roll is None:
        raise ValueError(f"scenario {sc.name}: fixed-condition runs need the physics roll "
                         "model ([roll]), not a transfer function")
    t = sc.timing
    timing = dataclasses.replace(t, physics_rate_hz=RATE_HZ, imu_rate_hz=RATE_HZ,
                                 control_rate_hz=RATE_HZ)
    out = dataclasses.replace(
        sc, timing=timing,
        fixed_condition=FixedCondition(mass_kg, speed_m_s, qbar_pa),
        roll=dataclasses.replace(sc.roll, misalignment=0.0, initial_roll_rate_rad_s=0.0),
        faults=())
    scn.validate(out)
    return out


def fly_point(sc: scn.Scenario, out: Path, duration_s: float,
              kept: list | None = None) -> Path:
    """Fly one fixed-condition step and record the plant's truth (and faults, none) to
    ``out``. ``sc`` must already be fixed (``fixed_scenario``). ``kept``: a list that also
    gets each message as written, ``(topic, t_ns, bytes)`` (the identification reads them
    there rather than reading the whole log back)."""
    from plant_server.vehicles._rocket_plant import RocketPlant as Plant

    plant = Plant(sc)
    step_ns = sc.timing.physics_step_ns
    every = max(1, round(TRUTH_EVERY_S * 1e9 / step_ns))
    n_total = math.ceil(duration_s * 1e9 / (step_ns * every)) * every  # equal spacing
    step_at = round(STEP_AT_S * 1e9 / step_ns)
    fin = math.radians(STEP_DEG)
    rec = Recorder(out, topics=c.topics(sc).json,
                   metadata={"kind": "fixed-condition step",
                             "condition": f"{sc.fixed_condition}", "step_deg": f"{STEP_DEG}"})
    try:
        rec.attach_scenario(sc)
        done = 0
        while done < n_total:
            _write_truth(rec, plant.truth(), kept)
            plant.advance((fin if done >= step_at else 0.0,), every)
            done += every
        _write_truth(rec, plant.truth(), kept)
    finally:
        rec.close()
    return out


def _write_truth(rec: Recorder, truth, kept: list | None) -> None:
    data = truth.encode()
    rec.write_contract(c.KEY_TRUTH, truth.t_ns, data)
    if kept is not None:
        kept.append((c.KEY_TRUTH, truth.t_ns, data))


def identify_points(sc: scn.Scenario, out_dir: Path, points=TABLE_4_1,
                    progress: bool = False) -> list[PointResult]:
    """Fly and identify every point; the gains are per ``STEP_DEG`` of fin. ``progress``: a
    bar of the points on stderr (``bridge.tools.progress``)."""
    from bridge.tools.progress import bar
    from plant_server.vehicles._rocket_plant import roll_first_order

    out_dir.mkdir(parents=True, exist_ok=True)
    unit = math.radians(STEP_DEG)
    results = []
    with bar(len(points), "fixed points", "point", progress) as done:
        for i, (m, v, q) in enumerate(points):
            fsc = fixed_scenario(sc, m, v, q)
            gain_rad, tau = roll_first_order(fsc, m, v, q)
            path, written = out_dir / f"point{i + 1}-q{q:.0f}.mcap", []
            fly_point(fsc, path, STEP_AT_S + DURATION_TAUS * tau, written)
            # the bytes the log holds (tests/test_fixed_runs.py reads the files back to compare)
            t, u, y = series(logs.Log(path, messages=written), c.topics(fsc))
            model = fit(t, u, y, "first", STEP_DEG, offset=False)
            thesis = TABLE_4_2[TABLE_4_1.index((m, v, q))] if (m, v, q) in TABLE_4_1 else None
            results.append(PointResult(
                mass_kg=m, speed_m_s=v, qbar_pa=q, model=model,
                predicted_gain=gain_rad * unit, predicted_tau_s=tau,
                thesis_gain=thesis[0] if thesis else None,
                thesis_tau_s=thesis[1] if thesis else None, log=path))
            done.update()
    return results


def average(results: list[PointResult]) -> tuple[float, float]:
    """The mean gain and time constant over the points, as the thesis averaged its table."""
    n = len(results)
    return (sum(r.model.gain for r in results) / n, sum(r.model.tau_s for r in results) / n)


def table(results: list[PointResult]) -> str:
    unit = results[0].model.unit_deg if results else STEP_DEG
    lines = [f"roll response to a {unit:g} deg fin step at fixed conditions "
             f"(A in rad/s per {unit:g} deg)",
             f"{'mass kg':>8} {'V m/s':>7} {'qbar Pa':>8} | {'A fit':>9} {'tau fit s':>9} "
             f"{'R^2':>8} | {'A model':>9} {'tau model':>9} | {'A thesis':>8} {'tau thesis':>10}"]
    for r in results:
        th = (f"{r.thesis_gain:>8.0f} {r.thesis_tau_s:>10.0f}" if r.thesis_gain is not None
              else f"{'-':>8} {'-':>10}")
        lines.append(f"{r.mass_kg:>8.3f} {r.speed_m_s:>7.2f} {r.qbar_pa:>8.0f} | "
                     f"{r.model.gain:>9.1f} {r.model.tau_s:>9.1f} {r.model.fit_r2:>8.6f} | "
                     f"{r.predicted_gain:>9.1f} {r.predicted_tau_s:>9.1f} | {th}")
    a, tau = average(results)
    lines.append(f"average: A = {a:.1f}, tau = {tau:.1f} s   (the thesis designed on "
                 f"{THESIS_AVERAGE[0]:g} / ({THESIS_AVERAGE[1]:g} s + 1))")
    return "\n".join(lines)
