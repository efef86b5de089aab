"""Every fast single-axis path (numba batch, streaming closure, the exported C compiled in double)
equals the plain dense-matrix reference (tiltfusion.reference) per step, on a noisy log where the
update acts, the gate fires and readings are missing."""

import math
import shutil
import subprocess

import numpy as np
import pytest

from tiltfusion import AdaptiveTiltKalman, Estimates, KalmanParams, TiltKalman, get_profile
from tiltfusion.export.c import export_c
from tiltfusion.reference import ReferenceAdaptiveTiltKalman, ReferenceTiltKalman, noisy_log as _noisy_log, compare

FIELDS = ("angle", "rate", "drift", "angle_var", "drift_var", "innovation_var")
CASES = [dict(gyro_timing=timing, drift_T_s=T) for timing in ("current", "previous") for T in (math.inf, 12.0)]


def _params(**kw):
    return KalmanParams(q_angle=0.01, q_drift=0.003, r=0.16, drift_c1_dps=1.0, drift_c2_dps=2.0, **kw)


def _assert_equal(fast, ref, tol=1e-9):
    for name in FIELDS:
        a, b = getattr(fast, name), getattr(ref, name)
        assert np.all(np.isfinite(a)), name
        np.testing.assert_allclose(a, b, rtol=0, atol=tol * max(1.0, np.max(np.abs(b))), err_msg=name)
    np.testing.assert_array_equal(np.isnan(fast.innovation), np.isnan(ref.innovation))


def _streamed(kf, t, gyro, incl, extra=None) -> Estimates:
    """``update`` on every row, as Estimates."""
    dts = np.diff(t, prepend=t[0])
    more = [()] * len(t) if extra is None else [(x,) for x in extra.tolist()]
    rows = [kf.update(g, i, dt, *x) for g, i, dt, x in zip(gyro.tolist(), incl.tolist(), dts.tolist(), more)]
    return Estimates(t, *np.array(rows).T)


@pytest.mark.parametrize("path", ["batch", "stream"])
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c['gyro_timing']}-T{c['drift_T_s']}")
def test_tiltkalman_batch_and_stream_equal_the_reference(case, path):
    t, gyro, incl, _ = _noisy_log(seed=3)
    kp = _params(**case)
    ref = ReferenceTiltKalman(kp).run(t, gyro, incl)
    fast = TiltKalman(kp).run(t, gyro, incl) if path == "batch" else _streamed(TiltKalman(kp), t, gyro, incl)
    _assert_equal(fast, ref)


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c['gyro_timing']}-T{c['drift_T_s']}")
@pytest.mark.parametrize("path", ["batch", "stream"])
def test_adaptive_batch_and_stream_equal_the_reference_with_the_gate_acting(case, path):
    t, gyro, incl, extra = _noisy_log(seed=4)
    kp = _params(**case)
    ref = ReferenceAdaptiveTiltKalman(kp).run(t, gyro, incl, extra)
    fast = AdaptiveTiltKalman(kp).run(t, gyro, incl, extra_var=extra) if path == "batch" else \
        _streamed(AdaptiveTiltKalman(kp), t, gyro, incl, extra)
    _assert_equal(fast, ref)
    # the case exercises the gate and the extra variance: without them the result differs
    plain = ReferenceTiltKalman(kp).run(t, gyro, incl)
    assert np.max(np.abs(plain.angle - ref.angle)) > 0.05


def test_the_check_is_sensitive():
    """A fast filter that differs from the reference by a 1 % change of one parameter fails
    the 1e-9 comparison by orders of magnitude (so the equalities above can fail)."""
    t, gyro, incl, _ = _noisy_log(seed=3)
    ref = ReferenceTiltKalman(_params()).run(t, gyro, incl)
    off = TiltKalman(_params().replace(q_drift=0.00303)).run(t, gyro, incl)
    assert np.max(np.abs(off.angle - ref.angle)) > 1e-6


def test_compare_reports_every_path_below_1e9():
    diffs = {k: v for k, v in compare(seed=1).items() if not k.startswith("Tilt3D")}  # test_reference_tilt3d
    single_axis = [k for k in diffs if "TiltKalman." in k]  # run and update, both filters, 4 variants
    assert len(single_axis) == 16 and max(diffs.values()) < 1e-9
    families = ("TiltKalman", "AdaptiveTiltKalman", "MatchedFilter", "ModelAidedTilt")
    assert all(any(k.startswith(f + ".") for k in diffs) for f in families), list(diffs)


# --- the exported C (export-c's tf_tilt.c, the step translated from kalman_step), compiled in double

