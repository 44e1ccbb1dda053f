"""The line-quality estimate and the retry budgets it gives (drivers.line_quality)."""

from __future__ import annotations

import math

import pytest

from drivers.line_quality import Attempts, SuccessRate, attempts_for


def test_a_fresh_line_is_clean_and_a_bad_run_shows_within_a_few_trials() -> None:
    rate = SuccessRate(window=100)
    assert rate.rate == 1.0
    for _ in range(10):
        rate.record(False)
    assert rate.rate == pytest.approx(1 / 11)
    for _ in range(100):
        rate.record(True)  # the window forgets the bad run
    assert rate.rate == 1.0
    with pytest.raises(ValueError):
        SuccessRate(window=0)


def test_the_lower_bound_is_what_a_budget_raised_to_a_power_should_assume() -> None:
    rate = SuccessRate(window=200)
    assert rate.lower_bound() == 1.0  # nothing measured yet
    for i in range(200):
        rate.record(i % 10 != 0)  # 90 % succeed
    assert 0.80 < rate.lower_bound() < 0.84  # about three standard deviations (2.1 %) below 0.9
    assert rate.rate > 0.9
    assert rate.lower_bound(z=0.0) == pytest.approx(0.9)
    for _ in range(200):
        rate.record(False)
    assert rate.lower_bound() == 0.0


def test_the_budget_leaves_the_chosen_risk_within_floor_and_cap() -> None:
    assert attempts_for(1.0, 17, 170) == 17
    assert attempts_for(0.0, 17, 170) == 170
    needed = attempts_for(0.1, 17, 1000, risk=1e-3)
    assert (1 - 0.1) ** needed <= 1e-3 < (1 - 0.1) ** (needed - 1)
    assert needed == math.ceil(math.log(1e-3) / math.log(0.9)) == 66
    assert attempts_for(0.1, 17, 1000) == 132  # the default risk: one in a million
    assert attempts_for(0.1, 17, 40) == 40
    assert attempts_for(0.9, 17, 170) == 17  # a good line: the configured budget
    with pytest.raises(ValueError):
        attempts_for(0.5, 0, 10)
    with pytest.raises(ValueError):
        attempts_for(0.5, 10, 5)


def test_attempts_ask_the_budget_before_each_one() -> None:
    budgets = iter([2, 2, 4, 4, 4])
    attempts = Attempts(lambda: next(budgets))
    assert list(attempts) == [0, 1, 2, 3]
    assert attempts.count == 4
