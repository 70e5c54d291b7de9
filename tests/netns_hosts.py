"""Hosts on one machine, for the multi-host tests and benchmarks: one Linux network namespace per
host, joined by veth pairs to a bridge in the first host's namespace, with addresses SUBNET.1,
SUBNET.2, ... (in the order given) that exist inside those namespaces only - every process binds
or connects to them, nothing is routed outside. Needs root and ``ip`` (iproute2)."""
from __future__ import annotations

import os
import shutil
import subprocess
from contextlib import contextmanager
from typing import Iterator


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=30)


def unavailable() -> str | None:
    """Why namespaces cannot be made here, or None."""
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no ip command (iproute2)"
    probe = f"mfrl-probe-{os.getpid()}"
    p = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if p.returncode != 0:
        return f"cannot create a network namespace: {p.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


@contextmanager
def hosts_in_namespaces(hosts: tuple[str, ...], subnet: str) -> Iterator[dict[str, str]]:
    """A namespace per host name (host -> namespace name); the first holds the bridge at ``subnet``.1.
    Every namespace is deleted by name at the end (their veths go with them), whatever happened."""
    names = {h: f"mfrl{os.getpid()}-{h}" for h in hosts}
    made: list[str] = []
    try:
        for ns in names.values():
            ip("netns", "add", ns)
            made.append(ns)
            ip("-n", ns, "link", "set", "lo", "up")
        bridge = names[hosts[0]]
        ip("-n", bridge, "link", "add", "br0", "type", "bridge")
        ip("-n", bridge, "addr", "add", f"{subnet}.1/24", "dev", "br0")
        ip("-n", bridge, "link", "set", "br0", "up")
        for k, h in enumerate(hosts[1:], start=2):
            ns, port = names[h], f"p-{h}"
            # both ends are made inside the namespaces: nothing appears in the caller's own
            ip("-n", ns, "link", "add", "eth0", "type", "veth", "peer", "name", port, "netns", bridge)
            ip("-n", ns, "addr", "add", f"{subnet}.{k}/24", "dev", "eth0")
            ip("-n", ns, "link", "set", "eth0", "up")
            ip("-n", bridge, "link", "set", port, "master", "br0")
            ip("-n", bridge, "link", "set", port, "up")
        yield names
    finally:
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert not [ns for ns in made if ns in left], f"namespaces left behind: {left}"


def in_ns(ns: str, *cmd: str) -> list[str]:
    return ["ip", "netns", "exec", ns, *cmd]
