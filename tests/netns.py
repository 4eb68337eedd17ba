"""Separate "machines" on one host: network namespaces joined by veth links.

A :class:`Network` creates namespaces (``ip netns``), veth pairs with addresses between
them (or between one of them and the host's own namespace), runs processes inside
them (``ip netns exec``), and injects link faults: a link cut (``ip link set ... down``
and ``up``) and queueing disciplines on a link's end (``tc qdisc``: ``netem`` delay
and loss, ``tbf`` throttling). Used as a context manager it always cleans up, also
when the body fails: the processes it started are stopped, then its namespaces are
deleted (which removes their links) and any link end left in the host's namespace.

Every name starts with a prefix unique to the network (``pl-<pid>-<n>-``) so that
parallel runs, and several networks of one run, never touch each other's namespaces.

:func:`netns_problem` and :func:`netem_problem` tell whether the kernel lets this
process do that at all. They return a reason only when the *kernel* refuses (no
CAP_NET_ADMIN, no network namespaces or veth, no ``sch_netem``), so that a test may
skip for exactly that; any other failure (``ip`` missing, a wrong command) raises
:class:`NetnsError` and fails the test.
"""

from __future__ import annotations

import functools
import ipaddress
import itertools
import os
import signal
import subprocess
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

#: Refusals by the kernel, recognised in what ``ip`` and ``tc`` print (the kernel's own
#: error text, or its extended ack), with the reason a test gives when it skips.
#: Checked in order: a refused namespace creation names the namespace too.
_KERNEL_REFUSALS: tuple[tuple[str, str], ...] = (
    ("Operation not permitted",
     "the kernel refused: this process lacks CAP_NET_ADMIN/CAP_SYS_ADMIN (run as root)"),
    ("Permission denied",
     "the kernel refused: this process lacks CAP_NET_ADMIN/CAP_SYS_ADMIN (run as root)"),
    ("Specified qdisc kind is unknown",
     "the kernel has no sch_{qdisc} (CONFIG_NET_SCH_{QDISC} not set and no module to "
     "load): tc {qdisc} cannot be used"),
    ("Unknown device type", "the kernel has no veth driver (CONFIG_VETH)"),
    ("Failed to create a new network namespace",
     "the kernel has no network namespaces (CONFIG_NET_NS)"),
    ("Function not implemented", "the kernel does not implement this (ENOSYS)"),
)  # fmt: skip

#: Where the host-side addresses of operator links come from: the block reserved for
#: network benchmarks (RFC 2544), so they cannot clash with a real network.
HOST_LINK_POOL = ipaddress.ip_network("198.18.0.0/15")


class NetnsError(RuntimeError):
    """An ``ip`` or ``tc`` command failed for a reason other than a kernel refusal."""

    def __init__(self, argv: Sequence[str], returncode: int, stderr: str) -> None:
        self.argv = list(argv)
        self.returncode = returncode
        self.stderr = stderr.strip()
        super().__init__(f"{' '.join(self.argv)} exited with {returncode}: {self.stderr}")


class KernelRefusedError(NetnsError):
    """The kernel refused the command; :attr:`reason` says what it lacks."""

    def __init__(self, argv: Sequence[str], returncode: int, stderr: str, reason: str) -> None:
        super().__init__(argv, returncode, stderr)
        self.reason = reason


def run(argv: Sequence[str], *, check: bool = True) -> subprocess.CompletedProcess[str]:
    """Run one ``ip``/``tc`` command.

    Raises
    ------
    KernelRefusedError
        The kernel refused it (see :data:`_KERNEL_REFUSALS`).
    NetnsError
        It failed otherwise (only with ``check``).
    FileNotFoundError
        The program is not installed (a broken set-up, never a reason to skip).
    """
    done = subprocess.run(list(argv), capture_output=True, text=True, timeout=30, check=False)
    if done.returncode != 0 and check:
        text = done.stderr + done.stdout
        for marker, reason in _KERNEL_REFUSALS:
            if marker in text:
                qdisc = _qdisc_kind(argv)
                reason = reason.format(qdisc=qdisc, QDISC=qdisc.upper())
                raise KernelRefusedError(argv, done.returncode, text, reason)
        raise NetnsError(argv, done.returncode, text)
    return done


def _qdisc_kind(argv: Sequence[str]) -> str:
    """The queueing discipline a ``tc qdisc ... root KIND`` command names (or "?")."""
    args = list(argv)
    return args[args.index("root") + 1] if "root" in args[:-1] else "?"


def in_namespace(namespace: str | None, argv: Sequence[str]) -> list[str]:
    """``argv`` run inside ``namespace`` (``None``: the host's own namespace)."""
    return list(argv) if namespace is None else ["ip", "netns", "exec", namespace, *argv]


#: Networks made by this process, and link ends made in the host's namespace.
_networks = itertools.count()
_host_devices = itertools.count()


