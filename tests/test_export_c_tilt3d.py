"""`tiltfusion export-c` of the 3-D tilt filter: the C translated from Tilt3D's source text
compiles cleanly with gcc (no libm but sqrtf and atan2f), matches the Python filter within
1e-4 deg over a 10-minute 200 Hz log with motion, rest, bias and accelerometer
disturbances, handles the edge cases the same way, the Arduino example builds and runs on
a stub of the Arduino API and an MPU-6050, and the command line writes both filters."""

import dataclasses
import math
import re
import subprocess

import numpy as np

from tiltfusion.geometry import GRAVITY_MPS2, quat_matrix, quat_mul
import pytest
from test_export_c import ARDUINO_STUB, FLOAT32_ONLY, GCC, GXX, STRICT

from tiltfusion import KalmanParams, Tilt3D, Tilt3DParams, get_profile
from tiltfusion.export.codegen import to_c
from tiltfusion.cli import main
from tiltfusion.errors import ParameterError
from tiltfusion.export.c import export_c
from tiltfusion.sim.imu import quat_exp, quat_up, tilt_error_deg
from tiltfusion.io.logs import write_csv

pytestmark = pytest.mark.skipif(GCC is None, reason="needs gcc")
PAPER = get_profile("paper")
FILES_3D = {"tf_tilt3d.h", "tf_tilt3d.c", "extras/tf_log_filter3d.c",
            "examples/tiltfusion_tilt3d/tiltfusion_tilt3d.ino", "tf_mpu6050.h"}
COMMON = {"tf_frame.h", "tf_frame.c", "tf_csv_io.h", "library.properties"}
COLUMNS = ("t,pitch,roll,up_x,up_y,up_z,qw,qx,qy,qz,bias_x,bias_y,bias_z,tilt_std,bias_std_x,bias_std_y,"
           "bias_std_z,at_rest")


def rel(files, root):
    return {p.replace(str(root) + "/", "") for p in files}


def imu_log(duration_s=600.0, rate_hz=200.0, seed=0, rate_dps=60.0):
    """A 6-axis log of a hand-held IMU with exact truth: smooth 3-D turning of up to
    rate_dps per axis, three rests (at the start, 200 s, 400 s), a horizontal sway of
    0.5 m/s^2 and bumps (velocity pulses of 0.3 m/s) while it moves, a gyro bias of about
    0.5 deg/s with a random walk, MEMS noise, +-10 % timer jitter and 50 rows without an
    accelerometer reading. Returns (columns, true up)."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * rate_hz) + 1
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.9, 1.1, n - 1) / rate_hz)])
    dt = np.diff(t, prepend=t[0])
    moving = np.ones(n)
    for a, b in ((0.0, 4.0), (200.0, 206.0), (400.0, 405.0)):  # rests, 1 s ramps
        moving = np.minimum(moving, np.clip(np.maximum(a - t, t - b), 0.0, 1.0))
    f = rng.uniform(0.05, 1.5, (3, 3))
    ph = rng.uniform(0, 2 * np.pi, (3, 3))
    tm = t - 0.5 * dt
    omega = moving[:, None] * rate_dps / 3 * np.sin(2 * np.pi * f[None] * tm[:, None, None] + ph[None]).sum(1)
    steps = quat_exp(np.radians(omega) * dt[:, None])
    q = np.empty((n, 4))
    w, x, y, z = quat_exp(np.radians([15.0, -25.0, 40.0]))  # a tilted start
    for k in range(n):
        if k:
            w, x, y, z = quat_mul((w, x, y, z), steps[k])
        s = 1.0 / math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w * s, x * s, y * s, z * s
        q[k] = w, x, y, z
    # the body's own acceleration (earth frame): derivatives of bounded velocities
    lin = np.zeros((n, 3))
    fs, phs = rng.uniform(0.2, 2.0, (3, 2)), rng.uniform(0, 2 * np.pi, (3, 2))
    sway = (2 * np.pi * fs[None] * np.cos(2 * np.pi * fs[None] * t[:, None, None] + phs[None])).sum(1)
    lin[:, :2] = 0.5 * sway / np.abs(sway).max() * moving[:, None]
    for t0 in rng.uniform(0, duration_s, int(0.3 * duration_s)):
        d = rng.standard_normal(3)
        u = (t - t0) / 0.05
        near = np.abs(u) < 6
        lin[near] += (0.3 * -2 * u[near] / 0.05 * np.exp(-u[near] ** 2) * moving[near])[:, None] * d / np.linalg.norm(d)
    acc = np.einsum("nji,nj->ni", quat_matrix(q), lin + [0.0, 0.0, GRAVITY_MPS2])
    per_sample = np.sqrt(rate_hz)
    bias = np.array([0.5, -0.3, 0.2]) + np.cumsum(rng.standard_normal((n, 3)) * 0.002 / per_sample, axis=0)
    gyro = omega + bias + rng.standard_normal((n, 3)) * 0.007 * per_sample
    acc += rng.standard_normal((n, 3)) * 0.004 * per_sample
    acc[30000:30050] = np.nan  # a dropout: gyro-only steps
    cols = {"t": t, "gx": gyro[:, 0], "gy": gyro[:, 1], "gz": gyro[:, 2], "ax": acc[:, 0], "ay": acc[:, 1],
            "az": acc[:, 2]}
    return cols, quat_up(q)


def build(out, *sources, exe, flags=STRICT):
    subprocess.run([GCC, *flags, f"-I{out}", *map(str, sources), "-lm", "-o", str(exe)], check=True,
                   capture_output=True, text=True)
    return exe


def run_c(tmp_path, log_csv, params=None):
    """The exported check program's output for a log (n, 18)."""
    export_c(tmp_path, KalmanParams(), PAPER, filters=("tilt3d",), tilt3d_params=params)
    exe = build(tmp_path, tmp_path / "extras/tf_log_filter3d.c", tmp_path / "tf_tilt3d.c", exe=tmp_path / "run3d")
    out = subprocess.run([str(exe), str(log_csv)], capture_output=True, text=True, check=True).stdout
    lines = out.splitlines()
    assert lines[0] == COLUMNS
    return np.loadtxt(lines[1:], delimiter=",", ndmin=2)


