"""Whole flights: three real OS processes over real Zenoh sessions on loopback, and the same
cores in one process. Every log is a real MCAP file read back."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from bridge.wire import contract as c
from bridge.wire.ingress import Decoder
from bridge.wire.mavlink import fin_command_of
from bridge.wire.scenario import load

from sitl_helpers import arc_sitl, fin_commands, free_port_pair, read_messages

pytestmark = pytest.mark.integration


def _run(out: Path, *extra: str, plot: bool = False) -> str:
    """``arc-sitl run`` into ``out``; returns what it printed."""
    proc = arc_sitl("run", "--out", str(out), *(() if plot else ("--no-plot",)), "--port",
                    str(free_port_pair()), *extra)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def _fly(out: Path, *extra: str) -> dict:
    _run(out, *extra)
    return json.loads((out / "summary.json").read_text())


@pytest.fixture(scope="module")
def printed() -> dict[str, str]:
    """What each of ``flights``' runs printed, by name (``flights`` fills it in)."""
    return {}


@pytest.fixture(scope="module")
def flights(tmp_path_factory, printed) -> dict[str, tuple[Path, dict]]:
    """Two three-process lockstep flights and one in-process flight of the default scenario;
    the in-process one also draws its plot, as ``arc-sitl run`` does by default."""
    out = {}
    for name, extra in (("a", ()), ("b", ()), ("inproc", ("--in-process",))):
        d = tmp_path_factory.mktemp(f"flight-{name}")
        printed[name] = _run(d, *extra, plot=name == "inproc")
        out[name] = (d / "flight.mcap", json.loads((d / "summary.json").read_text()))
    return out


def test_default_pi_drives_roll_rate_to_near_zero(flights):
    """The default is the scheduled PI: it holds the roll rate under 0.3 rad/s (uncontrolled
    the rocket spins up to tens of rad/s; the thesis's fixed gains let it reach 3.3) and
    never saturates, and the summary says it was under control."""
    _, s = flights["a"]
    assert s["controller"] == "pi-vanguard-scheduled"
    assert s["end_reason"] == "apogee"
    assert s["final_abs_roll_rate_rad_s"] < 0.01
    assert s["max_abs_roll_rate_rad_s"] < 0.3
    assert s["saturated_fraction"] == 0.0
    assert s["verdict"] == {"under_control": True, "problems": []}
    assert s["control_steps"] == round(s["sim_time_s"] * 100)


def test_three_process_flight_drops_nothing_and_every_process_exits_cleanly(flights):
    _, s = flights["a"]
    assert s["dropped_messages"] == 0, s["drops"]
    assert set(s["processes"]) == {c.NODE_PLANT, c.NODE_FSW, c.NODE_BRIDGE}
    assert all(p["exit_code"] == 0 for p in s["processes"].values())
    n = s["control_steps"]
    assert s["messages"][c.KEY_IMU] == n
    assert s["messages"][c.KEY_FSW_MAVLINK] == n
    assert s["messages"]["mavlink/ACTUATOR_OUTPUT_STATUS"] == n
    assert s["messages"]["mavlink/HEARTBEAT"] == pytest.approx(s["sim_time_s"], abs=1.5)


def test_every_channel_has_a_schema_and_every_message_decodes(flights):
    path, _ = flights["a"]
    json_topics = c.topics(load("vanguard")).json
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        for channel in summary.channels.values():
            if channel.message_encoding == "json":
                schema = summary.schemas[channel.schema_id]
                assert schema.encoding == "jsonschema"
                assert json.loads(schema.data)["type"] == "object"
            else:
                assert channel.topic == c.KEY_FSW_MAVLINK
                assert channel.message_encoding == "mavlink2"
        for _schema, channel, msg in reader.iter_messages():
            if channel.topic in json_topics:
                json_topics[channel.topic].decode(msg.data)  # raises if it does not fit
            elif channel.message_encoding == "json":
                assert isinstance(json.loads(msg.data), dict)


def test_raw_mavlink_frames_are_kept_byte_for_byte_and_carry_the_commands(flights):
    path, _ = flights["a"]
    msgs = read_messages(path)
    decoder = Decoder()
    commands = []
    for _t, raw in msgs[c.KEY_FSW_MAVLINK]:
        for m in decoder.feed(raw):
            cmd = fin_command_of(m)
            if cmd:
                commands.append(cmd[1][0])
    assert decoder.stats.bad_frames == 0 and decoder.stats.seq_gaps == 0
    assert commands == [f for _, f in fin_commands(path)]


