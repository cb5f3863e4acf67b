"""OpenIGTLink messages off a byte stream, with pyigtl doing the format.

pyigtl packs and unpacks the messages (header, TRANSFORM / POINT / STRING bodies, CRC-64);
its own server is not used: it serves one client, installs signal handlers and prints
tracebacks. Here every message is checked before it is believed: the body size is bounded
(:data:`MAX_BODY_BYTES`), the CRC-64 of the body must match the header's, and the type must
be one pyigtl knows. A message that fails is reported as :class:`WireError` and the stream
goes on at the next header (the size field says where it is); a header that cannot be trusted
(an HTTP request, an unknown header version, a size above the bound) ends the connection.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from pyigtl.messages import CRC64, MessageBase

from app.errors import AppError

HEADER_BYTES = MessageBase.IGTL_HEADER_SIZE
"""OpenIGTLink header size (58 bytes)."""
MAX_BODY_BYTES = 1 << 20
"""Largest body accepted (1 MiB); a TRANSFORM is 48 bytes, a POINT list of 64 some 9 kB."""
_HEADER = struct.Struct("> H 12s 20s II Q Q")
HEADER_VERSIONS = (1, 2, 3)
"""OpenIGTLink header versions accepted (1 and 2 are in use; 3 is reserved for the next)."""
_HTTP_STARTS = (b"GET ", b"POST", b"PUT ", b"HEAD", b"OPTI", b"DELE", b"PATC", b"CONN",
                b"TRAC", b"PRI ")
# Any web page the workstation's browser opens can send an HTTP request to this port on
# 127.0.0.1 (fetch, a form, an image URL): such bytes are refused by their first four, before
# any field of them is read as a header.


class WireError(AppError):
    """A message that was skipped (bad CRC, unknown type, undecodable body)."""


class StreamBroken(AppError):
    """A header whose size cannot be trusted: the connection must end."""


@dataclass(frozen=True)
class Header:
    """The fields of an OpenIGTLink header that matter here."""

    version: int
    message_type: str
    device_name: str
    body_size: int
    crc: int


def parse_header(raw: bytes) -> Header:
    """Decode a 58-byte header.

    Raises:
        StreamBroken: an HTTP request (a web page reaching the port), a header version other
            than :data:`HEADER_VERSIONS`, a body size above :data:`MAX_BODY_BYTES`, or
            undecodable names.
    """
    if raw[:4] in _HTTP_STARTS:
        raise StreamBroken("an HTTP request on the OpenIGTLink port (a web page or a "
                           "misconfigured client?): refused")
    version, mtype, device, _, _, size, crc = _HEADER.unpack(raw)
    if version not in HEADER_VERSIONS:
        raise StreamBroken(f"header version {version} is not OpenIGTLink's "
                           f"({', '.join(map(str, HEADER_VERSIONS))})")
    if size > MAX_BODY_BYTES:
        raise StreamBroken(f"a body of {size} bytes is above the {MAX_BODY_BYTES} byte limit")
    try:
        mtype_s = mtype.decode("ascii").rstrip(" \t\r\n\0")
        device_s = device.decode("utf-8").rstrip(" \t\r\n\0")
    except UnicodeDecodeError:
        raise StreamBroken("a header whose type or device name is not text") from None
    return Header(version, mtype_s, device_s, size, crc)


def decode(header: Header, raw_header: bytes, body: bytes) -> Any:
    """The pyigtl message of ``header`` and ``body``.

    Raises:
        WireError: CRC mismatch, a type pyigtl does not know, or a body it cannot unpack.
    """
    if CRC64(body) != header.crc:
        raise WireError(f"{header.message_type} from {header.device_name!r}: CRC mismatch")
    message = MessageBase.create_message(header.message_type)
    if message is None:
        raise WireError(f"unknown message type {header.message_type!r} from "
                        f"{header.device_name!r}")
    try:
        message.unpack(MessageBase.parse_header(raw_header), body)
    except Exception as exc:  # pyigtl raises several kinds on a malformed body
        raise WireError(f"{header.message_type} from {header.device_name!r} could not be "
                        f"decoded: {type(exc).__name__}") from None
    return message
