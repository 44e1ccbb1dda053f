"""How good a serial line is, as its driver measures it, and the retry budgets that follow.

A driver checks everything that crosses its line (an echo per typed character, a CRC per
frame), so it knows, trial by trial, how often a piece of its traffic crosses intact.
``SuccessRate`` keeps that figure over the recent trials; ``attempts_for`` turns it into how
many times an operation may be tried before it is given up: enough that a line as good as the
one measured fails the operation once in ``1 / risk`` times, never fewer than the driver's
configured budget and never more than its cap. A bad line then slows a job down instead of
stopping it; a dead one (silence) is still noticed by the drivers' timeouts, which these
budgets do not stretch. Retrying stays as safe as before: only how often changes.
"""

from __future__ import annotations

import collections
import math
import threading
from collections.abc import Callable, Iterator

# The chance left that an operation fails on a line as good as measured. A dock makes some
# 500 exchanges: one in a thousand each (the first choice) failed a dock at 2 % noise on the
# bench; one in a million each leaves a dock's odds near one in two thousand, at the cost of
# about twice the attempts in the rare long runs of failures.
DEFAULT_RISK = 1e-6


class SuccessRate:
    """The fraction of the last ``window`` trials that succeeded, with one success assumed
    beforehand: 1.0 on a line not yet tried, and within a few failures of a line turning bad
    (after 10 failures in a row on a fresh one, 1/11)."""

    def __init__(self, window: int = 100) -> None:
        if window < 1:
            raise ValueError("window must be >= 1")
        self._outcomes: collections.deque[bool] = collections.deque(maxlen=window)
        self._successes = 0
        self._lock = threading.Lock()

    def record(self, ok: bool) -> None:
        with self._lock:
            if len(self._outcomes) == self._outcomes.maxlen:
                self._successes -= self._outcomes[0]
            self._outcomes.append(ok)
            self._successes += ok

    @property
    def rate(self) -> float:
        with self._lock:
            return (self._successes + 1) / (len(self._outcomes) + 1)

    def lower_bound(self, z: float = 3.0) -> float:
        """The rate the recent trials rule out only ``z`` standard deviations below (Wilson's
        score interval): what a budget should assume when it raises the rate to a power, since
        an estimate a few per cent high over 200 trials is ten times too high over 30 in a row."""
        with self._lock:
            n, successes = len(self._outcomes), self._successes
        if n == 0:
            return 1.0
        p, z2 = successes / n, z * z
        centre = p + z2 / (2 * n)
        spread = z * math.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
        return max(0.0, (centre - spread) / (1 + z2 / n))


def attempts_for(success: float, floor: int, cap: int, risk: float = DEFAULT_RISK) -> int:
    """Attempts of an operation that succeeds with probability ``success`` each time, so that
    all of them fail with probability ``risk`` at most; within ``floor``..``cap``."""
    if floor < 1 or cap < floor:
        raise ValueError(f"need 1 <= floor <= cap, got {floor}, {cap}")
    if success >= 1.0:
        return floor
    if success <= 0.0:
        return cap
    needed = math.ceil(math.log(risk) / math.log1p(-success))
    return max(floor, min(cap, needed))


class Attempts:
    """The attempt numbers 0, 1, 2, ... while ``budget()``, asked afresh before each attempt
    (the line's measured quality changes as the attempts fail), allows; ``count`` is how many
    were made."""

    def __init__(self, budget: Callable[[], int]) -> None:
        self._budget = budget
        self.count = 0

    def __iter__(self) -> Iterator[int]:
        while self.count < self._budget():
            self.count += 1
            yield self.count - 1