def test_two_lockstep_runs_give_identical_fin_commands(flights):
    a = fin_commands(flights["a"][0])
    b = fin_commands(flights["b"][0])
    assert len(a) > 1000
    assert a == b


def test_in_process_equals_three_process_value_for_value(flights):
    three = fin_commands(flights["a"][0])
    one = fin_commands(flights["inproc"][0])
    assert one == three
    s3, s1 = flights["a"][1], flights["inproc"][1]
    for key in ("apogee_m", "max_speed_m_s", "max_qbar_pa", "final_abs_roll_rate_rad_s"):
        assert s1[key] == s3[key]


def test_in_process_log_has_the_three_process_mavlink_frames_byte_for_byte(flights):
    """The in-process flight makes its MAVLink frames with the flight software's own sender:
    every step's payload, sequence numbers and heartbeats included, is the three-process
    run's, and so are the decoded copies a viewer plots."""
    three, one = read_messages(flights["a"][0]), read_messages(flights["inproc"][0])
    assert len(one[c.KEY_FSW_MAVLINK]) == flights["a"][1]["control_steps"]
    assert one[c.KEY_FSW_MAVLINK] == three[c.KEY_FSW_MAVLINK]
    decoded = sorted(t for t in three if t.startswith(c.MAVLINK_DECODED_PREFIX + "/"))
    from_fsw = [t for t in decoded if t != f"{c.MAVLINK_DECODED_PREFIX}/SYS_STATUS"]
    assert f"{c.MAVLINK_DECODED_PREFIX}/ACTUATOR_OUTPUT_STATUS" in from_fsw
    for topic in from_fsw:  # SYS_STATUS is the bridge's own, and there is no bridge
        assert one[topic] == three[topic], topic


def test_in_process_summary_from_memory_equals_the_logs(flights):
    """The in-process run summarizes the messages it wrote, without reading the log back:
    the summary of the log itself is the same, field for field."""
    from bridge.tools.summary import FlightLog, summarize

    path, s = flights["inproc"]
    again = summarize(FlightLog(path), s["processes"])
    assert again == s


def test_lockstep_step_is_split_into_the_processes_work_and_the_hops(flights):
    """Each process times its own share of a lockstep step: the plant's work plus its wait
    for the answer is the step (the means add up, whatever the load), and the wait is the
    flight software's work plus the hops."""
    _, s = flights["a"]
    step = s["wall_time_s"] / s["control_steps"]
    plant, wait = s["lockstep_plant_work_mean_s"], s["lockstep_answer_wait_mean_s"]
    fsw, hops = s["lockstep_fsw_work_mean_s"], s["lockstep_hops_mean_s"]
    assert plant > 0 and fsw > 0 and hops >= 0
    assert plant + wait == pytest.approx(step, rel=0.1)
    assert fsw + hops == pytest.approx(wait, rel=1e-9) or (hops == 0 and fsw >= wait)
    assert "lockstep_plant_work_mean_s" not in flights["inproc"][1]


def test_each_process_says_what_its_loop_cost_the_machine(flights):
    """CPU time a step, all threads of each of the three processes: some for each, and no
    more than the machine's cores can give in the flight's wall time (the plant's loop is the
    flight; the others wait blocked before and after it). An in-process flight has no such
    split: its step is its CPU."""
    _, s = flights["a"]
    cpu, steps = s["cpu_per_step_s"], s["control_steps"]
    assert set(cpu) == set(s["waits_per_step"]) == set(s["preempted_per_step"]) == {
        c.NODE_PLANT, c.NODE_FSW, c.NODE_BRIDGE}
    for node in (c.NODE_PLANT, c.NODE_FSW):
        assert 0 < cpu[node] * steps <= (os.cpu_count() or 1) * s["wall_time_s"] + 0.05
        # every step the flight software answers: its Zenoh threads wake for each sample
        assert s["waits_per_step"][node] > 0
    assert cpu[c.NODE_BRIDGE] > 0
    assert "cpu_per_step_s" not in flights["inproc"][1]


def test_log_timestamps_are_simulated_time(flights):
    path, s = flights["a"]
    imu = read_messages(path)[c.KEY_IMU]
    times = [t for t, _ in imu]
    assert times[0] == 0
    assert times == sorted(times)
    assert times[1] - times[0] == 10_000_000  # 100 Hz
    assert all(json.loads(d)["t_ns"] == t for t, d in imu)


