"""Long runs, kept out of the default suite: ``python -m pytest -m slow``."""

from __future__ import annotations

import json

import pytest

from sitl_helpers import arc_sitl, free_port_pair

pytestmark = [pytest.mark.slow, pytest.mark.integration]


def test_whole_default_flight_in_real_time(tmp_path):
    proc = arc_sitl("run", "--mode", "realtime", "--out", str(tmp_path), "--no-plot",
                    "--port", str(free_port_pair()), timeout=120)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["end_reason"] == "apogee"
    assert s["final_abs_roll_rate_rad_s"] < 0.05
    assert s["control_steps"] > 0.95 * s["sim_time_s"] * 100


def test_three_process_flight_to_landing_at_1khz_imu(tmp_path):
    proc = arc_sitl("run", "--until", "landing", "--imu-rate", "1000", "--out", str(tmp_path),
                    "--no-plot", "--port", str(free_port_pair()), timeout=600)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((tmp_path / "summary.json").read_text())
    assert s["end_reason"] == "landing" and s["dropped_messages"] == 0
    assert s["messages"]["arc/plant/sensors/imu"] == pytest.approx(s["sim_time_s"] * 1000, abs=2)