def unique_prefix() -> str:
    """A name prefix for one network's namespaces that no other network uses."""
    return f"pl-{os.getpid()}-{next(_networks)}-"


@functools.cache
def netns_problem() -> str:
    """Why namespaces joined by veth links cannot be made here, or ``""``.

    Creates and removes a probe: two namespaces and a link between them, and a link
    to the host's namespace. A reason is returned only for a kernel refusal. The
    answer is kept: the kernel does not change its mind within a run.
    """
    try:
        with Network() as net:
            a, b = net.namespace("a"), net.namespace("b")
            net.link("ab", (a, "ab0", "10.0.0.1/30"), (b, "ab1", "10.0.0.2/30"))
            net.link("ah", (a, "ah0", None), (None, net.host_device("p"), None))
    except KernelRefusedError as exc:
        return exc.reason
    return ""


#: Harmless parameters for probing each queueing discipline the faults use.
_QDISC_PROBES: dict[str, tuple[str, ...]] = {
    "netem": ("delay", "1ms"),
    "tbf": ("rate", "1mbit", "burst", "1600", "latency", "10ms"),
}


@functools.cache
def qdisc_problem(kind: str) -> str:
    """Why ``tc qdisc ... root <kind>`` cannot be used here, or ``""`` (a kernel
    refusal only), probed on a namespace's loopback."""
    problem = netns_problem()
    if problem:
        return problem
    try:
        with Network() as net:
            ns = net.namespace("q")
            net.qdisc(ns, "lo", kind, *_QDISC_PROBES[kind])
            net.clear_qdisc(ns, "lo")
    except KernelRefusedError as exc:
        return exc.reason
    return ""


def netem_problem() -> str:
    """Why ``tc ... netem`` (delay, loss) cannot be used here, or ``""``."""
    return qdisc_problem("netem")


#: One end of a link: namespace (``None``: the host's), device name, address with prefix
#: length (``None``: no address).
End = tuple[str | None, str, str | None]


@dataclass(frozen=True)
class Link:
    """A veth pair between two namespaces."""

    name: str
    a: End
    b: End

    def address(self, side: str) -> str:
        """The address (without prefix length) of end ``"a"`` or ``"b"``."""
        end = self.a if side == "a" else self.b
        if end[2] is None:
            raise ValueError(f"link {self.name} has no address on side {side}")
        return str(ipaddress.ip_interface(end[2]).ip)

    def end(self, side: str) -> End:
        """End ``"a"`` or ``"b"``."""
        return self.a if side == "a" else self.b


