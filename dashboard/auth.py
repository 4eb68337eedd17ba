"""Who may operate the rig from the dashboard: a login with a token when the page is exposed.

Bound to loopback (the default) the page is reachable only from the rig computer, whose
users can run ``pendulab op`` anyway: no login. Served on any other address
(``--host``), anyone on the network could open it, so every browser must first log in
with the dashboard's token before its presses reach the rig. The one exception is the
emergency stop, which works for anyone at any time: stopping the rig is never the
danger, and an e-stop that asks for a password is not an e-stop.

Why a token and not per-person accounts: the dashboard is one Zenoh identity (in the
secure profile the ``dashboard`` operator), so the rig cannot tell people apart behind
it anyway; the token decides who may use that identity. It is compared in constant time,
and five wrong tries lock a browser out for 30 s. The page travels as plain HTTP and
websocket: on a network you do not trust, reach it through an SSH tunnel or a TLS
proxy (``docs/security.md``), since the token does not encrypt anything.

This module is the pure core (:class:`LoginGate`); ``dashboard/app.py`` shows the login
box and asks the gate before sending each command.
"""

from __future__ import annotations

import hmac
import os
import secrets
from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

#: Commands anyone may send without logging in.
ALWAYS_ALLOWED = frozenset({"estop"})
#: The environment variable that may carry the token instead of a file.
TOKEN_ENV = "PENDULAB_DASHBOARD_TOKEN"
#: Shortest token accepted from a file or the environment (characters).
MIN_TOKEN_LENGTH = 12


class TokenError(ValueError):
    """A token file that cannot be used (the message names the file)."""


class LoginResult(Enum):
    """What one login attempt came to."""

    OK = "ok"
    WRONG = "wrong"
    LOCKED = "locked"


@dataclass
class LoginGate:
    """Which browsers may send operator commands.

    Parameters
    ----------
    token : str or None
        The token a browser must enter; ``None``: no login needed (loopback).
    max_failures : int
        Wrong tries in a row after which a browser is locked out.
    lockout : float
        How long a lockout lasts [s].
    """

    token: str | None
    max_failures: int = 5
    lockout: float = 30.0
    authorised: set[int] = field(default_factory=set)
    _failures: dict[int, int] = field(default_factory=dict)
    _locked_until: dict[int, float] = field(default_factory=dict)
    #: Commands refused because the browser had not logged in.
    refused: int = 0
    #: Wrong tokens entered, all browsers together.
    wrong: int = 0

    @property
    def required(self) -> bool:
        """Whether browsers must log in."""
        return self.token is not None

    def allows(self, command: str, client_id: int | None) -> bool:
        """Whether ``command`` from browser ``client_id`` may go to the rig.

        ``client_id`` is ``None`` for a change made by the dashboard itself (a value
        synchronised from the rig), which is never a command.
        """
        if not self.required or command in ALWAYS_ALLOWED:
            return True
        return client_id is not None and client_id in self.authorised

    def refuse(self) -> None:
        """Count one refused command."""
        self.refused += 1

    def log_in(self, client_id: int, attempt: str, now: float) -> LoginResult:
        """Check one attempt of browser ``client_id`` at time ``now`` [s]."""
        if not self.required:
            self.authorised.add(client_id)
            return LoginResult.OK
        if now < self._locked_until.get(client_id, -float("inf")):
            return LoginResult.LOCKED
        assert self.token is not None
        if hmac.compare_digest(attempt.strip().encode(), self.token.encode()):
            self.authorised.add(client_id)
            self._failures.pop(client_id, None)
            return LoginResult.OK
        self.wrong += 1
        failures = self._failures[client_id] = self._failures.get(client_id, 0) + 1
        if failures >= self.max_failures:
            self._locked_until[client_id] = now + self.lockout
            self._failures[client_id] = 0
            return LoginResult.LOCKED
        return LoginResult.WRONG

    def locked_for(self, client_id: int, now: float) -> float:
        """Seconds left of browser ``client_id``'s lockout (0 if none)."""
        return max(0.0, self._locked_until.get(client_id, 0.0) - now)

    def forget(self, client_id: int) -> None:
        """A browser went away: its login ends with it (its lockout does not)."""
        self.authorised.discard(client_id)
        self._failures.pop(client_id, None)


def read_token_file(path: str | Path) -> str:
    """The token in ``path`` (its first line, stripped).

    Raises
    ------
    TokenError
        The file is missing, unreadable, empty, shorter than :data:`MIN_TOKEN_LENGTH`,
        or readable by others than its owner.
    """
    p = Path(path).expanduser()
    try:
        mode = p.stat().st_mode
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise TokenError(f"{p}: no such token file") from None
    except IsADirectoryError:
        raise TokenError(f"{p}: is a directory, not a token file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TokenError(f"{p}: cannot read the token: {exc}") from None
    if mode & 0o077:
        raise TokenError(f"{p}: readable by others (mode {mode & 0o777:o}); chmod 600 it")
    lines = text.strip().splitlines()
    token = lines[0].strip() if lines else ""
    if len(token) < MIN_TOKEN_LENGTH:
        raise TokenError(f"{p}: the token must be at least {MIN_TOKEN_LENGTH} characters")
    return token


def choose_token(token_file: str | None, *, exposed: bool) -> tuple[str | None, str]:
    """The token to require and where it came from.

    A token file wins, then :data:`TOKEN_ENV`; an exposed page with neither gets a
    fresh random token (to be shown in the service's log, as notebook servers do). On
    loopback without either: no login.

    Returns
    -------
    token : str or None
    source : str
        ``"file <path>"``, ``"environment"``, ``"generated"`` or ``"none"``.
    """
    if token_file:
        return read_token_file(token_file), f"file {token_file}"
    from_env = os.environ.get(TOKEN_ENV, "").strip()
    if from_env:
        if len(from_env) < MIN_TOKEN_LENGTH:
            raise TokenError(
                f"{TOKEN_ENV}: the token must be at least {MIN_TOKEN_LENGTH} characters"
            )
        return from_env, "environment"
    if exposed:
        return secrets.token_urlsafe(18), "generated"
    return None, "none"
