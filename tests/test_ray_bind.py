"""A local Ray started by the backend listens on the loopback address only; RAY_ADDRESS
still connects to an existing cluster."""

import importlib.util
import ipaddress
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from test_signals import _descendants
from v2xplatoon.runs import backends

needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="ray not installed")

SCRIPT = textwrap.dedent(
    """
    import sys
    from v2xplatoon.runs.backends import Job, run_jobs

    spec = {"ssdp": "P3", "episodes": 4, "seed": 1}
    job = Job("j", "v2xplatoon.runs.jobs:evaluate_reference", spec, sys.argv[1])
    print(run_jobs([job], backend="ray", workers=2)[0].status, flush=True)
    sys.stdin.read()  # keep the local Ray up until the test has looked
    """
)


def _address(hex_addr: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    """The address of a /proc/net/tcp{,6} ``local_address`` (little-endian words)."""
    raw = bytes.fromhex(hex_addr)
    if len(raw) == 4:
        return ipaddress.IPv4Address(raw[::-1])
    return ipaddress.IPv6Address(b"".join(raw[i : i + 4][::-1] for i in range(0, 16, 4)))


def _listening(pids: set[int]) -> list[tuple[int, str]]:
    """``(pid, address:port)`` of every TCP socket in state LISTEN held by ``pids``."""
    inodes: dict[str, int] = {}
    for pid in pids:
        try:
            fds = list(Path(f"/proc/{pid}/fd").iterdir())
        except OSError:
            continue
        for fd in fds:
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes[target[8:-1]] = pid
    out = []
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        for line in Path(table).read_text().splitlines()[1:]:
            cols = line.split()
            local, state, inode = cols[1], cols[3], cols[9]
            if state == "0A" and inode in inodes:  # 0A: LISTEN
                addr, port = local.split(":")
                out.append((inodes[inode], f"{_address(addr)}:{int(port, 16)}"))
    return out


def _loopback(addr: str) -> bool:
    ip = ipaddress.ip_address(addr.rpartition(":")[0])
    mapped = getattr(ip, "ipv4_mapped", None)
    return ip.is_loopback or (mapped is not None and mapped.is_loopback)


def test_the_loopback_check_itself():
    assert _address("0100007F") == ipaddress.IPv4Address("127.0.0.1")
    assert _address("0000000000000000FFFF00000100007F") == ipaddress.ip_address("::ffff:127.0.0.1")
    assert _loopback("127.0.0.1:80") and _loopback("::1:80") and _loopback("::ffff:127.0.0.1:9")
    assert not _loopback("0.0.0.0:80") and not _loopback(":::80")
    assert not _loopback("192.0.2.2:80")


@pytest.mark.slow
@needs_ray
@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc")
def test_a_local_ray_listens_on_loopback_only(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    proc = subprocess.Popen(
        [sys.executable, "-c", SCRIPT, str(tmp_path / "job")],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
    )
    try:
        assert proc.stdout.readline().strip() == "done"
        sockets = _listening({proc.pid, *_descendants(proc.pid)})
    finally:
        proc.communicate("", timeout=120)
    owners = {pid for pid, _ in sockets}
    assert len(owners) >= 3, sockets  # at least the GCS, the raylet and a worker listen
    assert [s for s in sockets if not _loopback(s[1])] == [], sockets


class _FakeRay:
    """Records what the backend passes to ``ray.init``."""

    def __init__(self) -> None:
        self.calls: list[tuple[object, dict]] = []

    def init(self, address=None, **kwargs):
        self.calls.append((address, kwargs))


def test_ray_address_connects_to_that_cluster_as_given(monkeypatch):
    monkeypatch.setenv("RAY_ADDRESS", "10.1.2.3:6379")
    fake = _FakeRay()
    backends._ray_init(fake, 4)
    ((address, kwargs),) = fake.calls
    assert address == "10.1.2.3:6379"
    assert "_node_ip_address" not in kwargs and "num_cpus" not in kwargs


@needs_ray
def test_a_local_ray_is_asked_for_the_loopback_address(monkeypatch):
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    from ray._private import ray_constants

    monkeypatch.setattr(ray_constants, "ENABLE_RAY_CLUSTER", True)
    fake = _FakeRay()
    backends._ray_init(fake, 3)
    ((address, kwargs),) = fake.calls
    assert address is None and kwargs["_node_ip_address"] == "127.0.0.1"
    assert kwargs["num_cpus"] == 3 and kwargs["include_dashboard"] is False
    assert ray_constants.ENABLE_RAY_CLUSTER is False  # else ray.init swaps 127.0.0.1 out