GCC = shutil.which("gcc")
_DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "tf_tilt.h"
/* argv: q_angle q_drift r inv_T target gyro_previous chi2_gate; stdin: t gyro incl; stdout: the state per row */
int main(int argc, char **argv)
{
    tf_tilt_params p;
    tf_tilt f;
    double t, g, z, t_prev = 0.0;
    int first = 1;
    char line[512];
    if (argc != 8)
        return 2;
    p.q_angle = strtod(argv[1], 0); p.q_drift = strtod(argv[2], 0); p.r = strtod(argv[3], 0);
    p.drift_inv_T = strtod(argv[4], 0); p.drift_target = strtod(argv[5], 0); p.gyro_previous = atoi(argv[6]);
    p.angle0 = 0.0; p.drift0 = 0.0; p.p0_angle = 100.0; p.p0_drift = 25.0; p.chi2_gate = strtod(argv[7], 0);
    tf_tilt_init(&f, &p);
    while (fgets(line, sizeof line, stdin)) {
        char *end;
        t = strtod(line, &end); g = strtod(end, &end); z = strtod(end, &end);
        tf_tilt_update(&f, g, z, first ? 0.0 : t - t_prev);
        first = 0;
        t_prev = t;
        printf("%.17g %.17g %.17g %.17g %.17g %.17g %.17g\n", f.angle, f.rate, f.drift, f.p00, f.p11,
               f.innovation, f.innovation_var);
    }
    return 0;
}
"""
C_FIELDS = ("angle", "rate", "drift", "angle_var", "drift_var", "innovation", "innovation_var")


def run_exported_c(tmp_path, kp, t, gyro, incl, compensated=True, chi2_gate=0.0):
    """export-c's single-axis filter built with TF_TILT_REAL=double and run on the log: Estimates
    (``chi2_gate`` > 0: with AdaptiveTiltKalman's gate)."""
    export_c(tmp_path, kp, get_profile("paper"))
    (tmp_path / "driver.c").write_text(_DRIVER)
    exe = tmp_path / ("run_c" if compensated else "run_plain")
    subprocess.run([GCC, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-ffp-contract=off",
                    "-DTF_TILT_REAL=double", "-DTF_TILT_SQRT=sqrt", f"-DTF_TILT_COMPENSATED={int(compensated)}",
                    f"-I{tmp_path}", str(tmp_path / "driver.c"), str(tmp_path / "tf_tilt.c"), "-lm", "-o", str(exe)],
                   check=True, capture_output=True, text=True)
    inv_T = 0.0 if math.isinf(kp.drift_T_s) else 1.0 / kp.drift_T_s
    args = [repr(float(v)) for v in (kp.q_angle, kp.q_drift, kp.r, inv_T, kp.drift_c1_dps + kp.drift_c2_dps)]
    text = "".join(f"{a!r} {b!r} {c!r}\n" for a, b, c in zip(t.tolist(), gyro.tolist(), incl.tolist()))
    out = subprocess.run([str(exe), *args, "1" if kp.gyro_timing == "previous" else "0", repr(chi2_gate)], input=text,
                         capture_output=True, text=True, check=True).stdout
    cols = np.loadtxt(out.splitlines()).T
    return Estimates(t, *cols)


@pytest.mark.skipif(GCC is None, reason="needs gcc")
@pytest.mark.parametrize("gate", [0.0, 10.83], ids=["plain", "gated"])
@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c['gyro_timing']}-T{c['drift_T_s']}")
def test_exported_c_in_double_equals_the_reference(tmp_path, case, gate):
    """The exported C in double: the reference filter's numbers, and with the chi-square gate
    the adaptive reference's."""
    t, gyro, incl, _ = _noisy_log(seed=6 if gate else 5)
    kp = _params(**case)
    ref = (ReferenceAdaptiveTiltKalman(kp) if gate else ReferenceTiltKalman(kp)).run(t, gyro, incl)
    _assert_equal(run_exported_c(tmp_path, kp, t, gyro, incl, chi2_gate=gate), ref)
    if gate:
        assert np.max(np.abs(ReferenceTiltKalman(kp).run(t, gyro, incl).angle - ref.angle)) > 0.05  # the gate acts
        return
    # with plain sums it is the Python step's operations one for one: the batch's bits
    plain = run_exported_c(tmp_path, kp, t, gyro, incl, compensated=False)
    fast = TiltKalman(kp).run(t, gyro, incl)
    for name in C_FIELDS:
        np.testing.assert_array_equal(getattr(plain, name), getattr(fast, name), err_msg=name)
