"""Every vehicle on every path the rocket has: a real-time three-process flight seen and
tuned by a real pymavlink ground station over UDP, replayed bit for bit with the parameter
change, and a HIL flight over a pty cable with ``flightsw --serial`` as the flight computer.
The pendulums and the tPVTOL need no code of their own for any of it (docs/vehicles.md)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from bridge.wire import contract as c
from bridge.wire import scenario as scn

from sitl_helpers import ROOT, arc_sitl, free_port_pair, own_ports, pty_link, stop_link

pytestmark = pytest.mark.integration

# The peer stops when it has seen everything it looks for (or at its deadline, which is a
# failure the test reports): the vehicle's HEARTBEAT, its commands, every parameter, and the
# echo of the one it sets.
PEER = textwrap.dedent("""
    import json, os, sys, time
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection(sys.argv[1], source_system=255, source_component=190)
    name, value = sys.argv[2].encode(), float(sys.argv[3])
    print("ready", flush=True)
    mav = conn.mav
    seen = {"heartbeat_type": None, "actuators": None, "params": {}, "echo": None}
    listed = False
    deadline = time.time() + 60
    while time.time() < deadline and seen["echo"] is None:
        m = conn.recv_match(blocking=True, timeout=0.2)
        if m is None or m.get_type() == "BAD_DATA":
            continue
        kind, src = m.get_type(), (m.get_srcSystem(), m.get_srcComponent())
        if kind == "HEARTBEAT" and src == (1, 1) and seen["heartbeat_type"] is None:
            seen["heartbeat_type"] = m.type
            mav.param_request_list_send(1, 1)
        elif kind == "ACTUATOR_OUTPUT_STATUS" and seen["actuators"] is None:
            seen["actuators"] = bin(m.active).count("1")
        elif kind == "PARAM_VALUE":
            seen["params"][m.param_id] = m.param_value
            if not listed and len(seen["params"]) == m.param_count:
                listed = True
                mav.param_set_send(1, 1, name, value, mavutil.mavlink.MAV_PARAM_TYPE_REAL32)
            elif listed and m.param_id == name.decode():
                seen["echo"] = m.param_value
    print(json.dumps(seen), flush=True)