def read_back(log_csv):
    x = np.loadtxt(log_csv, delimiter=",", skiprows=1)
    return x[:, 0], x[:, 1:4], x[:, 4:7]


def differences(c, est):
    """Max differences of the C output from the Python estimates: tilt (the angle between
    the up vectors), pitch, roll (where |pitch| < 80 deg: roll is ill-defined at +-90),
    bias, and the relative ones of the standard deviations."""
    ok = np.isfinite(est.up[:, 0])
    pr = est.pitch_roll
    away = ok & (np.abs(pr[:, 0]) < 80)
    droll = np.abs((c[:, 2] - pr[:, 1] + 180.0) % 360.0 - 180.0)
    return {"tilt": tilt_error_deg(c[ok, 3:6], est.up[ok]).max(), "pitch": np.abs(c[ok, 1] - pr[ok, 0]).max(),
            "roll": droll[away].max(), "bias": np.abs(c[ok, 10:13] - est.bias[ok]).max(),
            "tilt_std": np.abs(c[ok, 13] / est.tilt_std[ok] - 1).max(),
            "bias_std": np.abs(c[ok, 14:17] / est.bias_std[ok] - 1).max(),
            "quat": np.abs(c[ok, 6:10] - est.quat[ok]).max(), "rest": np.mean(c[ok, 17] != est.at_rest[ok])}


@pytest.fixture(scope="module")
def ten_minutes(tmp_path_factory):
    d = tmp_path_factory.mktemp("c3d")
    cols, up = imu_log()
    write_csv(d / "imu.csv", cols)
    return d / "imu.csv", up


def test_tilt3d_sources_are_strict_c99_float32_and_need_only_sqrtf_atan2f(tmp_path):
    files = export_c(tmp_path, KalmanParams(), PAPER, filters=("tilt3d",))
    assert rel(files, tmp_path) == FILES_3D | COMMON
    obj = tmp_path / "tf_tilt3d.o"
    subprocess.run([GCC, *STRICT, *FLOAT32_ONLY, "-c", str(tmp_path / "tf_tilt3d.c"), "-o", str(obj)], check=True,
                   capture_output=True, text=True)
    undefined = set(subprocess.run(["nm", "-u", str(obj)], capture_output=True, text=True).stdout.split()) - {"U"}
    assert undefined <= {"sqrtf", "atan2f"}, undefined  # no malloc, no stdio, no sin/cos/exp from libm
    code = re.sub(r"/\*.*?\*/", "", (tmp_path / "tf_tilt3d.c").read_text() + (tmp_path / "tf_tilt3d.h").read_text(),
                  flags=re.S)
    assert "double" not in code and "malloc" not in code
    header = (tmp_path / "tf_tilt3d.h").read_text()
    for name, value in Tilt3DParams().to_dict().items():  # the defaults, by Tilt3DParams' names
        c = "1" if value is True else "INFINITY" if value == math.inf else repr(float(value)) + "f"
        assert re.search(rf"^#define TF_TILT3D_{name.upper()} +{re.escape(c)}$", header, re.MULTILINE), name


