"""Polling for the tests that wait on threads, servers and pages (imported as `waiting`)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from isp_studio.browser import poll


def _sleep() -> None:
    time.sleep(0.01)


def wait_until(
    predicate: Callable[[], Any],
    timeout_s: float = 10.0,
    *,
    pause: Callable[[], None] = _sleep,
    describe: Callable[[], str] | None = None,
) -> Any:
    """Poll `predicate` until it is truthy and return its value; fail the test after
    `timeout_s`. `pause` runs between polls (a browser test pumps Playwright's connection);
    `describe()`, if given, says in the failure what was seen instead."""
    try:
        return poll(predicate, timeout_s, pause)
    except TimeoutError:
        seen = f": {describe()}" if describe is not None else ""
        raise AssertionError(f"condition not reached in {timeout_s:g} s{seen}") from None
