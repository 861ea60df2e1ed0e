"""A scripted flight computer on a HIL socket line, for the tests of faults: pymavlink's own
connection (``mavutil.mavlink_connection``, any of its strings) as system 1, component 1.

It sends HEARTBEAT once a second of the wall clock and answers every control-period HIL_SENSOR
with ACTUATOR_OUTPUT_STATUS (``time_usec`` = the sample's, every fin at ``--fin-deg``), until
the bridge's end-of-flight STATUSTEXT, which it answers with its sample count and ``done``.
What it does wrong, on purpose:

  --hang-after N          after N answers, stop dead (SIGSTOP itself: no answers, no heartbeat)
  --mute-after N          after N answers, answer nothing more; the heartbeat goes on
  --late S                answer each sample S seconds late
  --garbage               with each answer, in the same write: garbage bytes, the answer with a
                          broken CRC, one from system 7, one for a sample never sent
  --garbage-only-after N  after N answers, nothing but garbage (no answers, no heartbeat)

    python tests/hil_peer.py udpout:127.0.0.1:PORT [options]
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time

os.environ["MAVLINK20"] = "1"

END_TEXT = "arc-sitl: flight over"  # bridge.wire.hil_protocol.END_TEXT
GARBAGE = b"\x00\xfd\x07garbage\xfe\x01\xfd"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("url")
    ap.add_argument("--fin-deg", type=float, default=5.0)
    ap.add_argument("--fins", type=int, default=2)
    ap.add_argument("--control-us", type=int, default=10_000)
    ap.add_argument("--hang-after", type=int, default=None)
    ap.add_argument("--mute-after", type=int, default=None)
    ap.add_argument("--late", type=float, default=0.0)
    ap.add_argument("--garbage", action="store_true")
    ap.add_argument("--garbage-only-after", type=int, default=None)
    args = ap.parse_args()

    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as mavlink2

    conn = mavutil.mavlink_connection(args.url, source_system=1, source_component=1,
                                      dialect="common")
    mav = conn.mav
    other = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
    fin = math.radians(args.fin_deg)
    fins = [fin] * args.fins + [0.0] * (32 - args.fins)
    active = (1 << args.fins) - 1
    print(f"hil_peer: pid {os.getpid()} on {args.url}", file=sys.stderr, flush=True)

    def packed(msg) -> bytes:
        buf = msg.pack(mav)
        mav.seq = (mav.seq + 1) % 256
        return buf

    def answer(t_us: int) -> None:
        if not args.garbage:
            conn.write(packed(mav.actuator_output_status_encode(t_us, active, fins)))
            return
        never = packed(mav.actuator_output_status_encode(t_us + 999_000_000, active, fins))
        good = packed(mav.actuator_output_status_encode(t_us, active, fins))
        bad = bytearray(good)
        bad[-1] ^= 0xFF
        wrong = other.actuator_output_status_encode(t_us, active, fins).pack(other)
        conn.write(GARBAGE + bytes(bad) + wrong + never + good)

    answered = samples = 0
    due: list[tuple[float, int]] = []  # (wall time, time_usec) of the late answers
    next_hb = time.monotonic()
    last_data = time.monotonic()
    while time.monotonic() - last_data < 30.0:
        now = time.monotonic()
        only_garbage = args.garbage_only_after is not None and \
            answered >= args.garbage_only_after
        if now >= next_hb:
            next_hb += 1.0
            conn.write(GARBAGE if only_garbage else
                       packed(mav.heartbeat_encode(mavlink2.MAV_TYPE_ROCKET,
                                                   mavlink2.MAV_AUTOPILOT_GENERIC, 0, 0,
                                                   mavlink2.MAV_STATE_ACTIVE)))
        while due and due[0][0] <= now:
            answer(due.pop(0)[1])
        wait = min([next_hb - now, 0.05] + [t - now for t, _ in due[:1]])
        msg = conn.recv_match(type=["HIL_SENSOR", "STATUSTEXT"], blocking=True,
                              timeout=max(wait, 0.0005))
        if msg is None:
            continue
        last_data = time.monotonic()
        if msg.get_type() == "STATUSTEXT":
            if msg.text == END_TEXT:
                for _, t_us in due:  # the answers still on their way, then the counters
                    answer(t_us)
                conn.write(packed(mav.named_value_int_encode(0, b"samples", samples))
                           + packed(mav.named_value_int_encode(0, b"done", 0)))
                time.sleep(0.2)  # a TCP stream closed at once may lose its last bytes
                return 0
            continue
        samples += 1
        if msg.time_usec % args.control_us:
            continue
        if args.mute_after is not None and answered >= args.mute_after:
            continue
        if only_garbage:
            conn.write(GARBAGE)
            continue
        answered += 1
        if args.late:
            due.append((time.monotonic() + args.late, msg.time_usec))
        else:
            answer(msg.time_usec)
        if args.hang_after is not None and answered >= args.hang_after:
            print(f"hil_peer: hanging after {answered} answers", file=sys.stderr, flush=True)
            os.kill(os.getpid(), signal.SIGSTOP)
    print("hil_peer: no data for 30 s", file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
