"""MAVLink FTP answered as PX4's server answers a vehicle with no files: every request gets a
prompt ACK or NAK, so a client (MAVProxy's parameter fetch, QGC's metadata download) falls back
at once instead of waiting for its FTP timeout.

PX4 replies to requests for its own system (or 0) and component (or 0), with the request's
sequence number + 1, ``req_opcode`` = the request's opcode and, in a NAK, one data byte with the
error. Here the filesystem is empty and read-only: kCmdNone and kCmdResetSessions are ACKed (as
PX4 does with no open session); opening, listing, CRC or removing a path is FileNotFound;
creating or writing is FileProtected; reading or terminating a session is InvalidSession; an
unknown opcode is UnknownCommand. AUTOPILOT_VERSION does not advertise the FTP capability.
"""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as mavlink

_HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst, pad, offset
PAYLOAD_LEN = 251
MAX_DATA = PAYLOAD_LEN - _HEADER.size
ACK, NAK = 128, 129

NONE, TERMINATE, RESET, LIST, OPEN_RO, READ, CREATE, WRITE = range(8)
REMOVE_FILE, CREATE_DIR, REMOVE_DIR, OPEN_WO, TRUNCATE, RENAME, CRC32, BURST = range(8, 16)

ERR_INVALID_DATA_SIZE = 3
ERR_INVALID_SESSION = 4
ERR_UNKNOWN_COMMAND = 7
ERR_FILE_PROTECTED = 9
ERR_FILE_NOT_FOUND = 10

_ERRORS = {
    TERMINATE: ERR_INVALID_SESSION,
    READ: ERR_INVALID_SESSION,
    BURST: ERR_INVALID_SESSION,
    WRITE: ERR_INVALID_SESSION,
    LIST: ERR_FILE_NOT_FOUND,
    OPEN_RO: ERR_FILE_NOT_FOUND,
    REMOVE_FILE: ERR_FILE_NOT_FOUND,
    REMOVE_DIR: ERR_FILE_NOT_FOUND,
    TRUNCATE: ERR_FILE_NOT_FOUND,
    RENAME: ERR_FILE_NOT_FOUND,
    CRC32: ERR_FILE_NOT_FOUND,
    CREATE: ERR_FILE_PROTECTED,
    OPEN_WO: ERR_FILE_PROTECTED,
    CREATE_DIR: ERR_FILE_PROTECTED,
}
_ACKED = frozenset({NONE, RESET})


def addressed(sysid: int, msg) -> bool:
    return msg.target_system in (0, sysid) and msg.target_component in (0, 1)


def reply(msg, src_system: int, src_component: int):
    """The FILE_TRANSFER_PROTOCOL answering request ``msg`` (sent by src_system/component)."""
    payload = bytes(msg.payload)
    seq, session, opcode, size, _, _, _, offset = _HEADER.unpack_from(payload)
    if size > MAX_DATA:
        error = ERR_INVALID_DATA_SIZE
    elif opcode in _ACKED:
        error = None
    else:
        error = _ERRORS.get(opcode, ERR_UNKNOWN_COMMAND)
    kind, data = (ACK, b"") if error is None else (NAK, bytes([error]))
    header = _HEADER.pack((seq + 1) & 0xFFFF, session, kind, len(data), opcode, 0, 0, offset)
    body = (header + data).ljust(PAYLOAD_LEN, b"\0")
    return mavlink.MAVLink_file_transfer_protocol_message(0, src_system, src_component, body)


def nak_error(msg) -> int | None:
    """The error byte of a NAK (None for an ACK): for tests and logs."""
    payload = bytes(msg.payload)
    opcode = payload[3]
    return payload[_HEADER.size] if opcode == NAK else None
