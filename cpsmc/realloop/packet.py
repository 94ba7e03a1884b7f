"""The datagram format of the real loop, version 2 (little-endian).

======  =====  ============================================================
offset  bytes  field
======  =====  ============================================================
0       4      magic ``b"CPSM"``
4       1      version (2)
5       1      link: 0 state (sensor -> controller), 1 sequence (controller
               -> actuator), 2 input (actuator -> plant)
6       1      flags: bit 0 set when a tag follows the payload
7       1      source role (:class:`Role`)
8       1      destination role
9       3      reserved, 0
12      16     run nonce: fresh random bytes of this run
28      4      sequence number (uint32): the sender's step when it sent
32      4      stamp k (int32): the sample time the payload belongs to
36      8      send time (int64, ``CLOCK_MONOTONIC`` ns, shared by the nodes)
44      2      payload length in float64 values (uint16)
46      2      reserved, 0
48      8 n    payload, float64
48+8n   16     tag (with a key): HMAC-SHA256 of bytes 0 .. 48+8n-1, truncated
======  =====  ============================================================

A state packet carries ``[x(k); u(k-1)]`` (the input is the constrained QP's
``u_prev``), a sequence packet the ``M x m`` sequence row-major, an input packet
``u(k)``. The tag covers the run nonce and the hop (source and destination), so with a
key a datagram of another run, or one sent on another hop, cannot pass for a genuine
one. :func:`decode` rejects, with a reason from :class:`Reason`, anything that is not
exactly the datagram expected; the cheap checks come before the tag, and it never
raises on bad bytes.
"""

from __future__ import annotations

import hashlib
import hmac
import struct
from dataclasses import dataclass
from enum import Enum, IntEnum

import numpy as np

__all__ = [
    "Packet",
    "Link",
    "Role",
    "HOPS",
    "Reason",
    "encode",
    "decode",
    "quick_reason",
    "REASONS",
    "LINKS",
    "HEADER",
    "TAG_BYTES",
    "NONCE_BYTES",
    "VERSION",
    "datagram_bytes",
]

MAGIC = b"CPSM"
VERSION = 2
HEADER = struct.Struct("<4sBBBBB3x16sIiqH2x")
TAG_BYTES = 16
NONCE_BYTES = 16
SIGNED = 0x01


class Role(IntEnum):
    """Who sends or receives a datagram: the five processes of the loop."""

    PLANT = 0  #: the plant and its sensor
    SC = 1  #: the sensor-to-controller relay
    CONTROLLER = 2
    CA = 3  #: the controller-to-actuator relay
    ACTUATOR = 4


#: The hops of the loop: (source, destination) -> the link it carries.
HOPS = {
    (Role.PLANT, Role.SC): 0,
    (Role.SC, Role.CONTROLLER): 0,
    (Role.CONTROLLER, Role.CA): 1,
    (Role.CA, Role.ACTUATOR): 1,
    (Role.ACTUATOR, Role.PLANT): 2,
}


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
    WRONG_RUN = "wrong_run"  #: another run's nonce: a datagram recorded earlier and replayed
    WRONG_HOP = "wrong_hop"  #: sent on another hop: misrouted, or forwarded past a relay
    NOT_FINITE = "not_finite"
    WRONG_LINK = "wrong_link"
    WRONG_SIZE = "wrong_size"
    REPLAYED = "replayed"  #: a sequence number this receiver already accepted in this run
    OUT_OF_RANGE = "out_of_range"  #: a sequence number outside the run's steps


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
    source, destination : Role
        The hop it was sent on.
    """

    link: Link
    seq: int
    stamp: int
    sent_ns: int
    payload: np.ndarray
    source: Role = Role.PLANT
    destination: Role = Role.SC


def datagram_bytes(values: int, signed: bool = True) -> int:
    """The size of a datagram that carries ``values`` float64 values.

    Parameters
    ----------
    values : int
        Payload length: ``n + m`` for a state packet, ``M m`` for a sequence.
    signed : bool
        Whether the tag follows (the loop runs with a key).
    """
    return HEADER.size + 8 * values + (TAG_BYTES if signed else 0)


def encode(
    link: int,
    seq: int,
    stamp: int,
    sent_ns: int,
    payload: np.ndarray,
    key: bytes | None = None,
    *,
    run: bytes = bytes(NONCE_BYTES),
    hop: tuple[int, int] = (Role.PLANT, Role.SC),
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
    run : bytes
        The run nonce (:data:`NONCE_BYTES` bytes).
    hop : (Role, Role)
        Source and destination.

    Returns
    -------
    bytes
        The datagram.
    """
    values = np.ascontiguousarray(payload, dtype="<f8")
    header = HEADER.pack(
        MAGIC,
        VERSION,
        link,
        SIGNED if key else 0,
        hop[0],
        hop[1],
        run,
        seq & 0xFFFFFFFF,
        stamp,
        sent_ns,
        values.size,
    )
    body = header + values.tobytes()
    if key:
        body += hmac.new(key, body, hashlib.sha256).digest()[:TAG_BYTES]
    return body


