"""The datagram format of the real loop, version 1 (little-endian).

======  =====  ============================================================
offset  bytes  field
======  =====  ============================================================
0       4      magic ``b"CPSM"``
4       1      version (1)
5       1      link: 0 state (sensor -> controller), 1 sequence (controller
               -> actuator), 2 input (actuator -> plant)
6       1      flags: bit 0 set when a tag follows the payload
7       1      reserved, 0
8       4      sequence number (uint32): the sender's step when it sent
12      4      stamp k (int32): the sample time the payload belongs to
16      8      send time (int64, ``CLOCK_MONOTONIC`` ns, shared by the nodes)
24      2      payload length in float64 values (uint16)
26      2      reserved, 0
28      8 n    payload, float64
28+8n   16     tag (with a key): HMAC-SHA256 of bytes 0 .. 28+8n-1, truncated
======  =====  ============================================================

A state packet carries ``[x(k); u(k-1)]`` (the input is the constrained QP's
``u_prev``), a sequence packet the ``M x m`` sequence row-major, an input packet
``u(k)``. :func:`decode` rejects, with a reason from :data:`REASONS`, anything that is
not exactly such a datagram; it never raises on bad bytes.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from dataclasses import dataclass, field
from enum import Enum, IntEnum

import numpy as np

__all__ = [
    "Packet",
    "Link",
    "Reason",
    "encode",
    "decode",
    "REASONS",
    "LINKS",
    "HEADER",
    "TAG_BYTES",
    "VERSION",
]

MAGIC = b"CPSM"
VERSION = 1
HEADER = struct.Struct("<4sBBBBIiqHH")
TAG_BYTES = 16
SIGNED = 0x01


class Link(IntEnum):
    """The link byte of a datagram: what it carries."""

    STATE = 0  #: sensor -> controller: ``[x(k); u(k-1)]``
    SEQUENCE = 1  #: controller -> actuator: the ``M x m`` sequence
    INPUT = 2  #: actuator -> plant: ``u(k)``


class Reason(str, Enum):
    """Why a datagram was rejected (the value is what counts and logs record)."""

    TRUNCATED = "truncated"
    BAD_MAGIC = "bad_magic"
    BAD_VERSION = "bad_version"
    BAD_LINK = "bad_link"
    BAD_LENGTH = "bad_length"
    UNSIGNED = "unsigned"
    BAD_TAG = "bad_tag"
    NOT_FINITE = "not_finite"
    WRONG_LINK = "wrong_link"
    WRONG_SIZE = "wrong_size"
    DUPLICATE = "duplicate"
    STALE = "stale"


LINKS = tuple(link.name.lower() for link in Link)
#: Every reason's value, in order.
REASONS = tuple(reason.value for reason in Reason)


@dataclass(frozen=True)
class Packet:
    """One decoded datagram.

    Parameters
    ----------
    link : Link
        What it carries.
    seq : int
        The sender's step.
    stamp : int
        The sample time of the payload.
    sent_ns : int
        Send time, ``CLOCK_MONOTONIC`` nanoseconds.
    payload : numpy.ndarray
        The values.
    raw : bytes
        The datagram as received (a relay forwards it unchanged).
    """

    link: Link
    seq: int
    stamp: int
    sent_ns: int
    payload: np.ndarray
    raw: bytes = field(default=b"", repr=False)  #: the datagram as received (a relay forwards it unchanged)


def encode(
    link: int, seq: int, stamp: int, sent_ns: int, payload: np.ndarray, key: bytes | None = None
) -> bytes:
    """The datagram of one packet, signed when a key is given.

    Parameters
    ----------
    link : Link or int
        What it carries (a forger may pass any byte).
    seq : int
        Sequence number (the sender's step).
    stamp : int
        The sample time of the payload.
    sent_ns : int
        Send time, ``CLOCK_MONOTONIC`` nanoseconds.
    payload : numpy.ndarray
        The values.
    key : bytes, optional
        HMAC-SHA256 key.

    Returns
    -------
    bytes
        The datagram.
    """
    values = np.ascontiguousarray(payload, dtype="<f8")
    header = HEADER.pack(
        MAGIC, VERSION, link, SIGNED if key else 0, 0, seq & 0xFFFFFFFF, stamp, sent_ns, values.size, 0
    )
    body = header + values.tobytes()
    if key:
        body += hmac.new(key, body, hashlib.sha256).digest()[:TAG_BYTES]
    return body


def decode(data: bytes, key: bytes | None = None) -> Packet | Reason:
    """The packet in ``data``, or the reason it is rejected.

    With a key, an unsigned datagram or a wrong tag is rejected; without one, a signed
    datagram is accepted and its tag ignored.

    Parameters
    ----------
    data : bytes
        A datagram as received.
    key : bytes, optional
        HMAC-SHA256 key.

    Returns
    -------
    Packet or Reason
        Never raises on bad bytes.
    """
    if len(data) < HEADER.size:
        return Reason.TRUNCATED
    magic, version, link, flags, _, seq, stamp, sent_ns, count, _ = HEADER.unpack_from(data)
    if magic != MAGIC:
        return Reason.BAD_MAGIC
    if version != VERSION:
        return Reason.BAD_VERSION
    if link >= len(Link):
        return Reason.BAD_LINK
    signed = bool(flags & SIGNED)
    end = HEADER.size + 8 * count
    if len(data) != end + (TAG_BYTES if signed else 0):
        return Reason.BAD_LENGTH
    if key:
        if not signed:
            return Reason.UNSIGNED
        expected = hmac.new(key, data[:end], hashlib.sha256).digest()[:TAG_BYTES]
        if not hmac.compare_digest(expected, data[end:]):
            return Reason.BAD_TAG
    payload = np.frombuffer(data, dtype="<f8", count=count, offset=HEADER.size).astype(float)
    if not np.all(np.isfinite(payload)):
        return Reason.NOT_FINITE
    return Packet(Link(link), int(seq), int(stamp), int(sent_ns), payload, bytes(data))