def test_tilt3d_c_matches_python_over_ten_minutes(tmp_path, ten_minutes):
    log_csv, true_up = ten_minutes
    c = run_c(tmp_path, log_csv)
    t, gyro, acc = read_back(log_csv)
    est = Tilt3D().run(t, gyro, acc)
    assert len(c) == len(est) == 120001
    d = differences(c, est)
    print({k: f"{v:.3g}" for k, v in d.items()})
    # the requirement; measured: tilt 7e-6, pitch 1.1e-5, roll 1.9e-5 deg (float32's own
    # resolution of an angle near 180 deg is 1.5e-5 deg)
    assert d["tilt"] < 1e-4 and d["pitch"] < 1e-4 and d["roll"] < 1e-4, d
    assert d["bias"] < 1e-4 and d["tilt_std"] < 1e-3 and d["bias_std"] < 1e-3 and d["quat"] < 1e-5, d
    assert d["rest"] < 1e-3 and est.at_rest.sum() > 1500, d  # the rests are found (10 s), by both
    # and it is a filter worth matching: against the truth
    assert np.sqrt(np.mean(tilt_error_deg(c[:, 3:6], true_up) ** 2)) < 0.5


def test_tilt3d_c_matches_without_velocity_model_rest_or_adaptation(tmp_path, ten_minutes):
    """The classic direction-only filter: INFINITY in the header turns the parts off."""
    log_csv, _ = ten_minutes
    params = Tilt3DParams.fixed_r(vel_noise_mps_per_sqrt_hz=math.inf, rest=False, acc_tilt_noise_deg_per_sqrt_hz=0.2)
    c = run_c(tmp_path, log_csv, params)
    t, gyro, acc = read_back(log_csv)
    d = differences(c, Tilt3D(params).run(t, gyro, acc))
    assert d["tilt"] < 1e-4 and d["pitch"] < 1e-4 and d["roll"] < 1e-4 and d["rest"] == 0, d
    header = (tmp_path / "tf_tilt3d.h").read_text()
    assert re.search(r"^#define TF_TILT3D_VEL_NOISE_MPS_PER_SQRT_HZ +INFINITY$", header, re.MULTILINE)
    assert re.search(r"^#define TF_TILT3D_REST +0$", header, re.MULTILINE)


def test_tilt3d_c_edge_cases_as_python(tmp_path):
    """No accelerometer at first, a start upside down, turns of 0.35 rad in one sample
    (the sin/cos branch), a 3 s gap (the exp branch), an all-zero reading."""
    rng = np.random.default_rng(3)
    n = 3000
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.015, 0.025, n - 1))])
    t[2000:] += 3.0
    q = np.array([0.0, 1.0, 0.0, 0.0])  # upside down
    omega = np.zeros((n, 3))
    omega[500:600] = [1000.0, -400.0, 300.0]
    omega[1200:1300] = rng.uniform(-200, 200, (100, 3))
    ups = []
    dt = np.diff(t, prepend=t[0])
    for k in range(n):
        e = quat_exp(np.radians(omega[k]) * dt[k])
        w, x, y, z = q
        q = np.array([w * e[0] - x * e[1] - y * e[2] - z * e[3], w * e[1] + x * e[0] + y * e[3] - z * e[2],
                      w * e[2] - x * e[3] + y * e[0] + z * e[1], w * e[3] + x * e[2] - y * e[1] + z * e[0]])
        ups.append(quat_up(q))
    acc = GRAVITY_MPS2 * np.array(ups) + 0.05 * rng.standard_normal((n, 3))
    acc[:20] = np.nan
    acc[700] = 0.0
    gyro = omega + 0.3 + 0.1 * rng.standard_normal((n, 3))
    write_csv(tmp_path / "edge.csv", {"t": t, "gx": gyro[:, 0], "gy": gyro[:, 1], "gz": gyro[:, 2],
                                      "ax": acc[:, 0], "ay": acc[:, 1], "az": acc[:, 2]})
    c = run_c(tmp_path, tmp_path / "edge.csv")
    est = Tilt3D().run(*read_back(tmp_path / "edge.csv"))
    assert np.isnan(c[:20, 1:6]).all() and np.isnan(est.up[:20]).all()
    d = differences(c, est)
    assert d["tilt"] < 1e-4 and d["pitch"] < 1e-4 and d["bias"] < 1e-4, d


