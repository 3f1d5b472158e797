"""
A lab network of its own on one Linux machine: network namespaces as hosts.

Each host is a network namespace with one interface (`eth0`) on a virtual cable (a veth pair) to
a switch, itself a namespace holding one bridge per subnet and routing between them (no multicast
routing: a host on another subnet is reached by unicast alone, as across a lab's router). Each
host's processes get a /dev/shm of their own (a directory bind-mounted over /dev/shm in the
process's mount namespace), shared by that host's processes only: Fast DDS's shared-memory
transport then joins the processes of one host, as on a real machine, and never bypasses the
cables between hosts. Cutting a host's cable (its switch port down) cuts that host from every
other host; its own processes go on talking to each other.

Needs root (CAP_NET_ADMIN, CAP_SYS_ADMIN) and `ip` (iproute2); :func:`unavailable` says why a
machine cannot make one. Everything is named with the network's prefix, and :meth:`LabNetwork.
remove` (also :func:`remove_stale` for a killed earlier run) ends the processes left in its
namespaces and deletes them. No traffic leaves the namespaces: the root namespace has no cable to
the switch.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

# each host's /dev/shm (a directory on the machine's own tmpfs)
SHM_ROOT = Path('/dev/shm')
# the command prefix that enters a host: its network namespace, then its /dev/shm over /dev/shm
_ENTER = 'mount --bind "$0" /dev/shm && exec "$@"'


class NetworkError(RuntimeError):
    """An `ip` command failed: its command line and error text."""


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run(['ip', *args], capture_output=True, text=True)
    if check and r.returncode != 0:
        raise NetworkError(f'ip {" ".join(args)}: {r.stderr.strip() or r.returncode}')
    return r


def unavailable() -> str | None:
    """
    Return why this machine cannot make a lab network, None when it can.

    Not root; no `ip`; a network namespace that cannot be made; a mount namespace in which
    /dev/shm cannot be replaced.
    """
    if os.geteuid() != 0:
        return 'network namespaces need root (ip netns add): not root'
    if shutil.which('ip') is None:
        return 'no `ip` command (iproute2) to make network namespaces'
    probe = f'prbprobe{os.getpid()}'
    shm = SHM_ROOT / probe
    try:
        r = _ip('netns', 'add', probe, check=False)
        if r.returncode != 0:
            return f'ip netns add failed: {r.stderr.strip()}'
        shm.mkdir(exist_ok=True)
        r = subprocess.run(['ip', 'netns', 'exec', probe, 'sh', '-c', _ENTER, str(shm), 'true'],
                           capture_output=True, text=True)
        if r.returncode != 0:
            return f'cannot give a namespace its own /dev/shm: {r.stderr.strip()}'
        return None
    finally:
        _ip('netns', 'del', probe, check=False)
        shutil.rmtree(shm, ignore_errors=True)


@dataclass(frozen=True)
class Subnet:
    """One subnet: its bridge on the switch and its /24 prefix ('10.80.1')."""

    name: str
    prefix: str

    @property
    def gateway(self) -> str:
        """Return the switch's (router's) address on this subnet."""
        return f'{self.prefix}.254'


@dataclass(frozen=True)
class Host:
    """One machine of the lab: a namespace, its address, its subnet and its /dev/shm."""

    name: str
    netns: str
    address: str
    subnet: Subnet
    port: str                   # its cable's end on the switch
    shm: Path

    @property
    def prefix(self) -> list[str]:
        """Return the command prefix that runs a command on this host."""
        return ['ip', 'netns', 'exec', self.netns, 'sh', '-c', _ENTER, str(self.shm)]

    def command(self, cmd: list) -> list[str]:
        """Return `cmd` run on this host."""
        return self.prefix + [str(c) for c in cmd]


@dataclass
class LabNetwork:
    """
    Hosts on subnets behind one switch (namespaces named `<name>_<host>`, `<name>_switch`).

    Use as a context manager, or call :meth:`build` and :meth:`remove`. `hosts` maps a host's
    name to its subnet's name; `subnets` maps a subnet's name to its /24 prefix. Addresses are
    given in the order of `hosts`, from .1 on each subnet.
    """

    name: str
    hosts: dict
    subnets: dict = field(default_factory=lambda: {'lab': '10.80.1', 'office': '10.80.2'})
    by_name: dict = field(default_factory=dict, init=False)

    def __post_init__(self):
        nets = {k: Subnet(k, p) for k, p in self.subnets.items()}
        count = {k: 0 for k in nets}
        for k, (h, sub) in enumerate(self.hosts.items()):
            if sub not in nets:
                raise ValueError(f'host {h}: no subnet {sub!r} (one of {", ".join(nets)})')
            count[sub] += 1
            port = f'p{k}_{h}'[:15]         # (in the switch's namespace: unique there)
            self.by_name[h] = Host(h, f'{self.name}_{h}', f'{nets[sub].prefix}.{count[sub]}',
                                   nets[sub], port, SHM_ROOT / self.name / h)
        self._nets = nets

    @property
    def switch(self) -> str:
        """Return the switch's namespace."""
        return f'{self.name}_switch'

    def __getitem__(self, host: str) -> Host:
        return self.by_name[host]

    def __enter__(self) -> 'LabNetwork':
        self.build()
        return self

    def __exit__(self, *exc) -> bool:
        self.remove()
        return False

    def build(self) -> None:
        """Make the switch, its bridges and every host (stale ones of this name removed first)."""
        remove_stale(self.name)
        try:
            self._build()
        except BaseException:
            self.remove()
            raise

    def _build(self) -> None:
        sw = self.switch
        _ip('netns', 'add', sw)
        _ip('-n', sw, 'link', 'set', 'lo', 'up')
        for net in self._nets.values():
            br = f'br_{net.name}'[:15]
            _ip('-n', sw, 'link', 'add', br, 'type', 'bridge', 'stp_state', '0',
                'forward_delay', '0', 'mcast_snooping', '0')
            _ip('-n', sw, 'addr', 'add', f'{net.gateway}/24', 'dev', br)
            _ip('-n', sw, 'link', 'set', br, 'up')
        # the switch routes unicast between the subnets (multicast stays on its subnet)
        subprocess.run(['ip', 'netns', 'exec', sw, 'sysctl', '-qw', 'net.ipv4.ip_forward=1'],
                       check=True, capture_output=True)
        for h in self.by_name.values():
            _ip('netns', 'add', h.netns)
            _ip('-n', h.netns, 'link', 'set', 'lo', 'up')
            _ip('-n', sw, 'link', 'add', h.port, 'type', 'veth', 'peer', 'name', 'eth0',
                'netns', h.netns)
            _ip('-n', sw, 'link', 'set', h.port, 'master', f'br_{h.subnet.name}'[:15])
            _ip('-n', sw, 'link', 'set', h.port, 'up')
            _ip('-n', h.netns, 'addr', 'add', f'{h.address}/24', 'dev', 'eth0')
            _ip('-n', h.netns, 'link', 'set', 'eth0', 'up')
            _ip('-n', h.netns, 'route', 'add', 'default', 'via', h.subnet.gateway)
            h.shm.mkdir(parents=True, exist_ok=True)

    def cut(self, host: str) -> None:
        """Unplug a host's cable at the switch (its port down): no traffic to or from it."""
        _ip('-n', self.switch, 'link', 'set', self[host].port, 'down')

    def restore(self, host: str) -> None:
        """Plug a host's cable in again."""
        _ip('-n', self.switch, 'link', 'set', self[host].port, 'up')

    def wait_link(self, host: str, up: bool = True, timeout: float = 5.0) -> float:
        """
        Wait until the host's own interface has (up) or has lost (not up) its carrier.

        Return the seconds it took; NetworkError after `timeout`.
        """
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout:
            r = _ip('-n', self[host].netns, '-o', 'link', 'show', 'eth0', check=False)
            if ('LOWER_UP' in r.stdout and 'NO-CARRIER' not in r.stdout) == up:
                return time.monotonic() - t0
            time.sleep(0.01)
        raise NetworkError(f'{host}: eth0 still {"down" if up else "up"} after {timeout:g} s')

    def remove(self) -> None:
        """End every process left in this network's namespaces and delete them (idempotent)."""
        remove_stale(self.name)


