"""Link URLs as field engineers write them: ``udpin:0.0.0.0:14540``, ``serial:/dev/ttyAMA0:921600``.

The same spellings MAVSDK and MAVProxy users know (``udpin`` listens and answers whoever
talks to it, ``udpout`` sends to a fixed peer), so a URL from a MAVLink router's config can be
pasted as is.
"""

from __future__ import annotations

from dataclasses import dataclass


class LinkError(RuntimeError):
    """A link problem in one line: bad URL, port in use, device missing, autopilot silent."""


@dataclass(frozen=True)
class LinkUrl:
    scheme: str
    """``udpin``, ``udpout`` or ``serial``."""
    host: str = ""
    """UDP: address to bind (udpin) or to send to (udpout)."""
    port: int = 0
    """UDP port."""
    device: str = ""
    """Serial device path."""
    baud: int = 921600
    """Serial baud rate (PX4's TELEM2 default for companions is 921600)."""

    def __str__(self) -> str:
        if self.scheme == "serial":
            return f"serial:{self.device}:{self.baud}"
        return f"{self.scheme}:{self.host}:{self.port}"


def parse_link_url(text: str) -> LinkUrl:
    """Parse ``udpin:HOST:PORT``, ``udpout:HOST:PORT`` or ``serial:DEVICE[:BAUD]``."""
    if not isinstance(text, str) or ":" not in text:
        raise LinkError(
            f"bad MAVLink URL {text!r}: expected udpin:HOST:PORT, udpout:HOST:PORT "
            "or serial:DEVICE[:BAUD]"
        )
    scheme, _, rest = text.partition(":")
    scheme = scheme.lower()
    if scheme in ("udp", "udpin", "udpout"):
        if rest.startswith("//"):
            rest = rest[2:]  # tolerate MAVSDK's udpin://host:port
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise LinkError(f"bad MAVLink URL {text!r}: expected {scheme}:HOST:PORT")
        return LinkUrl("udpout" if scheme == "udpout" else "udpin", host, int(port))
    if scheme == "serial":
        device, _, baud = rest.partition(":")
        if not device or (baud and (not baud.isdigit() or int(baud) <= 0)):
            raise LinkError(f"bad MAVLink URL {text!r}: expected serial:DEVICE[:BAUD]")
        return LinkUrl("serial", device=device, baud=int(baud) if baud else 921600)
    raise LinkError(f"bad MAVLink URL {text!r}: unknown scheme {scheme!r} (udpin, udpout, serial)")