def test_tilt3d_c_constants_and_bad_steps(tmp_path):
    """Tilt3DParams.constants() in C, for parameters passed at run time; dt <= 0 refused."""
    export_c(tmp_path, KalmanParams(), PAPER, filters=("tilt3d",))
    p = Tilt3DParams(gyro_noise_dps_per_sqrt_hz=0.02, vel_noise_mps_per_sqrt_hz=math.inf, rest=False, vel_gate=30.0,
                     rest_gyro_dps=3.0, tilt0_std_deg=5.0)
    init = ", ".join("INFINITY" if v == math.inf else str(int(v)) if isinstance(v, bool) else repr(float(v)) + "f"
                     for v in p.to_dict().values())
    from tiltfusion.estimators.tilt3d import _CONSTS

    (tmp_path / "k.c").write_text(f"""
#include <stdio.h>
#include "tf_tilt3d.h"
int main(void) {{
    tf_tilt3d_params p = {{ {init} }};
    tf_tilt3d f;
    tf_tilt3d_init(&f, &p);
    printf("%d\\n", tf_tilt3d_update(&f, 1.0f, 2.0f, 3.0f, 0.0f, 0.0f, 9.8f, 0.0f));
    printf("%d\\n", tf_tilt3d_update(&f, 1.0f, 2.0f, 3.0f, 0.0f, 0.0f, 9.8f, 0.0f));
    printf("%d\\n", tf_tilt3d_update(&f, 1.0f, 2.0f, 3.0f, 0.0f, 0.0f, 9.8f, -0.01f));
""" + "".join(f'    printf("%.9g\\n", (double)f.k.{n});\n' for n in _CONSTS) + "    return 0;\n}\n")
    exe = build(tmp_path, tmp_path / "k.c", tmp_path / "tf_tilt3d.c", exe=tmp_path / "k")
    lines = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()
    assert lines[:3] == ["0", "-1", "-1"]  # the first sample needs no dt; later ones do
    np.testing.assert_allclose([float(v) for v in lines[3:]], [float(v) for v in p.constants()], rtol=1e-6)


def test_model_aided_c_refuses_bad_steps_too(tmp_path):
    """The generated update's dt check (CCode.update_body) in the model-aided filter: the first
    sample needs no dt, a later one with dt <= 0 returns -1 and leaves the state alone."""
    export_c(tmp_path, KalmanParams(), PAPER, filters=("model-aided",))
    (tmp_path / "m.c").write_text("""
#include <stdio.h>
#include "tf_model_aided.h"
int main(void) {
    tf_model_aided f;
    float before;
    tf_model_aided_init(&f);
    printf("%d\\n", tf_model_aided_update(&f, 1.0f, 0.5f, 9.8f, 0.0f, 0.0f));
    before = f.angle_var;
    printf("%d\\n", tf_model_aided_update(&f, 1.0f, 0.5f, 9.8f, 0.0f, 0.0f));
    printf("%d\\n", tf_model_aided_update(&f, 1.0f, 0.5f, 9.8f, 0.0f, -0.01f));
    printf("%d\\n", f.angle_var == before);
    printf("%d\\n", tf_model_aided_update(&f, 1.0f, 0.5f, 9.8f, 0.0f, 0.01f));
    return 0;
}
""")
    exe = build(tmp_path, tmp_path / "m.c", tmp_path / "tf_model_aided.c", exe=tmp_path / "m")
    assert subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split() == ["0", "-1", "-1", "1",
                                                                                                     "0"]


WIRE_STUB = r"""
#include <stdint.h>
/* an MPU-6050 lying still, tilted: ax = -0.25 g, ay = 0.1 g, az = 0.96 g (+-4 g: 8192 per g),
   the gyro reads a bias of 0.5 deg/s on x (+-500 deg/s: 65.5 per deg/s) */
static const int16_t MPU_RAW[7] = { -2048, 819, 7864, 0, 33, 0, 0 };
struct WireStub {
    int reg = 0, pos = 0;
    void begin() {}
    void setClock(unsigned long) {}
    void beginTransmission(uint8_t) {}
    void write(uint8_t v) { reg = v; pos = 0; }
    uint8_t endTransmission(bool = true) { return 0; }
    uint8_t requestFrom(uint8_t, uint8_t n) { return n; }
    int read() {
        int i = pos++;
        int16_t v = MPU_RAW[i / 2];
        return i % 2 ? (v & 0xFF) : ((v >> 8) & 0xFF);
    }
} Wire;
"""


