"""Chi-square distribution function and quantiles, for gates set from the config.

Gates are configured as probabilities (``association_gate_probability = 0.999``)
and turned into thresholds once, when an owner is built, so the hot path only
compares numbers. The chi-square CDF with k degrees of freedom is the regularised
lower incomplete gamma function (Abramowitz and Stegun 26.4.19)::

    F(x; k) = P(k/2, x/2),   P(a, y) = gamma(a, y) / Gamma(a)

evaluated by its power series for y < a + 1 and by the Lentz continued fraction of
Q = 1 - P otherwise (Numerical Recipes, 3rd ed., section 6.2). The quantile is the
root of F(x; k) = p found by bisection to machine precision.
"""

from __future__ import annotations

import math

__all__ = ["chi2_cdf", "chi2_quantile", "chi2_sf"]

_EPS = 1e-16          # relative accuracy of the series and continued fraction
_TINY = 1e-300        # Lentz's guard against a zero denominator
_MAX_TERMS = 10_000   # both expansions converge in O(sqrt(a)) terms for our k


def _regularised_gamma(a: float, y: float) -> tuple[float, float]:
    """(P(a, y), Q(a, y)) for a > 0, y >= 0, each computed where it is accurate."""
    if y <= 0.0:
        return 0.0, 1.0
    log_prefactor = a * math.log(y) - y - math.lgamma(a)
    if y < a + 1.0:
        term = 1.0 / a
        total = term
        for n in range(1, _MAX_TERMS):
            term *= y / (a + n)
            total += term
            if abs(term) < abs(total) * _EPS:
                break
        p = min(1.0, total * math.exp(log_prefactor))
        return p, 1.0 - p
    # Continued fraction for Q(a, y), modified Lentz.
    b = y + 1.0 - a
    c = 1.0 / _TINY
    d = 1.0 / b
    h = d
    for n in range(1, _MAX_TERMS):
        an = -n * (n - a)
        b += 2.0
        d = an * d + b
        d = _TINY if abs(d) < _TINY else d
        c = b + an / c
        c = _TINY if abs(c) < _TINY else c
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < _EPS:
            break
    q = min(1.0, math.exp(log_prefactor) * h)
    return 1.0 - q, q


def _check_dof(dof: int) -> None:
    if dof < 1:
        raise ValueError(f"chi-square degrees of freedom must be >= 1, got {dof}")


def chi2_cdf(x: float, dof: int) -> float:
    """P(X <= x) for X ~ chi-square with ``dof`` degrees of freedom."""
    _check_dof(dof)
    return _regularised_gamma(0.5 * dof, 0.5 * x)[0]


def chi2_sf(x: float, dof: int) -> float:
    """P(X > x), accurate in the upper tail (where 1 - cdf would lose digits)."""
    _check_dof(dof)
    return _regularised_gamma(0.5 * dof, 0.5 * x)[1]


def chi2_quantile(p: float, dof: int) -> float:
    """The x with P(X <= x) = p, X ~ chi-square(dof), for 0 < p < 1.

    Bisection on the CDF for p <= 1/2 and on the survival function 1 - p
    otherwise, so gates such as p = 1 - 1e-12 keep their accuracy.
    """
    if not 0.0 < p < 1.0:
        raise ValueError(f"chi-square quantile needs 0 < p < 1, got {p}")
    _check_dof(dof)
    upper = p > 0.5
    tail = 1.0 - p

    def below(x: float) -> bool:
        """True while x is left of the quantile."""
        lower_p, upper_q = _regularised_gamma(0.5 * dof, 0.5 * x)
        return upper_q > tail if upper else lower_p < p

    lo, hi = 0.0, float(dof)
    while below(hi):
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if below(mid):
            lo = mid
        else:
            hi = mid
        if hi - lo <= 4.0 * _EPS * hi:
            break
    return 0.5 * (lo + hi)
