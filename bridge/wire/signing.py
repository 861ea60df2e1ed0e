"""MAVLink 2 message signing (https://mavlink.io/en/guide/message_signing.html), checked here
rather than by pymavlink.

A signed frame carries 13 bytes after its CRC: link id (1), timestamp (6, little-endian, 10 us
units since 2015-01-01 00:00 UTC) and signature (6), the first 48 bits of
``SHA-256(secret_key + header + payload + CRC + link id + timestamp)``.

pymavlink's receiving side (``MAVLink.check_signature`` and ``decode``, 2.4.x) is not used,
because of three weaknesses:

- it stores a stream's timestamp *before* it compares the signature, so one frame with a wrong
  signature and a far-future timestamp makes every later genuine frame look replayed;
- it returns frames of unknown message ids (``MAVLink_unknown``) before checking the CRC or the
  signature at all;
- a wrong signature is still accepted when ``allow_unsigned_callback`` says yes to the message
  id, so "which unsigned messages may pass" also decides which forged ones may.

Here a timestamp is committed only for a frame that is accepted in every respect (see
``bridge.wire.ingress.Ingress``), frames of unknown ids are always dropped, and a frame that
carries a signature is judged by it alone. Sending is pymavlink's (``Encoder``), which is
correct.

The key file holds the 32-byte secret as 64 hexadecimal characters (surrounding whitespace and
one trailing newline allowed), e.g. ``openssl rand -hex 32 > gcs.key``. ``key_from_passphrase``
gives the key MAVProxy's ``signing setup PASSPHRASE`` uses (SHA-256 of the passphrase), to
write such a file for a link to MAVProxy.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

KEY_LEN = 32
SIGNATURE_BLOCK_LEN = 13  # link id, timestamp, signature
EPOCH_2015_UNIX_S = 1_420_070_400
TICKS_PER_S = 100_000  # timestamp units: 10 us
ONE_MINUTE = 60 * TICKS_PER_S  # the spec's limit for a timestamp behind the local clock
TIMESTAMP_MAX = (1 << 48) - 1


class SigningKeyError(Exception):
    """A configured signing key file that cannot be used; the message names the file."""


def timestamp_now() -> int:
    """The signing clock: 10 us units since 2015-01-01 00:00 UTC, from the system clock."""
    return int((time.time() - EPOCH_2015_UNIX_S) * TICKS_PER_S)


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy derives from a passphrase (``signing setup``)."""
    return hashlib.sha256(passphrase.encode()).digest()


def load_signing_key(path: str | Path) -> bytes:
    """Read a key file (64 hex characters). Raises ``SigningKeyError`` naming the file when it
    is missing, unreadable, empty or malformed: a configured key that cannot be read must stop
    the program, never leave the link unprotected."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise SigningKeyError(f"signing key file {p}: no such file") from None
    except IsADirectoryError:
        raise SigningKeyError(f"signing key file {p}: is a directory") from None
    except OSError as e:
        raise SigningKeyError(f"signing key file {p}: cannot read it ({e.strerror})") from None
    try:
        text = raw.decode("ascii").strip()
    except UnicodeDecodeError:
        raise SigningKeyError(
            f"signing key file {p}: not text; expected {2 * KEY_LEN} hex characters "
            f"(a raw binary key is not accepted)") from None
    if not text:
        raise SigningKeyError(f"signing key file {p}: empty")
    if len(text) != 2 * KEY_LEN:
        raise SigningKeyError(
            f"signing key file {p}: {len(text)} characters, expected {2 * KEY_LEN} hex "
            f"characters ({KEY_LEN} bytes)")
    try:
        key = bytes.fromhex(text)
    except ValueError:
        raise SigningKeyError(
            f"signing key file {p}: not hexadecimal; expected {2 * KEY_LEN} characters "
            f"0-9, a-f") from None
    if key == bytes(KEY_LEN):
        raise SigningKeyError(f"signing key file {p}: the key is all zeros")
    return key


@dataclass(frozen=True)
class Signing:
    """What a receiving link requires once signing is configured.

    - ``key``: the 32-byte secret.
    - ``unsigned_types``: message type names accepted without a signature (none by default;
      the spec allows e.g. RADIO_STATUS). A frame that *carries* a signature must always be
      correctly signed, whatever its type.
    - ``max_behind``: a timestamp more than this behind the local signing clock is rejected
      (the spec's one minute, in 10 us units). The local clock is the later of ``clock()`` and
      the newest timestamp accepted.
    - ``max_ahead``: optionally also reject timestamps more than this ahead of the local clock.
      The spec has no such rule (a peer's clock may be ahead of ours), so it is off by default.
    - ``clock``: the local signing clock, ``timestamp_now`` unless a test sets one.
    """

    key: bytes
    unsigned_types: frozenset[str] = frozenset()
    max_behind: int = ONE_MINUTE
    max_ahead: int | None = None
    clock: Callable[[], int] = field(default=timestamp_now, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.key, bytes | bytearray) or len(self.key) != KEY_LEN:
            raise ValueError(f"signing key must be {KEY_LEN} bytes")
        object.__setattr__(self, "key", bytes(self.key))
        object.__setattr__(self, "unsigned_types", frozenset(self.unsigned_types))


def signature_of(key: bytes, signed_part: bytes) -> bytes:
    """The 6 signature bytes over a frame's bytes up to and including its timestamp."""
    return hashlib.sha256(key + signed_part).digest()[:6]


def signature_fields(frame: bytes) -> tuple[int, int]:
    """(link id, timestamp) of a signed frame."""
    return frame[-13], int.from_bytes(frame[-12:-6], "little")


def signature_ok(key: bytes, frame: bytes) -> bool:
    """Whether a signed frame's last 6 bytes are its signature under ``key``."""
    return hashlib.sha256(key + frame[:-6]).digest()[:6] == frame[-6:]


def sign(key: bytes, unsigned_frame: bytes, link_id: int, timestamp: int) -> bytes:
    """Append a signature block to a frame whose header already has the signed flag set (the
    flag is covered by the CRC, so it must be set before the CRC is computed)."""
    if not 0 <= timestamp <= TIMESTAMP_MAX:
        raise ValueError(f"signing timestamp {timestamp} outside 48 bits")
    body = bytes(unsigned_frame) + bytes((link_id & 0xFF,)) + timestamp.to_bytes(6, "little")
    return body + signature_of(key, body)