class Network:
    """Namespaces, the veth links between them and the processes inside, all removed on
    :meth:`close` (also the context manager's exit, whatever happened in the body).

    Parameters
    ----------
    prefix : str, optional
        Prefix of every namespace name (default :func:`unique_prefix`).
    """

    def __init__(self, prefix: str | None = None) -> None:
        self.prefix = prefix or unique_prefix()
        self.namespaces: list[str] = []
        self.links: dict[str, Link] = {}
        self.processes: list[subprocess.Popen[bytes]] = []
        self._host_devices: list[str] = []

    # -- building ------------------------------------------------------------------------

    def namespace(self, short: str) -> str:
        """Create namespace ``<prefix><short>`` with its loopback up; its name."""
        name = self.prefix + short
        run(["ip", "netns", "add", name])
        self.namespaces.append(name)
        run(["ip", "-n", name, "link", "set", "lo", "up"])
        return name

    def host_device(self, tag: str) -> str:
        """A device name for the host's namespace that no other run uses.

        Device names have at most 15 characters; the pid keeps them apart between runs.
        """
        name = f"pl{os.getpid()}{tag}{next(_host_devices)}"
        if len(name) > 15:
            raise ValueError(f"device name {name!r} is longer than 15 characters")
        return name

    def link(self, name: str, a: End, b: End) -> Link:
        """A veth pair from end ``a`` to end ``b``, addressed and up."""
        (ns_a, dev_a, _), (ns_b, dev_b, _) = a, b
        argv = ["ip", "link", "add", dev_a]
        if ns_a is not None:
            argv += ["netns", ns_a]
        argv += ["type", "veth", "peer", "name", dev_b]
        if ns_b is not None:
            argv += ["netns", ns_b]
        run(argv)
        for ns, dev in ((ns_a, dev_a), (ns_b, dev_b)):
            if ns is None:
                self._host_devices.append(dev)
        for ns, dev, address in (a, b):
            if address is not None:
                run([*self._ip(ns), "addr", "add", address, "dev", dev])
            run([*self._ip(ns), "link", "set", dev, "up"])
        link = Link(name, a, b)
        self.links[name] = link
        return link

    def free_host_subnet(self) -> ipaddress.IPv4Network:
        """A /30 for a link to the host's namespace that overlaps nothing routed there.

        The start of the search depends on the pid, and a subnet another run already
        routes on the host is skipped, so parallel runs get different ones.
        """
        used = []
        for argv in (["ip", "-4", "-o", "addr", "show"], ["ip", "-4", "route", "show"]):
            for line in run(argv).stdout.splitlines():
                for word in line.split():
                    try:
                        used.append(ipaddress.ip_network(word, strict=False))
                    except ValueError:
                        continue
        subnets = list(HOST_LINK_POOL.subnets(new_prefix=30))
        start = os.getpid() % len(subnets)
        for offset in range(len(subnets)):
            candidate = subnets[(start + offset) % len(subnets)]
            if not any(candidate.overlaps(u) for u in used if u.prefixlen > 0):
                return candidate
        raise NetnsError(["free_host_subnet"], 1, f"no free /30 left in {HOST_LINK_POOL}")

    # -- faults --------------------------------------------------------------------------

    def set_link(self, link: str, side: str, up: bool) -> None:
        """``ip link set <dev> down`` (``up=False``) or ``up`` on one end of a link."""
        ns, dev, _ = self.links[link].end(side)
        run([*self._ip(ns), "link", "set", dev, "up" if up else "down"])

    def qdisc(self, namespace: str | None, device: str, kind: str, *params: str) -> None:
        """Replace the root queueing discipline of a device (``tc qdisc replace``)."""
        argv = ["tc", "qdisc", "replace", "dev", device, "root", kind, *params]
        run(in_namespace(namespace, argv))

    def clear_qdisc(self, namespace: str | None, device: str) -> None:
        """Back to the device's default queueing discipline."""
        run(in_namespace(namespace, ["tc", "qdisc", "del", "dev", device, "root"]))

    def link_qdisc(self, link: str, kind: str, *params: str) -> None:
        """The same queueing discipline on both ends of a link: the fault goes both ways."""
        for side in ("a", "b"):
            ns, dev, _ = self.links[link].end(side)
            self.qdisc(ns, dev, kind, *params)

    def clear_link_qdisc(self, link: str) -> None:
        """Remove what :meth:`link_qdisc` added."""
        for side in ("a", "b"):
            ns, dev, _ = self.links[link].end(side)
            self.clear_qdisc(ns, dev)

    # -- processes -----------------------------------------------------------------------

    def spawn(
        self,
        namespace: str | None,
        argv: Sequence[str],
        *,
        log: Path,
        env: Mapping[str, str] | None = None,
        cwd: Path | None = None,
    ) -> subprocess.Popen[bytes]:
        """Start ``argv`` inside ``namespace``, output appended to ``log``.

        ``ip netns exec`` execs the command in place, so the process is the command
        itself: signals reach it directly.
        """
        with log.open("ab") as out:
            proc = subprocess.Popen(
                in_namespace(namespace, argv),
                stdout=out,
                stderr=subprocess.STDOUT,
                env=dict(env) if env is not None else None,
                cwd=cwd,
            )
        self.processes.append(proc)
        return proc

    @staticmethod
    def stop(proc: subprocess.Popen[bytes], timeout: float = 10.0) -> int:
        """SIGTERM, then SIGKILL after ``timeout``; the exit code."""
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=5.0)
        return int(proc.returncode)

    # -- tearing down ----------------------------------------------------------------------

    def close(self) -> None:
        """Stop the processes, delete the namespaces and any host-side link end.

        Runs every step even if one fails (a namespace that cannot be deleted must not
        keep the others alive), then raises the first failure.
        """
        errors: list[BaseException] = []
        for proc in self.processes:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.processes:
            try:
                self.stop(proc)
            except (OSError, subprocess.SubprocessError) as exc:
                errors.append(exc)
        for ns in reversed(self.namespaces):
            try:
                run(["ip", "netns", "del", ns])
            except NetnsError as exc:
                errors.append(exc)
        self.namespaces.clear()
        for dev in self._host_devices:
            # Normally gone with its peer's namespace, if not at once: the kernel
            # destroys the pair after the namespace.
            for _ in range(50):
                if run(["ip", "link", "show", dev], check=False).returncode != 0:
                    break
                run(["ip", "link", "del", dev], check=False)
                time.sleep(0.1)
            else:
                errors.append(NetnsError(["ip", "link", "del", dev], 1, "still present"))
        self._host_devices.clear()
        if errors:
            raise errors[0]

    def __enter__(self) -> Network:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @staticmethod
    def _ip(namespace: str | None) -> list[str]:
        return ["ip"] if namespace is None else ["ip", "-n", namespace]


def leftovers(prefix: str) -> list[str]:
    """Namespaces whose name starts with ``prefix`` (none after a clean run)."""
    out = run(["ip", "netns", "list"]).stdout
    return [line.split()[0] for line in out.splitlines() if line.startswith(prefix)]
