"""Make viser's "a message is waiting" wake-up safe to give from any thread.

Viser 1.1 keeps outgoing messages in a buffer per connection (``AsyncMessageBuffer``)
whose sender waits on an :class:`asyncio.Event` in viser's own event-loop thread. Every
handle change (``handle.value = …``), whichever thread makes it, pushes a message and
calls that event's ``set()`` directly. :class:`asyncio.Event` is not thread-safe:
``wait()`` first checks the flag, then appends its future to the waiters. A ``set()``
from another thread that lands between the two raises the flag with nobody to wake; the
sender then sleeps on a future no one resolves, and every later ``set()`` is a no-op
because the flag is already up. The connection stays open (the websocket's pings go on)
but no update reaches that browser again: the page freezes while the dashboard runs on.

The dashboard changes handles from its frame loop, from viser's callback threads and
from the threads that query the rig, and the services run with a short GIL switch
interval, so the window is hit now and then (seen in the browser tests, not reproduced
on demand). :func:`install` replaces that event in every buffer viser creates by a
:class:`LoopBoundEvent`, which hands a ``set()`` from any other thread to its own loop
(``call_soon_threadsafe``), where it cannot interleave with ``wait()``.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
from typing import Any

_MARK = "_pendulab_loop_bound"


class LoopBoundEvent(asyncio.Event):
    """An :class:`asyncio.Event` whose :meth:`set` may be called from any thread.

    Parameters
    ----------
    loop : asyncio.AbstractEventLoop
        The loop whose coroutines wait on the event.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self._home = loop

    def set(self) -> None:
        """Raise the flag now in the loop's thread, or soon (in that thread) elsewhere."""
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._home:
            super().set()
            return
        # A closed loop (RuntimeError) has nobody left to wake.
        with contextlib.suppress(RuntimeError):
            self._home.call_soon_threadsafe(self._set_in_loop)

    def _set_in_loop(self) -> None:
        super().set()


def install() -> bool:
    """Give every viser message buffer created from now on a :class:`LoopBoundEvent`.

    Idempotent; call it before creating the ``ViserServer``.

    Returns
    -------
    bool
        ``True`` if viser's buffer has the expected shape and is now patched (or already
        was); ``False`` if this viser differs, in which case nothing is changed.
    """
    try:
        from viser.infra._async_message_buffer import AsyncMessageBuffer
    except ImportError:
        return False
    fields = getattr(AsyncMessageBuffer, "__dataclass_fields__", {})
    if "message_event" not in fields or "event_loop" not in fields:
        return False
    original = AsyncMessageBuffer.__init__
    if getattr(original, _MARK, False):
        return True

    @functools.wraps(original)
    def init_with_safe_event(self: Any, *args: Any, **kwargs: Any) -> None:
        original(self, *args, **kwargs)
        self.message_event = LoopBoundEvent(self.event_loop)

    setattr(init_with_safe_event, _MARK, True)
    AsyncMessageBuffer.__init__ = init_with_safe_event  # type: ignore[method-assign]
    return True