def test_realtime_flight_keeps_pace_and_reports_its_loop_timing(tmp_path):
    """What holds on any machine: the plant never runs ahead of the wall clock, the loop's
    figures are consistent with each other, and every step the flight software took is in
    the log or counted as dropped. How far behind a loaded machine leaves the loop is
    reported, not judged."""
    from bridge.tools.summary import FlightLog

    s = _fly(tmp_path, "--mode", "realtime", "--max-time", "2")
    assert s["end_reason"] == "max_time" and s["sim_time_s"] == 2.0
    # paced: 2 s of flight take at least the wall time to the last sample's deadline
    assert s["wall_time_s"] >= s["sim_time_s"] - 0.01
    assert s["loop_period_s"] == pytest.approx(0.01)
    errors = [s[f"loop_period_error_{q}_s"] for q in ("median", "p99", "max")]
    assert 0.0 <= errors[0] <= errors[1] <= errors[2]
    assert s["loop_cycle_time_max_s"] > 0.0
    # an overrun is a cycle longer than the period, and the longest cycle is reported
    assert (s["loop_overruns"] > 0) == (s["loop_cycle_time_max_s"] > s["loop_period_s"])
    assert s["missed_deadlines"] >= 0
    fsw = FlightLog(tmp_path / "flight.mcap").report(c.KEY_FSW_REPORT)
    assert fsw.stats["cycle_time_max_s"] == s["loop_cycle_time_max_s"]
    assert fsw.counters["missed_deadlines"] == s["missed_deadlines"]
    # the loop's publishers drop rather than block: a step is recorded, or its loss counted
    assert 0 < s["control_steps"] <= fsw.steps
    if not s["drops"]:
        assert s["control_steps"] == fsw.steps
    # every step used the newest sample, or none had come since the last (then it says so)
    fresh = fsw.steps - fsw.counters["cycles_without_new_sample"]
    assert 0 < fresh <= s["messages"][c.KEY_IMU]


def test_landing_flight_flies_on_past_apogee(tmp_path):
    s = _fly(tmp_path, "--in-process", "--until", "landing")
    assert s["end_reason"] == "landing"
    assert s["sim_time_s"] > 35.0  # the thesis: about 40 s of ballistic flight


def test_ksp_open_loop_step_identifies_the_scenarios_own_model(tmp_path):
    from bridge.tools.identify import fit, series

    from sitl_helpers import scenario_copy

    sc = scenario_copy(tmp_path, lambda t: t.replace("disturbance_deg = 1.5",
                                                     "disturbance_deg = 0.0"), builtin="ksp")
    s = _fly(tmp_path / "run", "--in-process", "--scenario", str(sc), "--controller", "open-loop",
             "--fin-deg", "10")
    assert s["end_reason"] == "apogee"
    model = fit(*series(tmp_path / "run" / "flight.mcap"), kind="lag", unit_deg=10.0,
                offset=False)
    assert model.gain == pytest.approx(-2.4, rel=0.01)
    assert model.tau_s == pytest.approx(2.25, rel=0.03)
    assert model.lag_s == pytest.approx(0.4, rel=0.1)
    assert model.fit_r2 > 0.9999
    proc = arc_sitl("identify", str(tmp_path / "run" / "flight.mcap"), "--lag", "--unit-deg",
                    "10", "--no-offset", "--json", "--png", str(tmp_path / "fit.png"))
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    assert {"gain", "tau_s", "lag_s", "fit_r2"} <= set(d)
    assert (tmp_path / "fit.png").exists()


