"""The comparison report's chart and intervals (experiments.report)."""

from __future__ import annotations

import math

import pytest

from experiments import report
from tunnelpark_gym.learning import tables


@pytest.mark.parametrize("n", [1, 7, 100, 200])
@pytest.mark.parametrize("k", [0, 1, 3])
def test_wilson_interval_holds_the_rate_and_matches_its_formula(n, k):
    for hits in {0, min(k, n), n - min(k, n), n}:
        p = hits / n
        lo, hi = tables._wilson(p, n)
        assert 0.0 <= lo <= hi <= 1.0
        assert lo <= p + 1e-12 and p - 1e-12 <= hi
        # the Wilson bounds solve |p - q| = z sqrt(q (1 - q) / n) for q
        z = 1.96
        for q in (lo, hi):
            if 1e-9 < q < 1.0 - 1e-9:  # (an end of [0, 1] is the bound up to rounding)
                assert math.isclose(abs(p - q), z * math.sqrt(q * (1 - q) / n), rel_tol=1e-9)


def test_chart_draws_rates_of_zero_and_one(tmp_path):
    """0 % and 100 % rows (random and planner) whose Wilson bound equals the rate up to
    rounding draw without a negative error bar."""
    rows = [
        {"policy": pol, "family": fam, "success_rate": p, "episodes": 100}
        for pol, p in (("planner", 1.0), ("random", 0.0), ("bc", 0.57))
        for fam in ("angled", "cluttered")
    ]
    path = tmp_path / "success.png"
    report.plot_success(path, rows, ["planner", "bc", "random"], ["angled", "cluttered"], 100)
    assert path.stat().st_size > 1000
