"""A process's TCP sockets, read from /proc (Linux): what it listens on and whom it
dials, so that a test can show that a router connects to nothing it was not told to."""

from __future__ import annotations

import os
from dataclasses import dataclass

#: /proc/net/tcp's state codes that matter here.
LISTEN, ESTABLISHED, SYN_SENT = "0A", "01", "02"


@dataclass(frozen=True)
class Socket:
    local: tuple[str, int]
    remote: tuple[str, int]
    state: str


def _address(text: str) -> tuple[str, int]:
    host, port = text.split(":")
    if len(host) == 8:  # IPv4, little-endian hex
        ip = ".".join(str(int(host[i : i + 2], 16)) for i in (6, 4, 2, 0))
    else:
        ip = host  # IPv6: kept as hex
    return ip, int(port, 16)


def tcp_sockets(pid: int) -> list[Socket]:
    """The TCP sockets (IPv4 and IPv6) that process ``pid`` holds open."""
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            target = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table in ("tcp", "tcp6"):
        try:
            lines = open(f"/proc/{pid}/net/{table}").read().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            f = line.split()
            if f[9] in inodes:
                out.append(Socket(_address(f[1]), _address(f[2]), f[3]))
    return out


def dialled(pid: int, own_ports: set[int]) -> list[Socket]:
    """The connections ``pid`` made itself: open, not listening, and not accepted on one
    of ``own_ports`` (its listening ports)."""
    return [
        s
        for s in tcp_sockets(pid)
        if s.state in (ESTABLISHED, SYN_SENT) and s.local[1] not in own_ports
    ]