""")


# The ground-station and HIL paths are vehicle-blind: the default suite flies two vehicles
# through each (a different pair, so every vehicle is in one of them), `-m slow` all four.
SLOW = pytest.mark.slow


@pytest.mark.parametrize(("scenario", "param", "value"), [
    ("pendulum", "LQ_Q1", 3000.0),
    pytest.param("cart-pendulum", "LQ_Q3", 20.0, marks=SLOW),
    pytest.param("booster", "LQ_Q3", 2.0, marks=SLOW),
    ("tpvtol", "BS_A5", 1.5)])
def test_a_ground_station_sees_and_tunes_the_vehicle_and_replay_keeps_the_change(
        tmp_path, scenario, param, value):
    sc = scn.load(scenario)
    (udp,) = own_ports(1)
    peer = subprocess.Popen([sys.executable, "-c", PEER, f"udpin:127.0.0.1:{udp}", param,
                             str(value)], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    assert peer.stdout.readline().strip() == "ready"
    run = arc_sitl("run", "--scenario", scenario, "--mode", "realtime", "--max-time", "5",
                   "--out", str(tmp_path), "--no-plot", "--port", str(free_port_pair()),
                   "--gcs", f"udpout:127.0.0.1:{udp}", timeout=120)
    out, _ = peer.communicate(timeout=90)
    assert run.returncode == 0, run.stderr
    seen = json.loads(out)
    assert seen["heartbeat_type"] == sc.vehicle_spec.mav_type
    assert seen["actuators"] == len(sc.vehicle_spec.actuators(sc))
    from flightsw.core import make_config
    from flightsw.params import table

    assert set(seen["params"]) == {p.name for p in table(make_config(sc))}
    assert seen["echo"] == value
    summary = json.loads((tmp_path / "summary.json").read_text())
    (change,) = summary["param_changes"]
    assert (change["name"], change["new"], change["accepted"]) == (param, value, True)
    # Real time on a busy machine may lose a message on the way to the recorder (the loop's
    # publishers drop rather than block, and the bridge counts what it missed); whatever it
    # recorded, replay re-flies bit for bit, the gain change at its step included, up to the
    # first control step whose record was lost: a law with state (an estimator) cannot be
    # re-flown past a step the log does not have.
    proc = arc_sitl("replay", str(tmp_path / "flight.mcap"), "--verify")
    if proc.returncode == 0:
        assert proc.stdout.startswith("identical"), proc.stdout
    else:  # only what the log lost may stop the re-fly from following the flight
        assert summary["dropped_messages"] > 0, proc.stdout
        assert "control steps lost from the log" in proc.stdout, proc.stdout
        assert ("first divergence" not in proc.stdout
                or "every step before it agrees" in proc.stdout), proc.stdout


# The tPVTOL's 250 Hz loop flies HIL at 100 Hz here: on a shared two-core machine the serial
# flight computer is starved for tenths of a second at times, which a 4 ms period cannot
# absorb (the flight software's stale-sample failsafe is 25 periods).
HIL_100_HZ = ("timing.imu_rate_hz=100", "timing.control_rate_hz=100")


@pytest.mark.parametrize(("scenario", "sets"), [
    pytest.param("pendulum", (), marks=SLOW), ("cart-pendulum", ()), ("booster", ()),
    pytest.param("tpvtol", HIL_100_HZ, marks=SLOW)])
def test_the_vehicle_flies_hil_over_a_pty_with_the_serial_flight_computer(tmp_path, scenario,
                                                                          sets):
    if sets:  # both ends fly the same file
        path, data = scn.read(scenario)
        scenario = str(scn.write(scn.apply_sets(data, sets, path), path,
                                 tmp_path / "scenario" / f"{scenario}.toml"))
    link, a, b = pty_link()
    fc = subprocess.Popen([sys.executable, "-m", "flightsw.node", "--scenario", scenario,
                           "--serial", b], cwd=ROOT, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True)
    # lockstep over the pty: the plant waits for each answer, so a flight computer starved of
    # the CPU for a moment (a loaded machine) delays the flight instead of upsetting an
    # unstable vehicle; real-time HIL on a serial line is tests/test_hil.py's
    run = arc_sitl("run", "--hil", f"{a}:230400", "--mode", "lockstep", "--scenario", scenario,
                   "--max-time", "3", "--out", str(tmp_path / "run"), "--no-plot", "--port",
                   str(free_port_pair()), timeout=120)
    fc_out, fc_err = fc.communicate(timeout=30)
    stop_link(link)
    assert run.returncode == 0, run.stderr
    assert fc.returncode == 0, fc_err
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    hil = s["hil"]
    # every sample the plant made reached the bridge (or was counted lost on the way) and
    # went down the line as DEBUG_FLOAT_ARRAY; every control-period one was answered
    sc = scn.load(scenario)
    recorded = s["messages"][c.topics(sc).sample_key]
    assert recorded + s["dropped_messages"] == round(s["sim_time_s"] * sc.timing.imu_rate_hz)
    assert s["messages"]["mavlink/hil/DEBUG_FLOAT_ARRAY"] == hil["samples_sent"] == recorded
    assert hil["commands"] + hil["dropped_missing_commands"] == hil["samples_sent"]
    assert hil["dropped_missing_commands"] <= 1  # the last, if the flight ended before it
    assert hil["dropped_bad_crc"] == 0
    report = json.loads(fc_out)
    k = report["counters"]
    assert k["samples"] == hil["samples_sent"]
    assert k["lost"] == 0
    # the flight computer keeps its own time: while the plant waits (lockstep) or a loaded
    # machine delays a sample past its period, its timer steps (and after 3 periods its stale
    # failsafe holds), and that step's command names no sample (unmatched) or one answered
    # twice; each is counted
    assert k["steps"] - k["timer_steps"] == k["samples"]
    assert hil["unmatched_commands"] + hil["duplicate_commands"] <= k["timer_steps"]
    assert s["end_reason"] == "max_time"
