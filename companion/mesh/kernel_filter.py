"""A socket filter that sheds obvious junk in the kernel, before it can fill the mesh socket.

A flood of small or foreign datagrams fills the socket's receive buffer faster than Python can
read it, and the kernel then drops genuine neighbour packets with the junk (14 of 1,590 in a
100,000-datagram flood at a lockstep follower). A classic BPF program attached with
``SO_ATTACH_FILTER`` keeps only datagrams of exactly the mesh packet's size that start with its
magic, version and this fleet's hash, so those never take buffer space; everything else is
counted by the kernel as a drop of this socket (``/proc/net/udp``, read by
:func:`kernel_drops`). What passes is still verified in full (tag, replay, freshness) by
:mod:`.verify`: the filter only decides what is worth queueing.

For a UDP socket the filter sees the datagram from its UDP header: the length includes the
header's 8 bytes and the payload starts at offset 8. Linux only; elsewhere nothing is attached.
"""

from __future__ import annotations

import ctypes
import os
import socket
import struct

SO_ATTACH_FILTER = getattr(socket, "SO_ATTACH_FILTER", 26)
UDP_HEADER = 8

_LD_LEN = 0x80  # A <- datagram length
_LDW, _LDH, _LDB = 0x20, 0x28, 0x30  # A <- word / half / byte at k (network order)
_JEQ = 0x15  # pc += (A == k) ? jt : jf
_RET = 0x06


def program(packet_size: int, magic: bytes, version: int, fleet: int) -> list[tuple]:
    """The filter's instructions (code, jt, jf, k): accept a packet of ``packet_size`` payload
    bytes with that header, drop the rest."""
    checks = [
        (_LD_LEN, 0),
        (None, UDP_HEADER + packet_size),
        (_LDH, UDP_HEADER),
        (None, int.from_bytes(magic, "big")),
        (_LDB, UDP_HEADER + 2),
        (None, version),
        (_LDW, UDP_HEADER + 4),
        (None, fleet),
    ]
    drop = len(checks) + 1
    out = []
    for i, (code, k) in enumerate(checks):
        if code is None:  # compare: fall through on a match, else to the drop
            out.append((_JEQ, 0, drop - i - 1, k))
        else:
            out.append((code, 0, 0, k))
    out += [(_RET, 0, 0, 0xFFFFFFFF), (_RET, 0, 0, 0)]
    return out


def attach(sock: socket.socket, packet_size: int, magic: bytes, version: int, fleet: int) -> bool:
    """Attach the filter; False where the platform has no socket filters (nothing attached)."""
    if not hasattr(socket, "AF_PACKET"):  # not Linux
        return False
    code = program(packet_size, magic, version, fleet)
    raw = b"".join(struct.pack("HBBI", *ins) for ins in code)
    buf = ctypes.create_string_buffer(raw, len(raw))
    fprog = struct.pack("HL", len(code), ctypes.addressof(buf))  # struct sock_fprog
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER, fprog)
    except OSError:
        return False
    return True  # the kernel copied the program: buf may go


def kernel_drops(sock: socket.socket | None) -> int | None:
    """Datagrams the kernel dropped for this socket (filtered or buffer full), from
    ``/proc/net/udp``; None where that cannot be read."""
    if sock is None:
        return None
    try:
        inode = os.fstat(sock.fileno()).st_ino
        with open("/proc/net/udp", encoding="ascii") as fh:
            for line in fh:
                fields = line.split()
                if len(fields) >= 13 and fields[9] == str(inode):
                    return int(fields[-1])
    except (OSError, ValueError):
        return None
    return None
