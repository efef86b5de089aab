"""Shared seeded test data for the core tests (estimators, sensors, scenarios)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

# The fuzz suite (tests/test_fuzz_*.py): a short run by default, for CI; thousands of
# cases with `python -m pytest tests/test_fuzz_*.py --hypothesis-profile=long`.
_FUZZ = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
             print_blob=True)
settings.register_profile("ci", max_examples=25, derandomize=True, database=None, **_FUZZ)
settings.register_profile("long", max_examples=2000, **_FUZZ)
settings.register_profile("medium", max_examples=300, **_FUZZ)
settings.load_profile("ci")  # --hypothesis-profile=long replaces it


def make_log(n: int = 600, seed: int = 0, dt: float | None = 0.02, missing: float = 0.0,
             drift0: float = 3.0, drift_slope: float = 0.05, gyro_noise: float = 0.3,
             incl_noise: float = 0.3):
    """A seeded synthetic log: (t, gyro, incl, true_angle, true_rate).

    ``dt=None`` draws irregular steps uniformly in 0.005..0.05 s. ``missing`` is the
    fraction of inclinometer samples replaced by nan (never the first one).
    """
    rng = np.random.default_rng(seed)
    if dt is None:
        steps = rng.uniform(0.005, 0.05, n - 1)
    else:
        steps = np.full(n - 1, dt)
    t = 0.37 + np.concatenate([[0.0], np.cumsum(steps)])
    angle = 8.0 * np.sin(2 * np.pi * 0.4 * t) + 3.0 * np.sin(2 * np.pi * 1.3 * t + 0.5)
    rate = 8.0 * 2 * np.pi * 0.4 * np.cos(2 * np.pi * 0.4 * t) + 3.0 * 2 * np.pi * 1.3 * np.cos(2 * np.pi * 1.3 * t + 0.5)
    drift = drift0 + drift_slope * t
    gyro = rate + drift + gyro_noise * rng.standard_normal(n)
    incl = angle + incl_noise * rng.standard_normal(n)
    if missing > 0:
        gone = rng.random(n) < missing
        gone[0] = False
        incl[gone] = np.nan
    return t, gyro, incl, angle, rate


@pytest.fixture
def synth():
    """The :func:`make_log` factory."""
    return make_log


def assert_estimates_equal(a, b, rtol=1e-12, atol=1e-12, fields=None):
    """Every field of two :class:`tiltfusion.Estimates` (or Estimate lists turned into
    arrays) agrees, nan where the other is nan."""
    names = fields or ("t", "angle", "rate", "drift", "angle_var", "drift_var", "innovation", "innovation_var")
    for k in names:
        np.testing.assert_allclose(getattr(a, k), getattr(b, k), rtol=rtol, atol=atol, equal_nan=True,
                                   err_msg=f"field {k}")


@pytest.fixture
def estimates_equal():
    return assert_estimates_equal
