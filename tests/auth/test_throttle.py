"""The sign-in throttle's arithmetic on a stepped clock (app/auth/throttle.py)."""

from __future__ import annotations

from app.auth import throttle as t
from app.auth.throttle import SignInThrottle


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_five_wrong_passwords_are_free_then_each_doubles_the_lock() -> None:
    clock = Clock()
    th = SignInThrottle(clock)
    locks = [th.failed("Ana", "10.0.0.1") for _ in range(t.FREE)]
    assert locks == [0.0] * t.FREE and th.wait_s("ana", "10.0.0.1") == 0.0
    assert th.failed("ana", "10.0.0.1") == t.BASE_S
    assert th.wait_s("ANA ", "10.0.0.9") == t.BASE_S, "the account is locked from any address"
    clock.now += t.BASE_S
    assert th.wait_s("ana", "10.0.0.1") == 0.0
    assert [th.failed("ana", "10.0.0.1") for _ in range(3)] == [2 * t.BASE_S, 4 * t.BASE_S, 8 * t.BASE_S]
    for _ in range(30):
        th.failed("ana", "10.0.0.1")
    assert th.wait_s("ana", "10.0.0.1") == t.MAX_S, "never more than the cap"


def test_the_right_password_and_an_admins_unlock_clear_the_account() -> None:
    clock = Clock()
    th = SignInThrottle(clock)
    for _ in range(t.FREE + 1):
        th.failed("bo", "a")
    assert th.failures("bo") == t.FREE + 1 and th.clear("bo") and not th.clear("bo")
    assert th.wait_s("bo", "b") == 0.0
    th.failed("bo", "a")
    th.succeeded("bo")
    assert th.failures("bo") == 0


def test_an_address_guessing_many_names_is_locked_after_its_own_allowance() -> None:
    clock = Clock()
    th = SignInThrottle(clock)
    for i in range(t.FREE_CLIENT):
        th.failed(f"name{i}", "203.0.113.7")
    assert th.wait_s("someone-else", "203.0.113.7") == 0.0
    assert th.failed("name-x", "203.0.113.7") == t.BASE_S
    assert th.wait_s("someone-else", "203.0.113.7") == t.BASE_S and th.wait_s("someone-else", "198.51.100.1") == 0


def test_a_count_an_hour_old_starts_again() -> None:
    clock = Clock()
    th = SignInThrottle(clock)
    for _ in range(t.FREE):
        th.failed("cy", "a")
    clock.now += t.FORGET_S + 1
    assert th.failed("cy", "a") == 0.0 and th.failures("cy") == 1
