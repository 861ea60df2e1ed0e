"""``arc-sitl design lqr --scenario S``: the state-feedback design a scenario flies, shown.

The linear model comes from the vehicle's own nonlinear equations at its operating point
(python-control's ``linearize``, as the flight software's law does when it is configured:
``flightsw.laws.lqr``), or with ``--paper-model`` from the matrices the source document
printed (``VehicleSpec.paper_model``; seed 000's cart-pendulum has ``m`` where its own
equations give ``M``, SPEC section 7). Then K (``lqr``, or ``dlqr`` on the zoh model with
``--discrete``), the closed-loop poles, and the controllability and observability ranks for
the controller's measurements (``--measure`` to ask about others). An estimator on an
unobservable measurement set cannot be flown: that is refused, naming the rank.

``--pid-pole P`` also gives the PID (``Kp + Ki/s + Kd s``) whose closed loop on the same
linear model (a second-order plant, one input, one measured state) has the LQR's closed-loop
poles and a real pole at -P: how the pendulum scenario's PID was designed (SPEC section 7
gives the document's PID no gains). A design with an integral state (``integral``, LQI)
already has that third pole: its gains on the angle, its integral and its rate are a PID's
(with the derivative on the measured rate), given as ``equivalent_pid``.

A gain-scheduled controller (``schedule``) is designed at each of the vehicle's design points
(``VehicleSpec.design_points``): ``schedule`` lists them, each with its stage, where it sits,
the linear model's entries, K, the closed-loop poles and the equivalent PID. The matrices
shown at the top are the first point's.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bridge.wire import scenario as scn
from flightsw.laws.lqr import augmented, gains, linear_model, ranks


class DesignError(ValueError):
    """A design that cannot be made or flown, with the reason."""


def design(sc: scn.Scenario, controller: str | None = None, discrete: bool = False,
           paper_model: bool = False, measure: list[str] | None = None,
           pid_pole: float | None = None) -> dict[str, Any]:
    section = sc.controllers.get(controller, sc.controller) if controller else sc.controller
    if section.law != "lqr":
        raise DesignError(f"{sc.name}: controller '{controller or 'default'}' is law "
                          f"'{section.law}', not lqr")
    spec = sc.vehicle_spec
    model = spec.model(sc)
    if model is None:
        raise DesignError(f"{spec.kind} has no model to design on")
    if paper_model:
        paper = getattr(spec, "paper_model", None)
        if paper is None:
            raise DesignError(f"{spec.kind}: the source document prints no model")
        a, b = (np.asarray(m, dtype=float) for m in paper(sc))
    else:
        a, b = linear_model(model)
    states = list(model.states)
    meas = list(measure or section.measure or states)
    unknown = [m for m in meas if m not in states]
    if unknown:
        raise DesignError(f"--measure {unknown[0]!r}: not a state of {spec.kind} "
                          f"({', '.join(states)})")
    c = np.zeros((len(meas), len(states)))
    for row, name in enumerate(meas):
        c[row, states.index(name)] = 1.0
    ctrb, obsv = ranks(a, b, c)
    n = len(states)
    if section.estimator == "kalman" and obsv < n:
        raise DesignError(f"measuring {', '.join(meas)} does not observe {spec.kind}: the "
                          f"observability matrix of (A, C) has rank {obsv} of {n}, and the "
                          "controller's Kalman filter needs all of it")
    if ctrb < n:
        raise DesignError(f"{spec.kind} is not controllable: the controllability matrix has "
                          f"rank {ctrb} of {n}")
    integral = tuple(states.index(s) for s in section.integral)
    if integral and int(np.linalg.matrix_rank(control_matrix(*augmented(a, b, integral)))) \
            < n + len(integral):
        raise DesignError(f"{spec.kind} with the integral of {', '.join(section.integral)} is "
                          "not controllable (a state integrated that the input cannot hold)")
    dt = sc.timing.control_period_ns * 1e-9
    k, poles, _, _ = gains(a, b, section.q, section.r, discrete, dt, integral, zoh=False)
    out = {
        "scenario": sc.name, "controller": controller or "default",
        "states": states + [f"integral of {states[i]}" for i in integral],
        "inputs": list(model.inputs), "operating_point": {"x": list(model.x0),
                                                          "u": list(model.u0)},
        "model": "paper" if paper_model else "linearised", "discrete": discrete,
        "control_period_s": dt,
        "A": a.tolist(), "B": b.tolist(), "Q": np.diag(section.q).tolist(),
        "R": np.diag(section.r).tolist(), "K": np.asarray(k).tolist(),
        "closed_loop_poles": [[float(p.real), float(p.imag)] for p in np.atleast_1d(poles)],
        "measure": meas, "controllable": ctrb == n, "observable": obsv == n,
        "controllability_rank": ctrb, "observability_rank": obsv,
    }
    if integral:
        if pid_pole is not None:
            raise DesignError("--pid-pole: this design's integral state already places the "
                              "third pole; its equivalent PID is given (equivalent_pid)")
        out["equivalent_pid"] = equivalent_pid(k, integral, n)
    elif pid_pole is not None:
        out["pid_matching"] = pid_matching(a, b, np.atleast_1d(poles), pid_pole, discrete, dt)
    if section.schedule:
        out["schedule_over"] = section.schedule
        out["schedule"] = []
        for stage, at, pm, limit in spec.design_points(sc):
            pa, pb = linear_model(pm)
            pk, pp, _, _ = gains(pa, pb, section.q, section.r, discrete, dt, integral,
                                 zoh=False)
            point = {"stage": stage, "at": at, "A": pa.tolist(), "B": pb.tolist(),
                     "K": np.asarray(pk).tolist(), "limit": limit,
                     "closed_loop_poles": [[float(p.real), float(p.imag)]
                                           for p in np.atleast_1d(pp)]}
            if integral:
                point["equivalent_pid"] = equivalent_pid(pk, integral, n)
            out["schedule"].append(point)
    return out


def control_matrix(a, b):
    import control

    return control.ctrb(a, b)


def equivalent_pid(k, integral, n: int) -> dict[str, float]:
    """The PID an LQI is, for one input and one integrated angle whose rate is the next
    state (``u = -K [x, z]``, ``z' = x_i - ref``): Kp on the error, Ki on its integral, Kd on
    the measured rate, in the PID's sign (``u = Kp e + Ki int e - Kd x_rate``)."""
    k = np.atleast_2d(np.asarray(k, dtype=float))
    i = integral[0]
    if k.shape[0] != 1 or len(integral) != 1 or i + 1 >= n:
        raise DesignError("an equivalent PID is for one input, one integral state and its "
                          "angle followed by the angle's rate")
    return {"kp": float(k[0, i]), "ki": float(k[0, n]), "kd": float(k[0, i + 1])}


def pid_matching(a, b, poles, pid_pole: float, discrete: bool, dt: float) -> dict[str, float]:
    """Kp, Ki, Kd of ``Kp + Ki/s + Kd s`` acting on the first state of a second-order plant
    ``x1' = x2, x2' = a21 x1 + a22 x2 + b u``, closing the loop at ``poles`` (two, continuous)
    and ``-pid_pole``: the characteristic polynomial
    ``s^3 + (b Kd - a22) s^2 + (b Kp - a21) s + b Ki`` matched coefficient by coefficient."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != (2, 2) or b.shape != (2, 1) or a[0, 0] != 0 or a[0, 1] != 1 or b[0, 0] != 0:
        raise DesignError("the PID match is for a second-order plant x1' = x2, one input")
    if pid_pole <= 0:
        raise DesignError(f"--pid-pole must be positive, got {pid_pole}")
    cont = np.log(poles) / dt if discrete else np.asarray(poles)
    c3, c2, c1, c0 = np.real(np.poly(np.append(cont, -pid_pole)))
    gain = b[1, 0]
    return {"kp": float((c1 + a[1, 0]) / gain), "ki": float(c0 / gain),
            "kd": float((c2 + a[1, 1]) / gain), "pid_pole": pid_pole}


def table(d: dict[str, Any]) -> str:
    def mat(m):
        return "\n".join("    " + "  ".join(f"{x:12.6g}" for x in row) for row in m)

    poles = ", ".join(f"{re:.4g}{im:+.4g}j" for re, im in d["closed_loop_poles"])
    how = f"dlqr, {d['control_period_s']:g} s" if d["discrete"] else "lqr"
    lines = [f"{d['scenario']} / {d['controller']}: {d['model']} model at "
             f"x = {d['operating_point']['x']}, u = {d['operating_point']['u']}; states "
             f"{', '.join(d['states'])}",
             "A =", mat(d["A"]), "B =", mat(d["B"]), "Q =", mat(d["Q"]), "R =", mat(d["R"]),
             f"K ({how}) =",
             mat(d["K"]), f"closed-loop poles: {poles}",
             f"controllable: {d['controllable']} (rank {d['controllability_rank']}); "
             f"observable from {', '.join(d['measure'])}: {d['observable']} "
             f"(rank {d['observability_rank']})"]
    if "pid_matching" in d:
        p = d["pid_matching"]
        lines.append(f"PID with these poles and -{p['pid_pole']:g}: Kp = {p['kp']:.6g}, "
                     f"Ki = {p['ki']:.6g}, Kd = {p['kd']:.6g}")
    if "equivalent_pid" in d:
        p = d["equivalent_pid"]
        lines.append(f"the same loop as a PID (D on the measured rate): Kp = {p['kp']:.6g}, "
                     f"Ki = {p['ki']:.6g}, Kd = {p['kd']:.6g}")
    if "schedule" in d:
        lines.append(f"gain schedule over {d['schedule_over']}:")
        lines.append("  stage  at         A[1][0]      B[1][0]  K" + " " * 30
                     + "slowest pole  limit")
        for p in d["schedule"]:
            slow = max(re for re, _ in p["closed_loop_poles"])
            ks = "  ".join(f"{x:9.4g}" for x in p["K"][0])
            lines.append(f"  {p['stage']:<5g}  {p['at']:<8.4g} {p['A'][1][0]:12.4g} "
                         f"{p['B'][1][0]:12.4g}  {ks:<30} {slow:9.4g}  "
                         f"{np.degrees(p['limit']):g} deg")
    return "\n".join(lines)