@pytest.mark.skipif(GXX is None, reason="needs g++ for the Arduino example")
def test_tilt3d_arduino_example_builds_and_runs_on_an_mpu6050_stub(tmp_path):
    export_c(tmp_path, KalmanParams(), PAPER, filters=("tilt3d",))
    (tmp_path / "Arduino.h").write_text(ARDUINO_STUB)
    (tmp_path / "Wire.h").write_text(WIRE_STUB)
    (tmp_path / "main.cpp").write_text('#include "Arduino.h"\n'
                                       '#include "examples/tiltfusion_tilt3d/tiltfusion_tilt3d.ino"\n'
                                       "int main() { setup(); for (int i = 0; i < 20000; i++) loop(); return 0; }\n")
    subprocess.run([GCC, *STRICT, "-c", str(tmp_path / "tf_tilt3d.c"), "-o", str(tmp_path / "tf_tilt3d.o")], check=True)
    # (the stub's analogRead is not used by this sketch)
    subprocess.run([GXX, "-std=c++11", "-Wall", "-Wextra", "-Werror", "-Wno-unused-function", f"-I{tmp_path}",
                    str(tmp_path / "main.cpp"), str(tmp_path / "tf_tilt3d.o"), "-o", str(tmp_path / "sketch")],
                   check=True, capture_output=True, text=True)
    lines = subprocess.run([str(tmp_path / "sketch")], capture_output=True, text=True, check=True).stdout.splitlines()
    assert lines[0] == "t,gx,gy,gz,ax,ay,az,pitch,roll"
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    assert len(rows) == 2000  # 20000 loops of 1 ms, a sample every 10 ms
    steps = np.diff(rows[:, 0])
    assert np.allclose(steps[steps > 0], 0.01, atol=1e-6)  # the one negative step is micros() wrapping
    a = np.array([-2048, 819, 7864]) * 9.80665 / 8192
    assert np.allclose(rows[-1, 4:7], a, atol=1e-3) and rows[-1, 1] == pytest.approx(33 / 65.5, abs=1e-3)
    pitch = math.degrees(math.atan2(-a[0], math.hypot(a[1], a[2])))
    roll = math.degrees(math.atan2(a[1], a[2]))
    assert rows[-1, 7] == pytest.approx(pitch, abs=0.01) and rows[-1, 8] == pytest.approx(roll, abs=0.01)


def test_cli_export_writes_both_filters_or_the_one_asked_for(tmp_path):
    assert main(["export-c", "--out", str(tmp_path / "all")]) == 0
    every = {str(p.relative_to(tmp_path / "all")) for p in (tmp_path / "all").rglob("*") if p.is_file()}
    assert FILES_3D <= every and {"tf_tilt.h", "tf_tilt.c"} <= every
    assert main(["export-c", "--filter", "tilt3d", "--out", str(tmp_path / "3d")]) == 0
    only = {str(p.relative_to(tmp_path / "3d")) for p in (tmp_path / "3d").rglob("*") if p.is_file()}
    assert only == FILES_3D | COMMON
    assert main(["export-c", "--filter", "tilt", "--out", str(tmp_path / "1d")]) == 0
    assert not (tmp_path / "1d" / "tf_tilt3d.h").exists() and (tmp_path / "1d" / "tf_tilt.h").exists()
    assert "the Tilt3DParams defaults" in (tmp_path / "3d" / "tf_tilt3d.h").read_text()


def test_both_mpu6050_sketches_read_through_one_header(tmp_path):
    """tf_mpu6050.h is the one MPU-6050 read: written once for the two sketches that use it,
    not at all without them; neither sketch talks to the sensor itself."""
    from tiltfusion.export.c import planned_files

    files = rel(export_c(tmp_path, KalmanParams(), PAPER, filters=("tilt", "tilt3d")), tmp_path)
    assert planned_files(("tilt", "tilt3d")).count("tf_mpu6050.h") == 1 and "tf_mpu6050.h" in files
    for sketch in ("tiltfusion_tilt3d", "tiltfusion_tilt_mpu6050"):
        text = (tmp_path / "examples" / sketch / f"{sketch}.ino").read_text()
        assert '#include "tf_mpu6050.h"' in text and "Wire." not in text and "65.5" not in text, sketch
    assert "tf_mpu6050.h" not in planned_files(("matched", "model-aided"))


