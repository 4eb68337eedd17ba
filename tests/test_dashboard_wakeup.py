"""The wake-up of viser's message sender, given from a thread other than viser's loop.

The dashboard changes viser handles from several threads. Viser wakes its sender with
:class:`asyncio.Event`, which is not thread-safe: a ``set()`` from another thread that
lands inside ``wait()`` (after the flag is read, before the waiter is queued) is lost,
and the page freezes for good. These tests put the ``set()`` exactly there.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable

from pendulab.dashboard.wakeup import LoopBoundEvent, install

EventMaker = Callable[[asyncio.AbstractEventLoop], asyncio.Event]


def woke_after_set_inside_wait(make_event: EventMaker) -> bool:
    """Whether a waiter wakes when another thread sets the event inside its ``wait()``.

    ``wait()`` reads the flag, then asks for its loop, then queues its future: the
    loop lookup is held until this thread has called ``set()``.
    """
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, daemon=True)
    thread.start()
    try:
        event = make_event(loop)
        in_wait, set_given = threading.Event(), threading.Event()
        get_loop = event._get_loop

        def held_get_loop() -> asyncio.AbstractEventLoop:
            in_wait.set()
            assert set_given.wait(5.0)
            return get_loop()

        event._get_loop = held_get_loop  # type: ignore[method-assign]
        waiter = asyncio.run_coroutine_threadsafe(event.wait(), loop)
        assert in_wait.wait(5.0)
        event.set()  # from this thread, between the flag check and the queueing
        set_given.set()
        try:
            waiter.result(timeout=1.0)
            return True
        except TimeoutError:
            waiter.cancel()
            return False
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(5.0)
        loop.close()


def test_a_plain_asyncio_event_loses_that_wakeup() -> None:
    # The failure the dashboard's page freeze came from: if this ever passes, Python
    # made the event thread-safe and the patch can go.
    assert not woke_after_set_inside_wait(lambda loop: asyncio.Event())


def test_a_loop_bound_event_wakes_its_waiter() -> None:
    assert woke_after_set_inside_wait(LoopBoundEvent)


def test_a_loop_bound_event_set_in_its_loop_is_immediate() -> None:
    async def main() -> bool:
        event = LoopBoundEvent(asyncio.get_running_loop())
        event.set()
        return event.is_set()

    assert asyncio.run(main())


def test_set_after_the_loop_closed_is_harmless() -> None:
    loop = asyncio.new_event_loop()
    event = LoopBoundEvent(loop)
    loop.close()
    event.set()
    assert not event.is_set()


def test_every_buffer_of_a_real_viser_server_gets_the_safe_event() -> None:
    import viser
    from harness import free_port
    from viser.infra._async_message_buffer import AsyncMessageBuffer

    assert install()
    assert install()  # idempotent
    server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    try:
        broadcast = server._websock_server._broadcast_buffer
        assert isinstance(broadcast.message_event, LoopBoundEvent)
        # Per-browser buffers are made on connection, in viser's loop, the same way.
        loop = server.get_event_loop()
        per_client = AsyncMessageBuffer(loop, persistent_messages=False)
        assert isinstance(per_client.message_event, LoopBoundEvent)
        assert per_client.message_event._home is loop
    finally:
        server.stop()
