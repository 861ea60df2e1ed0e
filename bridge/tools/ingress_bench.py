"""``python -m bridge.tools.ingress_bench``: how many frames per second ``Ingress.feed`` takes on
this machine, for a ground station's link (PARAM_SET and HEARTBEAT), unsigned and signed, clean and
with a quarter of the traffic junk (bad CRCs, cut-short frames, garbage bytes).

The bridge's links need about 300 frames/s (a 100 Hz fin command of two frames plus telemetry
and a ground station); the figure says how much CPU is left.
"""

from __future__ import annotations

import argparse
import random
import time

from bridge.wire.ingress import Ingress
from bridge.wire.mavlink import Encoder
from bridge.wire.signing import Signing

KEY = bytes(range(1, 33))
GCS_TYPES = {"HEARTBEAT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"}


def _traffic(n: int, signed: bool, junk: bool, seed: int = 1) -> list[bytes]:
    rng = random.Random(seed)
    enc = Encoder(system_id=255, component_id=190, signing_key=KEY if signed else None)
    out = []
    for k in range(n):
        if k % 4 == 0:
            f = enc.heartbeat()
        else:
            f = enc.encode(enc.mav.param_set_encode(1, 1, b"KP", rng.random(), 9))
        if junk and k % 4 == 3:
            b = bytearray(f)
            how = k % 3
            if how == 0:
                b[rng.randrange(1, len(b))] ^= 0x10
            elif how == 1:
                b = b[:rng.randrange(1, len(b))]
            else:
                b = bytearray(rng.randbytes(12))
            f = bytes(b)
        out.append(f)
    return out


def frames_per_s(signed: bool, junk: bool, n: int = 20_000) -> float:
    """Datagrams of one frame each through ``Ingress.feed``, frames offered per second."""
    datagrams = _traffic(n, signed, junk)
    signing = Signing(KEY) if signed else None
    ing = Ingress(accept=GCS_TYPES, sources=[(255, None)], signing=signing, datagrams=True)
    t = time.perf_counter()
    for d in datagrams:
        ing.feed(d)
    return n / (time.perf_counter() - t)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bridge.tools.ingress_bench", description=__doc__)
    ap.add_argument("--frames", type=int, default=20_000)
    args = ap.parse_args(argv)
    for signed in (False, True):
        for junk in (False, True):
            rate = frames_per_s(signed, junk, args.frames)
            print(f"{'signed' if signed else 'unsigned':9} {'25 % junk' if junk else 'clean':9} "
                  f"{rate:9,.0f} frames/s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
