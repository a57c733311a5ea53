"""The inet sockets a process tree listens on, read from /proc (Linux): what ``ss -tulnp`` shows."""

from __future__ import annotations

import ipaddress
import os
from pathlib import Path

#: TCP LISTEN in /proc/net/tcp's st column; a UDP socket that is bound receives whatever comes
_LISTEN = "0A"


def process_tree(root: int) -> set[int]:
    """``root`` and every process below it."""
    parents: dict[int, int] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            parents[int(entry.name)] = int(stat.rsplit(")", 1)[1].split()[1])
    tree, grown = {root}, True
    while grown:
        more = {pid for pid, parent in parents.items() if parent in tree} - tree
        tree |= more
        grown = bool(more)
    return tree


def _inodes(pids: set[int]) -> set[int]:
    found = set()
    for pid in pids:
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                with_target = os.readlink(f"/proc/{pid}/fd/{fd}")
                if with_target.startswith("socket:["):
                    found.add(int(with_target[8:-1]))
        except OSError:
            continue
    return found


def _address(text: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    host = text.split(":")[0]
    raw = bytes.fromhex(host)
    # /proc writes each 32-bit word in host (little-endian) order
    words = b"".join(raw[k:k + 4][::-1] for k in range(0, len(raw), 4))
    return ipaddress.ip_address(words)


def listening(pids: set[int]) -> list[tuple[str, str, int]]:
    """(protocol, local address, port) of every listening TCP and every bound UDP socket of ``pids``."""
    inodes = _inodes(pids)
    out = []
    for protocol in ("tcp", "tcp6", "udp", "udp6"):
        try:
            lines = Path(f"/proc/net/{protocol}").read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            local, state, inode = fields[1], fields[3], int(fields[9])
            if inode not in inodes or (protocol.startswith("tcp") and state != _LISTEN):
                continue
            out.append((protocol, str(_address(local)), int(local.split(":")[1], 16)))
    return out


def beyond_loopback(sockets: list[tuple[str, str, int]]) -> list[tuple[str, str, int]]:
    def loopback(address: str) -> bool:
        ip = ipaddress.ip_address(address)
        mapped = getattr(ip, "ipv4_mapped", None)
        return bool(ip.is_loopback or (mapped is not None and mapped.is_loopback))

    return [s for s in sockets if not loopback(s[1])]
