"""The streaming closures' state getter and setter (estimators.base.closure_state): a batch
``run`` hands its final state to the closure (set_state), so streaming on after it is the
batch over the whole log, to the bit, for every filter built on it."""

import numpy as np
import pytest

from tiltfusion import AdaptiveTiltKalman, TiltKalman
from tiltfusion.estimators.base import closure_state
from tiltfusion.estimators.matched import MatchedFilter, MatchedParams
from tiltfusion.estimators.model_aided import ModelAidedTilt

_T = np.arange(200) * 0.01
_RNG = np.random.default_rng(11)
_GYRO = 5 * np.cos(_T) + 0.3 + 0.1 * _RNG.standard_normal(200)
_INCL = 5 * np.sin(_T) + 0.2 * _RNG.standard_normal(200)
_DT = np.diff(_T)[119:]  # the steps the batch takes after sample 119


@pytest.mark.parametrize("make", [TiltKalman, AdaptiveTiltKalman, lambda: TiltKalman(gyro_timing="previous"),
                                  lambda: MatchedFilter(MatchedParams(q_angle=1e-3, q_drift=1e-5, incl_var=0.04, incl_lag_s=0.05))])
def test_streaming_on_after_a_batch_run_is_the_whole_batch(make):
    whole = make().run(_T, _GYRO, _INCL)
    f = make()
    f.run(_T[:120], _GYRO[:120], _INCL[:120])
    tail = [f.update(float(g), float(i), float(dt)).angle for g, i, dt in zip(_GYRO[120:], _INCL[120:], _DT)]
    assert np.array_equal(np.array(tail), whole.angle[120:])


def test_model_aided_streaming_on_after_a_batch_run():
    ax, az, enc = -9.8 * np.sin(np.radians(_INCL)), 9.8 * np.cos(np.radians(_INCL)), 0.5 * _T
    whole = ModelAidedTilt().run(_T, _GYRO, ax, az, enc)
    f = ModelAidedTilt()
    f.run(_T[:120], _GYRO[:120], ax[:120], az[:120], enc[:120])
    tail = [f.update(float(g), float(a), float(b), float(e), float(dt)).angle
            for g, a, b, e, dt in zip(_GYRO[120:], ax[120:], az[120:], enc[120:], _DT)]
    assert np.array_equal(np.array(tail), whole.angle[120:])


def test_a_state_of_the_wrong_length_is_refused_whole():
    a, b = 1.0, 2.0

    def update():
        nonlocal a, b

    _, get_state, set_state = closure_state(update, "a", "b")
    with pytest.raises(ValueError, match="2 entries"):
        set_state((3.0, 4.0, 5.0))
    assert get_state() == (1.0, 2.0)
    set_state([3.0, 4.0])
    assert get_state() == (3.0, 4.0)
