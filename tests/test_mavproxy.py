"""MAVProxy, the command-line ground station, against a real-time flight: MAVProxy runs as its
own process on ``udpin:``, headless, its commands written to its stdin and its console read
line by line, each line stamped when it is read. It must see the vehicle, get every parameter
of the flight's table (after the flight software has refused its MAVLink FTP request, at once),
get them again within 2 s of a ``param fetch``, and change a gain with ``param set``, which the
flight echoes and records. The link is clean, so the bridge's SYS_STATUS must say so."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time

import pytest

from bridge.tools.summary import FlightLog
from bridge.wire import contract as c
from bridge.wire.scenario import load
from flightsw.core import initial_state, make_config
from flightsw.params import table

from sitl_helpers import ROOT, own_ports, read_messages

pytestmark = pytest.mark.integration
pytest.importorskip("MAVProxy")

SCENARIO = "ksp"
FLIGHT_S = "20"  # real time: long enough for the whole session, even on a loaded machine
LIST_WITHIN_S = 2.0  # from the request to the last value: the requirement
NEW_KP = 1.5
WAIT_S = 60.0  # the longest any one step may take before the test gives up
# MAVProxy's "watch" lines: an FTP request it sent to the vehicle (its payload is printed raw),
# and an FTP reply it received (as a list)
OUT_FTP = "> FILE_TRANSFER_PROTOCOL {target_network : 0, target_system : 1,"
IN_FTP = r"< FILE_TRANSFER_PROTOCOL \{.*target_system : 255, .*payload : \[((?:\d+, ){12}\d+)"


class Console:
    """MAVProxy as a process: ``send`` writes a command line; ``wait_for`` waits for a line of
    its output (from line ``after`` on) that matches a pattern, and says when it was read."""

    def __init__(self, args: list[str], home):
        env = dict(os.environ, HOME=str(home), PYTHONUNBUFFERED="1")  # no user start-up script
        self.proc = subprocess.Popen([sys.executable, "-m", "MAVProxy.mavproxy", *args],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1,
                                     cwd=home, env=env)
        self.lines: list[tuple[float, str]] = []
        self.ended = False
        self._cond = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append((time.monotonic(), line.rstrip("\n")))
                self._cond.notify_all()
        with self._cond:
            self.ended = True
            self._cond.notify_all()

    def send(self, command: str) -> float:
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        return time.monotonic()

    def wait_for(self, pattern: str, after: int = 0, timeout: float = WAIT_S,
                 ) -> tuple[int, float, re.Match]:
        """(index, time read, match) of the first line from ``after`` on matching ``pattern``."""
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        start = after
        with self._cond:
            while True:
                for i in range(start, len(self.lines)):
                    m = rx.search(self.lines[i][1])
                    if m:
                        return i, self.lines[i][0], m
                start = len(self.lines)
                left = deadline - time.monotonic()
                if self.ended or left <= 0:
                    tail = "\n".join(text for _, text in self.lines[-30:])
                    why = "MAVProxy ended" if self.ended else f"none within {timeout:g} s"
                    raise AssertionError(f"no line matching {pattern!r}: {why}; last:\n{tail}")
                self._cond.wait(left)

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.close()  # end of input: MAVProxy quits
                self.proc.wait(timeout=20)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait(timeout=20)
        self._reader.join(timeout=5)


@pytest.fixture(scope="module")
def table_in_force():
    """{name: value} of the flight's parameters before anything is set, from its law."""
    cfg = make_config(load(SCENARIO))
    state = initial_state(cfg)
    return {p.name: p.get(cfg, state) for p in table(cfg)}


