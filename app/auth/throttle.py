"""Password guessing costs time: wrong passwords in a row lock the account and the client out for a while.

Per account name the first `FREE` wrong passwords cost nothing (per client address, on any names,
`FREE_CLIENT`); each one after locks that name (or address) for `BASE_S` doubled per further failure,
at most `MAX_S`. A locked sign-in is
refused at once, without hashing (so a flood costs the station no argon2 work). The right password clears
the account's count; an admin clears a lock from the admin page or `POST /api/accounts/{name}/unlock`.
Counts live in the station's memory: a restart clears them (a guesser cannot make one).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

FREE = 5  # wrong passwords in a row of one account before its first lock: a person mistyping is not slowed
FREE_CLIENT = 20  # of one client address, on any names (a lab's machines may share one address)
BASE_S = 2.0  # the first lock; each further failure doubles it
MAX_S = 900.0  # at most a quarter of an hour
FORGET_S = 3600.0  # a count with no failure for an hour starts again


@dataclass
class _Count:
    failures: int = 0
    last: float = 0.0
    locked_until: float = 0.0


class SignInThrottle:
    """Counts wrong passwords per account name and per client address; says how long each must wait."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._counts: dict[tuple[str, str], _Count] = {}
        self._lock = threading.Lock()

    def wait_s(self, name: str, client: str) -> float:
        """Seconds before a sign-in of `name` from `client` is tried again (0: try now)."""
        now = self._clock()
        with self._lock:
            return max(0.0, *(self._get(key, now).locked_until - now for key in self._keys(name, client)))

    def failed(self, name: str, client: str) -> float:
        """A wrong password: counts it for both; returns the lock it sets (0: none yet)."""
        now = self._clock()
        lock = 0.0
        with self._lock:
            for key in self._keys(name, client):
                count = self._get(key, now)
                count.failures += 1
                count.last = now
                free = FREE if key[0] == "account" else FREE_CLIENT
                if count.failures > free:
                    wait = min(BASE_S * 2 ** (count.failures - free - 1), MAX_S)
                    count.locked_until = now + wait
                    lock = max(lock, wait)
        return lock

    def succeeded(self, name: str) -> None:
        with self._lock:
            self._counts.pop(("account", name.strip().lower()), None)

    def clear(self, name: str) -> bool:
        """The admin's unlock of an account; True when it had a count."""
        with self._lock:
            return self._counts.pop(("account", name.strip().lower()), None) is not None

    def failures(self, name: str) -> int:
        with self._lock:
            count = self._counts.get(("account", name.strip().lower()))
            return 0 if count is None else count.failures

    @staticmethod
    def _keys(name: str, client: str) -> tuple[tuple[str, str], tuple[str, str]]:
        return ("account", name.strip().lower()), ("client", client)

    def _get(self, key: tuple[str, str], now: float) -> _Count:
        count = self._counts.get(key)
        if count is None or (now - count.last > FORGET_S and now >= count.locked_until):
            count = self._counts[key] = _Count()
        return count
