"""Polling for the tests that wait on threads, servers and pages (imported as `waiting`)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any


def _sleep() -> None:
    time.sleep(0.01)


def wait_until(
    predicate: Callable[[], Any], timeout_s: float = 10.0, *, pause: Callable[[], None] = _sleep
) -> Any:
    """Poll `predicate` until it is truthy and return its value; fail after `timeout_s`.

    `pause` runs between polls (a browser test pumps Playwright's connection there).
    """
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached in time")
        pause()