def test_headers_document_the_parameters_from_their_docstrings_and_gravity_from_geometry(tmp_path, monkeypatch):
    """The headers' description of each macro is the parameter class's own docstring
    (Tilt3DParams, ModelAidedParams: a changed docstring changes the header, no second copy
    to drift), and the sketches' g is geometry's GRAVITY_MPS2 (a changed constant changes the C)."""
    import tiltfusion.export.c as export_module

    doc = Tilt3DParams.__doc__.replace("nominal magnitude of gravity.", "a marker */ the header must carry.")
    monkeypatch.setattr(Tilt3DParams, "__doc__", doc)
    monkeypatch.setattr(export_module, "GRAVITY_MPS2", 9.8125)
    export_c(tmp_path, KalmanParams(), PAPER, filters=("tilt", "tilt3d"))
    header = (tmp_path / "tf_tilt3d.h").read_text()
    comment = header[header.index("/* The tuned values"):header.index("#define TF_TILT3D_GYRO_NOISE")]
    assert "gravity_mps2:                 a marker * / the header must carry." in comment
    assert comment.count("*/") == 1  # the docstring cannot close the comment early
    for name in (f.name for f in dataclasses.fields(Tilt3DParams)):
        assert name in comment, name
    mpu = (tmp_path / "tf_mpu6050.h").read_text()
    assert "#define TF_GRAVITY_MPS2 9.8125f" in mpu and "9.80665" not in mpu
    sketch = (tmp_path / "examples" / "tiltfusion_tilt_mpu6050" / "tiltfusion_tilt_mpu6050.ino").read_text()
    assert "TF_GRAVITY_MPS2 * TF_GRAVITY_MPS2" in sketch and "9.8" not in sketch
    from tiltfusion.estimators.model_aided import ModelAidedParams

    monkeypatch.setattr(ModelAidedParams, "__doc__", ModelAidedParams.__doc__.replace("gravity_mps2:         g.",
                                                                                      "gravity_mps2:         marker."))
    export_c(tmp_path / "ma", KalmanParams(), PAPER, filters=("model-aided",))
    header = (tmp_path / "ma" / "tf_model_aided.h").read_text()
    assert " * gravity_mps2:         marker." in header and "#define TF_MA_HEIGHT_M       0.12f\n" in header


def test_translator_refuses_what_it_cannot_translate_and_types_truth_values():
    kw = {"names": {}, "functions": {"sqrt": "sqrtf"}}
    code = to_c("ok = a > 0.0 and not b < 1.0\nx = sqrt(a) if ok else -a\n", keep={"x"}, **kw)
    assert code.ints == ["ok"] and code.floats == ["x"]
    assert "x = ok ? sqrtf(a) : (-a);" in code.body and "ok = (a > 0.0f) && (!(b < 1.0f));" in code.body
    assert to_c("dead = a * 2.0\nx = a\n", keep={"x"}, **kw).floats == ["x"]  # never read: dropped
    for bad in ("x = a ** 2", "for i in r:\n    x = i", "x = foo(a)", "x = 0 < a < 1", "a, b = b, a",
                "x = a\nx = a > 0"):
        with pytest.raises(ParameterError, match="cannot translate|assigned both"):
            to_c(bad, keep={"x", "a", "b"}, **kw)


def test_translator_two_float_arithmetic():
    """Two-float targets: products of two-floats and the outermost float sum are exact
    operations; a two-float times a variable is a float increment; by 2 it is scaled."""
    kw = {"names": {}, "functions": {}, "wide": {"q", "c"}, "wide_type": "f2", "wide_prefix": "w_"}
    body = to_c("c = 1.0 - u * 0.5\nq = q * c - e * q\ny = 2.0 * q + e\n", keep={"q", "y"}, external={"q"}, **kw)
    assert body.wides == ["c"] and body.floats == ["y"]
    lines = body.body.split("\n")
    assert lines[0].strip() == "c = w_diff(1.0f, u * 0.5f);"
    assert lines[1].strip() == "q = w_addf(w_mul(q, c), -(e * q.hi));"
    assert lines[2].strip() == "y = (2.0f * q.hi) + e;"