#: Byte ranges of the header fields :func:`quick_reason` compares (HEADER's layout).
_MAGIC_AND_VERSION = slice(0, 5)
_HOP = slice(7, 9)
_NONCE = slice(12, 12 + NONCE_BYTES)


def quick_reason(data: bytes, run: bytes, hop: tuple[int, int]) -> Reason | None:
    """Whether ``data`` can be this run's datagram on ``hop``, by comparing the bytes of
    the magic and version, the run nonce and the hop at their fixed offsets: a compare of
    23 bytes, no unpacking. None if they match (then only :func:`decode` can tell); else
    the first of those checks that fails, in :func:`decode`'s order (which may name
    another reason first for a datagram wrong in several ways).

    Parameters
    ----------
    data : bytes
        A datagram as received.
    run : bytes
        The run nonce.
    hop : (int, int)
        The expected source and destination roles.
    """
    if len(data) < HEADER.size:
        return Reason.TRUNCATED
    head = data[_MAGIC_AND_VERSION]
    if head[:4] != MAGIC:
        return Reason.BAD_MAGIC
    if head[4] != VERSION:
        return Reason.BAD_VERSION
    if data[_NONCE] != run:
        return Reason.WRONG_RUN
    if data[_HOP] != bytes(hop):
        return Reason.WRONG_HOP
    return None


def decode(
    data: bytes,
    key: bytes | None = None,
    *,
    run: bytes | None = None,
    hop: tuple[int, int] | None = None,
    size: int | None = None,
) -> Packet | Reason:
    """The packet in ``data``, or the reason it is rejected.

    The checks that cost nothing come first (length, magic, version, run, hop, payload
    size), the tag last, so a flood of junk costs no HMAC. With a key, an unsigned
    datagram or a wrong tag is rejected; without one, a signed datagram is accepted and
    its tag ignored (nothing is authenticated then: the run and hop only filter
    accidents).

    Parameters
    ----------
    data : bytes
        A datagram as received.
    key : bytes, optional
        HMAC-SHA256 key.
    run : bytes, optional
        The expected run nonce (any, if not given).
    hop : (Role, Role), optional
        The expected source and destination (any, if not given).
    size : int, optional
        The expected number of payload values (any, if not given).

    Returns
    -------
    Packet or Reason
        Never raises on bad bytes.
    """
    if len(data) < HEADER.size:
        return Reason.TRUNCATED
    magic, version, link, flags, source, destination, nonce, seq, stamp, sent_ns, count = HEADER.unpack_from(
        data
    )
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
    if key and not signed:
        return Reason.UNSIGNED
    if run is not None and nonce != run:
        return Reason.WRONG_RUN
    if hop is not None and (source, destination) != tuple(hop):
        return Reason.WRONG_HOP
    if (source, destination) not in HOPS or HOPS[(source, destination)] != link:
        return Reason.WRONG_LINK
    if size is not None and count != size:
        return Reason.WRONG_SIZE
    if key:
        expected = hmac.new(key, data[:end], hashlib.sha256).digest()[:TAG_BYTES]
        if not hmac.compare_digest(expected, data[end:]):
            return Reason.BAD_TAG
    payload = np.frombuffer(data, dtype="<f8", count=count, offset=HEADER.size).astype(float)
    if not np.all(np.isfinite(payload)):
        return Reason.NOT_FINITE
    return Packet(Link(link), int(seq), int(stamp), int(sent_ns), payload, Role(source), Role(destination))
