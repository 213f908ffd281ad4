"""Chi-square CDF and quantiles against closed forms (and SciPy where installed)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from doa_daemon.pipeline.chi2 import chi2_cdf, chi2_quantile, chi2_sf


def _even_dof_cdf(x: float, dof: int) -> float:
    """Closed form for even dof = 2k: 1 - exp(-x/2) sum_{i<k} (x/2)^i / i!."""
    half = 0.5 * x
    return 1.0 - math.exp(-half) * sum(half ** i / math.factorial(i) for i in range(dof // 2))


@given(x=st.floats(0.0, 80.0), k=st.integers(1, 8))
def test_cdf_matches_the_closed_form_for_even_dof(x: float, k: int) -> None:
    assert chi2_cdf(x, 2 * k) == pytest.approx(_even_dof_cdf(x, 2 * k), rel=1e-12, abs=1e-14)


@given(x=st.floats(0.0, 60.0))
def test_cdf_with_one_dof_is_erf(x: float) -> None:
    assert chi2_cdf(x, 1) == pytest.approx(math.erf(math.sqrt(0.5 * x)), rel=1e-12, abs=1e-14)


@given(p=st.floats(1e-9, 1.0 - 1e-9), dof=st.integers(1, 700))
def test_quantile_inverts_the_cdf(p: float, dof: int) -> None:
    x = chi2_quantile(p, dof)
    if p <= 0.5:
        assert chi2_cdf(x, dof) == pytest.approx(p, rel=1e-9)
    else:
        assert chi2_sf(x, dof) == pytest.approx(1.0 - p, rel=1e-9)


def test_known_gate_values() -> None:
    # Tabulated: chi2(0.999, 6) = 22.458, chi2(0.95, 1) = 3.841 (Abramowitz and Stegun 26.8).
    assert chi2_quantile(0.999, 6) == pytest.approx(22.4577444848253, rel=1e-12)
    assert chi2_quantile(0.95, 1) == pytest.approx(3.84145882069412, rel=1e-12)
    # dof 2: exponential, x = -2 log(1 - p); the far upper tail keeps its digits.
    p = 1.0 - 1e-12
    assert chi2_quantile(p, 2) == pytest.approx(-2.0 * math.log(1.0 - p), rel=1e-12)


def test_agrees_with_scipy() -> None:
    stats = pytest.importorskip("scipy.stats")
    for p in (1e-6, 0.025, 0.5, 0.975, 0.999, 1.0 - 1e-10):
        for dof in (1, 2, 3, 6, 9, 600):
            assert chi2_quantile(p, dof) == pytest.approx(stats.chi2.ppf(p, dof), rel=1e-9)


@pytest.mark.parametrize(("p", "dof", "word"), [(0.0, 6, "0 < p < 1"), (1.0, 6, "0 < p < 1"),
                                                (0.5, 0, "degrees of freedom")])
def test_bad_arguments_are_named(p: float, dof: int, word: str) -> None:
    with pytest.raises(ValueError, match=word):
        chi2_quantile(p, dof)