def test_run_writes_the_plot(flights, printed):
    """The fixture's in-process flight is flown without --no-plot."""
    png = (flights["inproc"][0].parent / "flight.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    assert "realtime_factor" in printed["inproc"]


def test_vanguard_flight_meets_the_thesis_figures(flights):
    """SPEC section 1: the summary of `arc-sitl run` against the thesis's flight."""
    s = flights["a"][1]
    assert s["max_speed_m_s"] == pytest.approx(198.4, rel=0.03)
    assert s["max_qbar_pa"] == pytest.approx(23372, rel=0.05)
    assert s["burnout_s"] == pytest.approx(3.39, abs=0.02)
    assert s["max_qbar_time_s"] == pytest.approx(s["burnout_s"], abs=0.05)  # at burnout
    assert s["apogee_m"] == pytest.approx(1850, rel=0.05)
    assert s["apogee_time_s"] == pytest.approx(20, abs=2)


def test_ksp_open_loop_step_follows_the_identified_transfer_function(tmp_path):
    """`arc-sitl run --scenario ksp --controller open-loop --fin-deg 10` against scipy's own
    simulation of -2.4 / ((2.25 s + 1)(0.4 s + 1)) per 10 deg, disturbance included."""
    from scipy import signal



    s = _fly(tmp_path, "--scenario", "ksp", "--controller", "open-loop", "--fin-deg", "10")
    rows = sorted((json.loads(d) for _, d in read_messages(tmp_path / "flight.mcap")
                   [c.KEY_TRUTH]), key=lambda r: r["seq"])
    t = np.array([r["t_ns"] * 1e-9 for r in rows])
    p = np.array([r["roll_rate_rad_s"] for r in rows])
    tf = load("ksp").roll_tf
    u = (10.0 + tf.disturbance_deg) / tf.input_unit_deg
    _, expected, _ = signal.lsim((tf.num, tf.den), np.full_like(t, u), t)
    assert s["sim_time_s"] > 15  # long enough to see it settle
    assert np.max(np.abs(p - expected)) < 1e-6
    assert p[-1] == pytest.approx(-2.4 * u, rel=1e-3)  # negative: the KSP sign


def test_attitude_is_the_integral_of_the_measured_roll_rate_at_25_hz(flights):
    """README: ATTITUDE's roll is the integral of the measured roll rate, its rollspeed the
    measured rate, pitch and yaw zero, one a 40 ms period of the flight's clock."""
    import math

    path, _ = flights["a"]
    msgs = read_messages(path)
    control = sorted((json.loads(d) for _, d in msgs[c.KEY_FSW_CONTROL]),
                     key=lambda r: r["seq"])
    att = [json.loads(d) for _, d in msgs["mavlink/ATTITUDE"]]
    roll, rate, expected, slot = 0.0, 0.0, [], -1
    for r in control:  # what the flight software's estimate must have been, step by step
        m = r["measurement_rad_s"]
        if m is not None and math.isfinite(m):
            rate, roll = m, math.remainder(roll + m * 0.01, math.tau)
        if r["t_ns"] // 40_000_000 != slot:
            slot = r["t_ns"] // 40_000_000
            expected.append((r["t_ns"] // 1_000_000, roll, rate))
    assert len(att) == len(expected) == len(control) // 4 + (len(control) % 4 > 0)
    for a, (t_ms, roll, rate) in zip(att, expected, strict=True):
        assert a["time_boot_ms"] == t_ms
        assert a["roll"] == pytest.approx(roll, rel=1e-6, abs=1e-6)  # float32 on the wire
        assert a["rollspeed"] == pytest.approx(rate, rel=1e-6, abs=1e-6)
        assert a["pitch"] == a["yaw"] == a["pitchspeed"] == a["yawspeed"] == 0.0
    assert max(abs(a["roll"]) for a in att) > 0.1  # the rocket did roll


def test_run_json_prints_the_summary_it_writes(tmp_path):
    proc = arc_sitl("run", "--in-process", "--max-time", "1", "--no-plot", "--json",
                    "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    printed = json.loads(proc.stdout)  # the whole of stdout is one JSON object
    assert printed == json.loads((tmp_path / "summary.json").read_text())
    assert printed["end_reason"] == "max_time" and printed["control_steps"] == 100


@pytest.mark.parametrize(("mode", "loop"), [("realtime", "DROP"), ("lockstep", "BLOCK")])
def test_the_real_time_loop_publishes_without_ever_blocking(mode, loop):
    """README: in real time the loop's publishers drop rather than block (a full transmit
    queue costs a message, counted as a sequence gap, never a period); in lockstep nothing may
    be lost. The end-of-flight report is never dropped."""
    import zenoh

    from bridge.wire import scenario as scn
    from bridge.wire.zenoh_link import Node
    from flightsw.node import FlightSoftware

    with Node(c.NODE_FSW) as node:
        fsw = FlightSoftware(node, scn.load("ksp"), None, "conditional", mode=mode)
        expected = getattr(zenoh.CongestionControl, loop)
        for pub in (fsw.pub_mav, fsw.pub_control):
            assert pub.congestion_control == expected
        # never dropped: the report, and a parameter change (the log cannot be re-flown
        # without it)
        for pub in (fsw.pub_report, fsw.pub_param):
            assert pub.congestion_control == zenoh.CongestionControl.BLOCK
