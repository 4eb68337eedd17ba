"""Zenoh plumbing shared by every service: configuration, the thread-to-loop bridge,
publishers that remember their last message, and health accounting.

zenoh-python has no asyncio API: subscriber callbacks run on Zenoh's own threads. An
:class:`Inbox` hands samples from those threads to the event loop through a bounded
deque and ``loop.call_soon_threadsafe`` (one wake-up per burst, not per sample); when it
is full the oldest sample is dropped and counted, because for a control loop the newest
reading is the one that matters. Services run on anyio's asyncio backend, so the loop
an Inbox wakes is the one anyio runs.

Components that share a process (``[processes]`` in the deployment, see
:mod:`pendulab.services.container`) share one session and a :class:`LocalBus`: a put
reaches a subscriber in the same process as a direct call on the publisher's thread,
with the message object itself (no decoding, no validation of what this process just
built, no socket, no thread hand-over), and reaches every other process through Zenoh
as before. Their Zenoh subscribers accept remote samples only, so nothing arrives
twice. This is the intra-process delivery of ROS 2 component containers: the key
contract is the same in every layout, only the path a message takes differs.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, TypeVar

import zenoh
from pendulab.wire import messages
from pendulab.wire.messages import SCHEMA_VERSION, Header, Health, Message, MessageError

log = logging.getLogger("pendulab.wire.bus")

M = TypeVar("M", bound=Message)

#: Zenoh's encoding of every pendulab payload, on each put and each reply. Zenoh has no
#: predefined msgpack encoding: a custom one is its media type as a string.
MSGPACK = zenoh.Encoding(messages.MEDIA_TYPE)


@dataclass(frozen=True)
class ZenohSettings:
    """Where a process joins the Zenoh network.

    Parameters
    ----------
    mode : {"peer", "client", "router"}
        Zenoh session mode. Services are peers on one machine; with a router (for
        several machines, or the secure profile) they are clients.
    listen : tuple of str
        Endpoints to listen on, e.g. ``("tcp/127.0.0.1:7447",)``.
    connect : tuple of str
        Endpoints to connect to.
    multicast_scouting : bool
        Zenoh's multicast discovery; off by default so that runs stay on the endpoints
        they are given and tests do not see each other.
    user, password : str
        This process's identity for Zenoh's user/password authentication (the secure
        profile, :mod:`pendulab.wire.security`); empty: none. Never passed on a command line
        (:meth:`as_args`) nor shown in a repr.
    """

    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    user: str = ""
    password: str = field(default="", repr=False)

    def to_config(self) -> zenoh.Config:
        """The equivalent ``zenoh.Config``."""
        import json

        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(self.mode))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        if self.mode == "peer":
            # Two peers that learn of each other by gossip would both dial, and Zenoh then
            # keeps both TCP connections in one transport (eclipse-zenoh/zenoh#1395: two
            # links despite max_links = 1, one of them idle). The peer with the greater id
            # dials alone: one connection per pair of peers.
            conf.insert_json5(
                "scouting/gossip/autoconnect_strategy",
                '{peer: {to_peer: "greater-zid", to_router: "always"}}',
            )
        # Droppable messages (real time, ``[timing] congestion``): a publisher waits at
        # most 100 us for room on a congested link before the message is given up there
        # (Zenoh's default, 1 ms per message, let a stopped subscriber slow a 1 kHz
        # publisher to its period and then behind it), and the real-time queue holds 16
        # messages rather than 2, so a link whose sender thread is merely late for a
        # moment on a loaded machine does not drop.
        conf.insert_json5("transport/link/tx/queue/congestion_control/drop/wait_before_drop", "100")
        conf.insert_json5("transport/link/tx/queue/size/real_time", "16")
        if self.user:
            conf.insert_json5("transport/auth/usrpwd/user", json.dumps(self.user))
            conf.insert_json5("transport/auth/usrpwd/password", json.dumps(self.password))
        return conf

    def as_args(self) -> list[str]:
        """Command-line arguments that recreate these settings in a child process."""
        args = ["--zenoh-mode", self.mode]
        for e in self.listen:
            args += ["--listen", e]
        for e in self.connect:
            args += ["--connect", e]
        if self.multicast_scouting:
            args.append("--multicast-scouting")
        return args


@dataclass
class Counters:
    """Message accounting for a service's health.

    ``drop(kind, detail)`` counts a rejected message and logs it at most once per kind
    per second, so a flood of bad input cannot flood the log either.
    """

    service: str
    received: int = 0
    published: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    _last_log: dict[str, float] = field(default_factory=dict)
    # Services count on Zenoh's threads and on their event loop at once, and a
    # read-modify-write of the dict loses counts between threads (measured: up to 2 % of
    # 200 000 concurrent drops), so every rejection would not be counted.
    _lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)

    def drop(self, kind: str, detail: str = "") -> None:
        """Count one dropped message of ``kind`` (from any thread)."""
        with self._lock:
            count = self.dropped[kind] = self.dropped.get(kind, 0) + 1
            now = time.monotonic()
            due = now - self._last_log.get(kind, -math.inf) >= 1.0
            if due:
                self._last_log[kind] = now
        if due:
            log.warning(
                "%s dropped a message (%s): %s [%d so far]", self.service, kind, detail, count
            )


class Inbox:
    """Bounded hand-over of ``(key, payload, arrival_time)`` from Zenoh threads to the loop.

    Parameters
    ----------
    capacity : int
        Samples held; beyond it the oldest is dropped and counted as "overflow".
    counters : Counters, optional
        Where overflow is counted.
    """

    def __init__(self, capacity: int = 64, counters: Counters | None = None) -> None:
        # Here, not at the top: a command-line client (``pendulab get``) imports this
        # module and never builds an inbox, and asyncio is a tenth of its start-up.
        import asyncio

        self._items: collections.deque[tuple[str, bytes, float]] = collections.deque()
        self._capacity = capacity
        self._counters = counters
        self._loop = asyncio.get_running_loop()
        self._event = asyncio.Event()
        self._wake_pending = False
        self.overflow = 0

    def push(self, key: str, payload: bytes) -> None:
        """Called on a Zenoh thread: queue the sample and wake the loop once per burst."""
        self._items.append((key, payload, time.monotonic()))
        if len(self._items) > self._capacity:
            self._items.popleft()
            self.overflow += 1
            if self._counters is not None:
                self._loop.call_soon_threadsafe(self._counters.drop, "overflow", "inbox full")
        if not self._wake_pending:
            self._wake_pending = True
            # RuntimeError: the loop has closed, the service is shutting down.
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._wake)

    def _wake(self) -> None:
        self._wake_pending = False
        self._event.set()

    def callback(self, sample: zenoh.Sample) -> None:
        """A Zenoh subscriber callback that pushes into this inbox."""
        self.push(str(sample.key_expr), sample.payload.to_bytes())

    async def get(self) -> tuple[str, bytes, float]:
        """Wait for and return the oldest queued sample."""
        while not self._items:
            self._event.clear()
            if self._items:
                break
            await self._event.wait()
        return self._items.popleft()

    def get_nowait(self) -> tuple[str, bytes, float] | None:
        """The oldest queued sample, or ``None``."""
        return self._items.popleft() if self._items else None

    def drain(self) -> list[tuple[str, bytes, float]]:
        """Every queued sample, oldest first."""
        out = []
        while self._items:
            out.append(self._items.popleft())
        return out


#: What a local subscriber is handed: the key, header, message and encoded payload
#: (``None`` for a subscription that did not ask for it: see :meth:`LocalBus.subscribe`).
LocalHandler = Callable[[str, Header, Message, "bytes | None"], None]


class _Outgoing:
    """A message on its way to Zenoh, encoded when first needed (and once).

    In the loop process the components hand each other the message itself; only the
    observers in other processes (and a query for the key's last message) need its
    bytes, so they are made at the tick's end with the observers' copies
    (:meth:`LocalBus.flush_puts`), not on the way through the chain.
    """

    __slots__ = ("_payload", "body", "seq", "sim_t", "src", "t")

    def __init__(self, body: Message, seq: int, src: str, sim_t: float | None, t: float) -> None:
        self.body, self.seq, self.src, self.sim_t, self.t = body, seq, src, sim_t, t
        self._payload: bytes | None = None

    def payload(self) -> bytes:
        payload = self._payload
        if payload is None:  # two threads at once make the same bytes: no lock needed
            payload = self._payload = messages.encode(
                self.body, seq=self.seq, src=self.src, sim_t=self.sim_t, t=self.t
            )
        return payload


class LocalBus:
    """Intra-process delivery between the components of one process.

    A subscription is a key expression, a handler and the subscribing component's
    rank (its place in the process's list of components); :meth:`handlers` gives the
    handlers whose expression intersects a publisher's key, lowest rank first. The
    order is the deployment's, not the order in which the components happened to
    finish their set-up: with ``acquisition, estimator, controller, supervisor`` the
    state reaches the controller before the supervisor, so the supervisor has the
    request for a tick by the time it reads that tick's state and sends the command at
    once (ros2_control's update before write), with no wait and no timer involved.
    Publishers cache the list and look again only when a subscription was added
    (``generation``), so a put costs one list walk.

    Faults: a component's handler that raises is counted by its runtime, and the
    reason goes to every fault sink (the supervisor registers one: a component of the
    loop that fails is a latched fault, 0 V until re-arm, not a silent gap).
    """

    def __init__(self, components: Sequence[str] = ()) -> None:
        #: The components of this process.
        self.components = tuple(components)
        #: The observers' copies held to the tick's end, or None (puts go out at once);
        #: under ``_held_lock``, which a put also holds, so no put overtakes a held one.
        self._held: list[tuple[Any, _Outgoing]] | None = None
        self._held_lock = threading.Lock()
        self._subs: list[tuple[int, int, zenoh.KeyExpr, LocalHandler, bool]] = []
        self._fault_sinks: list[Callable[[str], None]] = []
        self._lock = threading.Lock()
        self.generation = 0
        self._ready: set[str] = set()
        #: Set once every component of the process is set up (:meth:`mark_ready`).
        self.all_ready = threading.Event()

    # -- observers' copies, held to the end of a tick -------------------------------------

    def defer_puts(self) -> None:
        """From now on this process's puts go to Zenoh at :meth:`flush_puts`, not at once.

        For a tick whose whole chain is in this process (the loop process): the other
        components still get each message at once, by direct call, and only the copies
        for other processes (observers: the logger, the dashboard, users' clients) wait
        for the tick's end. Zenoh's first put after a pause costs 15-20 us of this
        thread's CPU and each put right after it 2-4 us (four puts back to back 27 us,
        four spread over a tick 60 us), so the tick's messages go out together. Puts
        from the process's other threads meanwhile (the supervisor's timer, a reaction
        to a status) join the same queue, so that every publisher's messages leave in
        the order of their numbers. They are encoded there too (msgpack, 3-8 us a
        message): the components of the process never need the bytes.
        """
        with self._held_lock:
            self._held = []

    def flush_puts(self) -> int:
        """Encode and put what :meth:`defer_puts` held, in order; the number of messages."""
        with self._held_lock:
            held, self._held = self._held, None
            for publisher, outgoing in held or ():
                publisher.put(outgoing.payload())
        return len(held or ())

    def send(self, publisher: Any, outgoing: _Outgoing) -> None:
        """Put ``outgoing`` on the Zenoh ``publisher`` now, or hold it to the tick's end
        while :meth:`defer_puts` is in force."""
        if self._held is None:
            outgoing.payload()  # encode outside the lock (a stale look only costs order)
        with self._held_lock:
            if self._held is not None:
                self._held.append((publisher, outgoing))
            else:
                publisher.put(outgoing.payload())

    def subscribe(
        self, key: str, handler: LocalHandler, rank: int = 0, *, wants_payload: bool = False
    ) -> None:
        """Deliver every local put on a key intersecting ``key`` to ``handler``.

        ``wants_payload``: the handler needs the encoded bytes (an inbox that decodes
        later, the logger); otherwise it is handed ``None`` and the message only.
        """
        with self._lock:
            self._subs.append((rank, len(self._subs), zenoh.KeyExpr(key), handler, wants_payload))
            self._subs.sort(key=lambda sub: sub[:2])
            self.generation += 1

    def handlers(self, key: str) -> tuple[LocalHandler, ...]:
        """The handlers of the subscriptions matching ``key``, lowest rank first."""
        k = zenoh.KeyExpr(key)
        with self._lock:
            return tuple(h for _, _, expr, h, _ in self._subs if expr.intersects(k))

    def wants_payload(self, key: str) -> bool:
        """Whether a local subscription matching ``key`` needs the encoded bytes."""
        k = zenoh.KeyExpr(key)
        with self._lock:
            return any(wants for _, _, expr, _, wants in self._subs if expr.intersects(k))

    # -- the process's start-up ---------------------------------------------------------

    def mark_ready(self, component: str) -> bool:
        """Record that ``component`` is set up; whether it was the last of the process.

        The last one's caller then does what must happen once, before the loop ticks
        (a full garbage collection), and sets :attr:`all_ready`.
        """
        with self._lock:
            self._ready.add(component)
            return self._ready >= set(self.components)

    def on_fault(self, sink: Callable[[str], None]) -> None:
        """Call ``sink(reason)`` when a component's handler raises."""
        with self._lock:
            self._fault_sinks.append(sink)

    def fault(self, reason: str) -> None:
        """Report a component's failure to every fault sink (a sink's own error is
        logged, never raised into the publisher that delivered the message)."""
        with self._lock:
            sinks = tuple(self._fault_sinks)
        for sink in sinks:
            try:
                sink(reason)
            except Exception:
                log.exception("fault sink failed on %r", reason)


#: A header from its fields in order, without the named tuple's keyword parsing (1.4 us
#: a message here, a third of that this way): four a tick in the loop process.
_new_header = tuple.__new__
if Header._fields != ("seq", "t", "sim_t", "src", "type", "v"):  # pragma: no cover
    raise ImportError("Header's fields changed: Publisher.put builds it by position")

_METER_OVERHEAD_NS: tuple[int, int] | None = None


def meter_overhead_ns() -> tuple[int, int]:
    """What :class:`CpuMeter` itself adds to a measured call [ns], measured once.

    ``(own, nested)``: what a measured call of an empty function reads, and what each
    measured empty call nested in a measured call adds to that call beyond its own
    reading. Medians of 300 calls each (a millisecond or two, on the first meter's
    creation), so that a preempted call or a slow first one does not set them.
    """
    global _METER_OVERHEAD_NS
    if _METER_OVERHEAD_NS is None:
        _METER_OVERHEAD_NS = (0, 0)  # the calibration's own meters take nothing off
        outer, inner = CpuMeter(), CpuMeter()
        saved = CpuMeter.SAMPLE_EVERY
        CpuMeter.SAMPLE_EVERY = 1
        try:
            empty = []
            for _ in range(300):
                before = outer.sampled_ns
                outer.call(_nothing)
                empty.append(outer.sampled_ns - before)
            with_child = []
            for _ in range(300):
                before = outer.sampled_ns
                outer.call(inner.call, _nothing)
                with_child.append(outer.sampled_ns - before)
        finally:
            CpuMeter.SAMPLE_EVERY = saved
        own = int(sorted(empty)[len(empty) // 2])  # medians (statistics: an import more)
        nested = max(int(sorted(with_child)[len(with_child) // 2]) - own, 0)
        _METER_OVERHEAD_NS = (own, nested)
    return _METER_OVERHEAD_NS


def _nothing() -> None:
    """The empty call :func:`meter_overhead_ns` measures."""


class CpuMeter:
    """CPU time a component spends in its handlers, without what they call.

    On one thread a handler's put may run the next component's handler inside it (local
    delivery): each measured call subtracts the time of the measured calls nested in it,
    so every component is charged its own work only. ``time.thread_time_ns`` counts
    this thread's CPU time, not the time it waited for a core or the GIL; it is a
    system call here (about 2 us), so one outermost call in :attr:`SAMPLE_EVERY` is
    measured, with everything nested in it, and the mean per call scales to all calls.

    The meter's own cost is not the component's: a measured call of an empty function
    reads about 0.9 us, and each measured call nested in it adds about 1.9 us more to
    its caller (the clock's two reads and the bookkeeping around them, 0.7 us a read
    here). Both are measured once per process (:func:`meter_overhead_ns`, the median of
    a few hundred calls on the same thread type) and taken off each measured call, as
    a profiler takes off its calibrated bias; what remains is never below zero. Only
    measured calls carry that cost: on the other calls the meter does no timing.
    """

    #: Measure one outermost call (on a thread) in this many.
    SAMPLE_EVERY = 8
    _nesting = threading.local()

    def __init__(self) -> None:
        self.calls = 0
        self.sampled_calls = 0
        self.sampled_ns = 0
        self._own_overhead, self._nested_overhead = meter_overhead_ns()

    @property
    def mean_ns(self) -> float:
        """Mean CPU time per call [ns] (nan before the first measured call)."""
        return self.sampled_ns / self.sampled_calls if self.sampled_calls else math.nan

    def call(self, fn: Callable[..., object], *args: object) -> object:
        """Run ``fn(*args)`` and charge its own CPU time to this meter."""
        self.calls += 1
        nest = self._nesting
        try:
            stack: list[int] = nest.stack
        except AttributeError:  # this thread's first call
            stack = nest.stack = []
            nest.count = 0
        if stack:
            if stack[-1] < 0:  # inside an unmeasured chain: the usual nested call
                return fn(*args)
        else:
            # An outermost call (a tick, a sample from Zenoh) decides for everything it
            # runs: a whole chain is measured or none of it, so every component's share
            # of a measured tick is in the sample.
            count = nest.count = nest.count + 1
            if count % self.SAMPLE_EVERY:
                stack.append(-1)
                try:
                    return fn(*args)
                finally:
                    stack.pop()
        stack.append(0)
        start = time.thread_time_ns()
        try:
            return fn(*args)
        finally:
            elapsed = time.thread_time_ns() - start
            nested = stack.pop()
            self.sampled_ns += max(elapsed - nested - self._own_overhead, 0)
            self.sampled_calls += 1
            if stack:
                stack[-1] += elapsed + self._nested_overhead


class Publisher:
    """Publishes one message type on one key, numbering messages and keeping the last.

    A queryable on the same key answers with the last message, so a client's
    ``session.get(key)`` gets what a subscriber would have seen most recently.
    """

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        *,
        src: str,
        counters: Counters | None = None,
        queryable: bool = True,
        express: bool = True,
        droppable: bool = False,
        local: LocalBus | None = None,
    ) -> None:
        self.key = key
        self._src = src
        self._counters = counters
        self._local = local
        self._local_generation = -1
        self._local_handlers: tuple[LocalHandler, ...] = ()
        self._local_wants_payload = False
        # BLOCK: a put waits until every subscriber's link has room, so nothing is lost
        # but one slow subscriber holds the publisher back. DROP: the message is given
        # up on the congested link only (after Zenoh's wait_before_drop), and the other
        # subscribers still get it.
        congestion = zenoh.CongestionControl.DROP if droppable else zenoh.CongestionControl.BLOCK
        self._pub = session.declare_publisher(
            key,
            congestion_control=congestion,
            priority=zenoh.Priority.REAL_TIME,
            express=express,
            encoding=MSGPACK,
        )
        self.seq = 0
        self._last: bytes | _Outgoing | None = None
        self._queryable = session.declare_queryable(key, self._answer) if queryable else None

    def _answer(self, query: zenoh.Query) -> None:
        last = self.last
        if last is not None:
            query.reply(self.key, last, encoding=MSGPACK)

    @property
    def last(self) -> bytes | None:
        """The payload of the last message put, or ``None`` before the first."""
        last = self._last
        return last.payload() if isinstance(last, _Outgoing) else last

    def put(self, body: Message, *, sim_t: float | None = None) -> None:
        """Encode and publish ``body``.

        With a :class:`LocalBus` the components of this process that read the key get
        the message by a direct call, on this thread, after the Zenoh put (or after it
        was queued for the tick's end, encoded only then: :meth:`LocalBus.defer_puts`).
        """
        t = time.monotonic()
        seq = self.seq
        self.seq = seq + 1
        local = self._local
        if local is None:
            payload = messages.encode(body, seq=seq, src=self._src, sim_t=sim_t, t=t)
            self._last = payload
            self._pub.put(payload)
            if self._counters is not None:
                self._counters.published += 1
            return
        outgoing = _Outgoing(body, seq, self._src, sim_t, t)
        self._last = outgoing
        local.send(self._pub, outgoing)
        if self._counters is not None:
            self._counters.published += 1
        if self._local_generation != local.generation:
            self._local_generation = local.generation
            self._local_handlers = local.handlers(self.key)
            self._local_wants_payload = local.wants_payload(self.key)
        if self._local_handlers:
            header = _new_header(Header, (seq, t, sim_t, self._src, body.TYPE, SCHEMA_VERSION))
            payload_or_none = outgoing.payload() if self._local_wants_payload else None
            for handler in self._local_handlers:
                handler(self.key, header, body, payload_or_none)

    def undeclare(self) -> None:
        """Withdraw the publisher and its queryable."""
        if self._queryable is not None:
            self._queryable.undeclare()
        self._pub.undeclare()


def decode_counted(
    payload: bytes, expected: type[M], counters: Counters, freshness: messages.Freshness | None
) -> tuple[messages.Header, M] | None:
    """Decode and check a payload; on any problem count it as dropped and return ``None``."""
    counters.received += 1
    try:
        header, body = messages.decode(payload, expected)
        if freshness is not None:
            freshness.check(header)
    except MessageError as exc:
        counters.drop(exc.kind, exc.detail)
        return None
    return header, body


def health_message(
    counters: Counters,
    *,
    started: float,
    tick_rate: float,
    state: str = "running",
    info: dict[str, float] | None = None,
    detail: str = "",
) -> Health:
    """A :class:`~pendulab.wire.messages.Health` snapshot of a service."""
    return Health(
        service=counters.service,
        state=state,
        uptime=max(0.0, time.monotonic() - started),
        tick_rate=max(0.0, tick_rate),
        received=counters.received,
        published=counters.published,
        dropped=dict(counters.dropped),
        info=dict(info or {}),
        detail=detail,
    )


def operator_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """A publisher for one operator command (the dashboard's buttons, ``pendulab op``).

    An operator's press is rare and must arrive, an E-STOP above all: it blocks rather
    than drops on a congested link (Zenoh's default for a put drops when the link's
    queue is full) and goes ahead of bulk data at Zenoh's interactive priority.
    """
    return session.declare_publisher(
        key,
        encoding=MSGPACK,
        congestion_control=zenoh.CongestionControl.BLOCK,
        priority=zenoh.Priority.INTERACTIVE_HIGH,
    )


def query_latest(
    session: zenoh.Session, selector: str, *, timeout: float = 2.0
) -> list[tuple[str, bytes]]:
    """``session.get`` returning ``(key, payload)`` of every successful reply."""
    out = []
    for reply in session.get(selector, timeout=timeout):
        if reply.ok is not None:
            out.append((str(reply.ok.key_expr), reply.ok.payload.to_bytes()))
    return out


def alive_services(session: zenoh.Session, selector: str, *, timeout: float = 1.0) -> set[str]:
    """Names of the services whose liveliness tokens match ``selector``."""
    names = set()
    for reply in session.liveliness().get(selector, timeout=timeout):
        if reply.ok is not None:
            names.add(str(reply.ok.key_expr).rsplit("/", 1)[-1])
    return names
