"""The acquisition's command watchdog: the rule that stops the motors on its own.

A command is valid for as long as the readings it answers are recent. Each of its
clocks blames one part of the loop, and any of them trips it:

* *no command* (the supervisor, or the network to it): readings went out more than
  ``timeout_s`` ago and no command answers them yet. The time runs from those
  readings, not from the last command's arrival: a loop that was itself late to its
  next tick (its process not scheduled for a moment) asked nobody for anything
  meanwhile, and its own lateness is the third clock's to judge;
* *a stale command* (the chain): a command arrived more than ``timeout_s`` after the
  readings it answers went out. A stall in the middle of the chain gives it: a
  process stopped (SIGSTOP, a page fault storm, a swap-out) while a tick's messages
  were on their way delivers them when it runs again, each stage stamping its arrival
  afresh, and only the age of the readings at the command's arrival tells that it was
  computed from a rig state half a second old. Applying it would push the motors on a
  stale picture. A stale 0 V command while 0 V is on the outputs pushes nothing: the
  rig at rest, it passes (counted in ``stale_at_rest_ticks``), and the next command is
  judged on its own, so a stall of the chain at rest latches nothing while a stale
  command that would move a motor, or take one off a held command, still trips;
* *outputs held* (the loop itself, when this host's clock paces it): the command now
  on the motors was applied more than ``timeout_s`` ago. A stall of the loop's own
  process gives it, while the plant was being stepped or between two ticks: the chain
  answers the readings at once when it runs again, so both clocks above read fresh,
  yet the outputs sat unchanged through the stall (a DAQ's outputs hold; a board has
  a watchdog of its own, and a device-paced loop leaves this clock to it). 0 V held is
  no hazard: a loop late at rest trips nothing, which on a shared two-core host is the
  difference between a rig that can sit idle and one that latches now and then.

Once tripped it stays tripped (0 V) until :meth:`CommandWatchdog.rearm`: an explicit
operator re-arm, never a command that happens to arrive in time again.

No clock of its own: the caller passes ``now`` (monotonic seconds).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class CommandWatchdog:
    """Latching watchdog on the age of the actuator command [s].

    Parameters
    ----------
    timeout_s
        The longest wait for an answer to readings, age of the readings at the
        command's arrival, and hold of one non-zero command on the outputs [s].
    """

    timeout_s: float
    tripped: bool = False
    reason: str = ""
    #: Ticks at which a stale 0 V command passed with the rig at rest.
    stale_at_rest_ticks: int = 0

    def check(
        self,
        now: float,
        *,
        waiting_since: float,
        received_at: float,
        answers_sent_at: float,
        applied_at: float | None = None,
        at_rest: bool = False,
    ) -> bool:
        """Judge the latest command before it is applied; True exactly when the
        watchdog trips now.

        ``waiting_since`` is when the oldest readings that no command answers yet were
        published (``now`` when the latest command answers the newest; its arrival when
        those readings' time is unknown). ``received_at`` is when the latest command
        arrived and ``answers_sent_at`` when the readings it answers were published (its
        arrival when unknown). ``applied_at`` is when the command now on the motors was
        applied: ``math.inf`` when that is 0 V, ``None`` when the loop is not paced by
        this host's clock (and the check is not made). ``at_rest`` says that the latest
        command is 0 V and so are the outputs now: a stale command then changes nothing.
        """
        if self.tripped:
            return False
        if (silent_s := now - waiting_since) > self.timeout_s:
            self.reason = f"no actuator command for {1e3 * silent_s:.0f} ms"
        elif (age_s := received_at - answers_sent_at) > self.timeout_s and not at_rest:
            self.reason = f"the actuator command answers readings {1e3 * age_s:.0f} ms old"
        elif applied_at is not None and (held_s := now - applied_at) > self.timeout_s:
            held_ms = 1e3 * held_s
            self.reason = f"the outputs held one command for {held_ms:.0f} ms (the loop stalled)"
        else:
            if age_s > self.timeout_s:
                self.stale_at_rest_ticks += 1
            return False
        self.tripped = True
        return True

    def rearm(self) -> None:
        """An explicit re-arm: commands count again from the next one."""
        self.tripped = False
        self.reason = ""