def _namespaces(name: str) -> list[str]:
    r = _ip('netns', 'list', check=False)
    out = []
    for line in r.stdout.splitlines():
        ns = line.split()[0] if line.split() else ''
        if ns.startswith(f'{name}_'):
            out.append(ns)
    return out


def remove_stale(name: str, wait: float = 3.0) -> list[str]:
    """
    Delete the namespaces of network `name` (and their /dev/shm), ending their processes.

    The processes (a killed earlier run's, or this one's left over) get SIGTERM, then SIGKILL
    after `wait` s. Return the namespaces deleted.
    """
    spaces = _namespaces(name)
    pids = set()
    for ns in spaces:
        pids |= {int(p) for p in _ip('netns', 'pids', ns, check=False).stdout.split()}
    for sig in (signal.SIGTERM, signal.SIGKILL):
        alive = [p for p in pids if _alive(p)]
        for p in alive:
            try:
                os.kill(p, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait
        while alive and time.monotonic() < deadline:
            alive = [p for p in alive if _alive(p)]
            time.sleep(0.05)
        if not alive:
            break
    for ns in spaces:
        _ip('netns', 'del', ns, check=False)
    shutil.rmtree(SHM_ROOT / name, ignore_errors=True)
    return spaces


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:                                # a zombie of ours is gone for this purpose
        return Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def ros_env(host: Host, domain_id: int, static_peers=()) -> dict:
    """
    Return the environment a lab sets on `host` (docs/lab-network.md), over the bringup's.

    The rig's domain, discovery by multicast on the subnet, and the machines outside it in
    ROS_STATIC_PEERS.
    """
    env = {'ROS_DOMAIN_ID': str(int(domain_id)), 'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'}
    peers = [p.address if isinstance(p, Host) else str(p) for p in static_peers]
    if peers:
        env['ROS_STATIC_PEERS'] = ';'.join(peers)
    return env