@pytest.fixture(scope="module")
def session(tmp_path_factory, table_in_force):
    out = tmp_path_factory.mktemp("mavproxy")
    home = out / "home"
    home.mkdir()
    (udp,) = own_ports(1)
    mp = Console([f"--master=udpin:127.0.0.1:{udp}", "--no-state", "--nowait"], home)
    run = None
    seen: dict = {}
    log = open(out / "arc-sitl.log", "w+")
    try:
        mp.wait_for(rf"Connect udpin:127\.0\.0\.1:{udp}")
        run = subprocess.Popen(
            [sys.executable, "-m", "bridge.tools.cli", "run", "--scenario", SCENARIO,
             "--mode", "realtime", "--max-time", FLIGHT_S, "--out", str(out / "run"),
             "--no-plot", "--port", str(own_ports(1)[0]), "--gcs", f"udpout:127.0.0.1:{udp}"],
            cwd=ROOT, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT)
        i, t_detected, _ = mp.wait_for(r"Detected vehicle 1:1 on link", timeout=90.0)
        # MAVProxy asks for @PARAM/param.pck over FTP first, is refused, and falls back to the
        # parameter protocol by itself
        i, t_received, m = mp.wait_for(r"Received (\d+) parameters", after=i)
        seen["first_download"] = (int(m.group(1)), t_received - t_detected)

        # MAVProxy prints what it sends (>) and receives (<) of these message types; pymavlink
        # sends at most one PARAM_REQUEST_LIST per 2 s, so the request is the one it prints,
        # which may be later than the command
        mp.send("watch PARAM_REQUEST_LIST PARAM_VALUE FILE_TRANSFER_PROTOCOL")
        mp.wait_for(r"Watching \[", after=i)
        for _ in range(2):
            mark = len(mp.lines)
            t_command = mp.send("param fetch")
            _, _, m = mp.wait_for(r"Requested parameter list( \(ftp\))?$", after=mark)
            if not m.group(1):
                break
            # MAVProxy's param fetch tries FTP again unless an FTP download from this vehicle
            # has failed before (its list may have come from a request it made before it knew
            # the vehicle); refused, it keeps to the parameter protocol
            mp.wait_for(IN_FTP, after=mark)
        i, t_request, _ = mp.wait_for(r"> PARAM_REQUEST_LIST \{target_system : 1", after=mark)
        values, last = {}, t_request
        for name in table_in_force:
            _, t, m = mp.wait_for(rf"< PARAM_VALUE \{{param_id : {name}, param_value : ([^,]+),",
                                  after=i)
            values[name], last = float(m.group(1)), max(last, t)
        seen["listed"], seen["list_s"] = values, last - t_request
        seen["command_to_request_s"] = t_request - t_command

        mark = len(mp.lines)
        mp.send("param show RR_*")
        seen["shown"] = {name: float(mp.wait_for(rf"\b{name}\s+(\S+)$", after=mark)[2].group(1))
                         for name in table_in_force}

        mark = len(mp.lines)
        t_set = mp.send(f"param set RR_KP {NEW_KP}")
        _, t_echo, m = mp.wait_for(r"< PARAM_VALUE \{param_id : RR_KP, param_value : ([^,]+),",
                                   after=mark)
        seen["echo"] = (float(m.group(1)), t_echo - t_set)
        mark = len(mp.lines)
        mp.send("param show RR_KP")
        seen["shown_after_set"] = float(mp.wait_for(r"\bRR_KP\s+(\S+)$", after=mark)[2].group(1))

        # MAVProxy's own first FTP request may have timed out before the flight was up (it
        # retries for 10 s from its start); a request made now must be refused at once
        mark = len(mp.lines)
        mp.send("ftp get @PARAM/param.pck")
        end, _, m = mp.wait_for(r"ftp open failed|FTP: request timed out", after=mark)
        # what MAVProxy sent before it gave up, and the answer it printed (once it has acted
        # on it, so after its verdict)
        sent = [text for _, text in mp.lines[mark:end] if OUT_FTP in text]
        nak = []
        if m.group(0) == "ftp open failed":
            nak = [int(x) for x in mp.wait_for(IN_FTP, after=mark)[2].group(1).split(", ")]
        seen["ftp_get"] = (m.group(0), len(sent), nak)
    finally:
        mp.close()
        if run is not None:
            try:
                run.wait(timeout=120)
            except subprocess.TimeoutExpired:
                run.kill()
                run.wait()
        log.seek(0)
        err = log.read()
        log.close()
    assert run.returncode == 0, err
    return out / "run", seen, json.loads((out / "run" / "summary.json").read_text())


def test_mavproxy_sees_the_vehicle_and_gets_every_parameter(session, table_in_force):
    _, seen, _ = session
    count, _after_detection_s = seen["first_download"]
    assert count == len(table_in_force)
    assert seen["shown"] == pytest.approx(table_in_force, rel=1e-6)  # param show RR_* finds them


def test_the_ftp_request_is_refused_so_mavproxy_falls_back_at_once(session):
    out, seen, _ = session
    outcome, sent, nak = seen["ftp_get"]
    assert outcome == "ftp open failed" and sent == 1  # refused at the first try, no retry
    # seq, session | NAK, size 1, for an OpenFileRO | ... | UnknownCommand
    assert nak[3:6] == [129, 1, 4] and nak[12] == 7
    fsw = FlightLog(out / "flight.mcap").report(c.KEY_FSW_REPORT)
    assert fsw.counters["ftp_naks"] >= 2  # MAVProxy's own request, and this one
    assert fsw.counters["commands_unsupported"] >= 1  # MAVProxy's GET_HOME_POSITION, every 2 s


def test_a_parameter_list_arrives_within_2_s_of_the_request(session, table_in_force):
    _, seen, _ = session
    assert seen["listed"] == pytest.approx(table_in_force, rel=1e-6)
    assert seen["list_s"] <= LIST_WITHIN_S


def test_param_set_takes_effect_and_is_echoed(session):
    _, seen, s = session
    assert seen["echo"][0] == NEW_KP and seen["shown_after_set"] == NEW_KP
    (ch,) = s["param_changes"]
    assert (ch["name"], ch["old"], ch["new"], ch["accepted"]) == ("RR_KP", 1.11, NEW_KP, True)
    assert ch["source"] == "mavlink 255/230"  # MAVProxy's ids


def test_a_clean_link_reports_nothing_dropped_or_lost(session):
    out, _, s = session
    g = s["gcs"]
    assert g["accepted"] > 10
    assert {k: v for k, v in g.items() if k.startswith("dropped_") and v} == {}
    status = [json.loads(d) for _, d in
              read_messages(out / "flight.mcap")["mavlink/bridge/SYS_STATUS"]]
    assert len(status) >= 5
    assert {(st["errors_comm"], st["drop_rate_comm"]) for st in status} == {(0, 0)}
