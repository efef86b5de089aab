"""The BROAD loader and benchmark (tiltfusion.experiments.broad): always on synthetic trials written in
BROAD's layout, and on the real sample trials in ../shared/data/broad when they are there
(or where $TILTFUSION_BROAD_DIR points). BROAD: Laidig et al., Data 6(7):72, 2021, CC BY 4.0."""

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

from test_cli import run  # noqa: E402
from tiltfusion.experiments.broad import ATTRIBUTION, find_trials, format_table, inclination_error_deg, load_trial, run_benchmark
from tiltfusion.errors import InputError  # noqa: E402
from tiltfusion.sim.imu import ImuMotion, quat_exp, quat_mul, simulate_imu  # noqa: E402

BROAD_DIR = Path(os.environ.get("TILTFUSION_BROAD_DIR", Path(__file__).resolve().parents[2] / "shared/data/broad"))
REAL = sorted(BROAD_DIR.glob("*.hdf5")) if BROAD_DIR.is_dir() else []
needs_real = pytest.mark.skipif(not REAL, reason=f"no BROAD sample trials in {BROAD_DIR}")



def write_trial(path, seed=0, movement=True, n_s=20.0, rate_dps=60.0, latency_s=0.0):
    """A synthetic trial in BROAD's layout (rad/s, m/s^2, opt_quat with gaps, movement);
    ``latency_s``: the IMU's readings lag the reference by this."""
    log = simulate_imu(n_s, 286.0, ImuMotion(rate_dps=rate_dps, sway_mps2=0.5, gyro_bias_dps=(0.3, -0.2, 0.1),
                                             gyro_noise_dps_per_sqrt_hz=0.01, acc_noise_mps2_per_sqrt_hz=0.002,
                                             latency_s=latency_s),
                       seed=seed)
    quat = log.quat.copy()
    quat[100:120] = np.nan
    with h5py.File(path, "w") as h:
        h["imu_gyr"] = np.radians(log.gyro)
        h["imu_acc"] = log.acc
        h["imu_mag"] = np.zeros_like(log.acc)
        h["opt_quat"] = quat
        h["opt_pos"] = np.zeros_like(log.acc)
        if movement:
            h["movement"] = log.t > 2.0
        h.attrs["sampling_rate"] = 286.0
    return log


def test_inclination_error_ignores_heading_and_measures_tilt():
    rng = np.random.default_rng(0)
    q = rng.standard_normal((50, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    heading = quat_exp(np.array([0, 0, 1.0]) * rng.uniform(-3, 3, (50, 1)))
    np.testing.assert_allclose(inclination_error_deg(quat_mul(heading, q), q), 0, atol=1e-5)
    tilt = quat_exp(np.array([1.0, 0, 0]) * math.radians(7.0) * np.ones((50, 1)))
    np.testing.assert_allclose(inclination_error_deg(quat_mul(tilt, q), q), 7.0, atol=1e-9)


def test_synthetic_trials_loaded_and_benchmarked(tmp_path):
    write_trial(tmp_path / "01_synthetic_a.hdf5", seed=1)
    write_trial(tmp_path / "02_synthetic_b.hdf5", seed=2)
    tr = load_trial(tmp_path / "01_synthetic_a.hdf5")
    assert tr.rate_hz == 286.0 and tr.gyro.shape == (len(tr), 3)
    assert not tr.scored[100:120].any() and not tr.scored[:10].any()
    res = run_benchmark([tmp_path], ["tiltfusion", "tiltfusion-offline"], timing=False)
    assert res.trials == ["01_synthetic_a", "02_synthetic_b"]
    for lab in ("tiltfusion", "tiltfusion-offline"):
        assert 0 < res.mean(lab) < 0.3
    d = res.to_dict()
    assert d["data"] == ATTRIBUTION and "mean_rmse_deg" in d
    assert ATTRIBUTION in format_table(res)


def test_missing_movement_mask(tmp_path):
    write_trial(tmp_path / "x.hdf5", movement=False, n_s=3)
    with pytest.raises(InputError, match="`all_samples`"):
        load_trial(tmp_path / "x.hdf5")
    assert load_trial(tmp_path / "x.hdf5", all_samples=True).movement.all()
    res = run("bench", "broad", tmp_path / "x.hdf5", "--estimators", "tiltfusion", "--no-timing",
              "--json", tmp_path / "r.json")
    assert res.returncode == 2 and "Traceback" not in res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "movement" in lines[0] and "--all-samples" in lines[0], res.stderr
    assert not (tmp_path / "r.json").exists()
    res = run("bench", "broad", tmp_path / "x.hdf5", "--estimators", "tiltfusion", "--no-timing", "--all-samples")
    assert res.returncode == 0, res.stderr


def test_bad_files(tmp_path):
    (tmp_path / "junk.hdf5").write_text("not hdf5")
    with pytest.raises(InputError, match="HDF5"):
        load_trial(tmp_path / "junk.hdf5")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no BROAD trial"):
        find_trials([tmp_path / "empty"])
    res = run("bench", "broad", tmp_path / "nowhere")
    assert res.returncode == 2 and "no such file" in res.stderr


@needs_real
def test_real_trials_targets():
    """One set of defaults on the four sample trials: the online filter beats VQF's online
    6D mean, the smoother beats offlineVQF's (when vqf is installed; else the numbers
    measured with it, 0.576 and 0.524)."""
    res = run_benchmark(REAL, ["tiltfusion", "tiltfusion-offline", "vqf", "offlineVQF"], timing=False)
    online, offline = res.mean("tiltfusion"), res.mean("tiltfusion-offline")
    vqf_on = res.mean("vqf") if res.mean("vqf") is not None else 0.576
    vqf_off = res.mean("offlineVQF") if res.mean("offlineVQF") is not None else 0.524
    assert online < vqf_on, format_table(res)
    assert offline < vqf_off, format_table(res)
    for name, v in res.rmse["tiltfusion"].items():
        assert v < 1.2, (name, v)
        if res.mean("vqf") is not None:  # no trial worse than VQF by more than 10 %
            assert v < 1.10 * res.rmse["vqf"][name], (name, v, res.rmse["vqf"][name])


def test_the_latency_is_fitted_leave_one_out(tmp_path):
    """Trials whose IMU lags the reference by 7 ms (2 samples): each trial's latency comes
    from the other trials' reference alone and is found within 0.5 ms; compensated, the
    error falls below half (online and offline); one trial alone has no other: 0."""
    for k in range(3):
        write_trial(tmp_path / f"0{k}_lagged.hdf5", seed=40 + k, rate_dps=150.0, latency_s=0.007)
    labels = ["tiltfusion", "tiltfusion-offline", "tiltfusion+latency", "tiltfusion-offline+latency"]
    res = run_benchmark([tmp_path], labels, timing=False)
    for lab, plain in (("tiltfusion+latency", "tiltfusion"), ("tiltfusion-offline+latency", "tiltfusion-offline")):
        for name in res.trials:
            assert abs(res.latency_s[lab][name] - 0.007) <= 0.5e-3, (lab, res.latency_s[lab])
            assert res.rmse[lab][name] < 0.5 * res.rmse[plain][name], format_table(res)
    assert "leave-one-out" in format_table(res)
    one = run_benchmark([tmp_path / "00_lagged.hdf5"], ["tiltfusion-offline+latency"], timing=False)
    assert one.latency_s["tiltfusion-offline+latency"] == {"00_lagged": 0.0}


@needs_real
def test_real_trials_offline_target_with_the_latency():
    """The issue's offline target (< 0.50 deg, offlineVQF 0.524 on these trials) with the
    IMU's latency fitted on the other trials (2.4 ms in every fold); the smoother alone is
    on offlineVQF's level (0.522)."""
    res = run_benchmark(REAL, ["tiltfusion-offline+latency"], timing=False)
    assert res.mean("tiltfusion-offline+latency") < 0.50, format_table(res)
    assert all(1.5e-3 < v < 3.5e-3 for v in res.latency_s["tiltfusion-offline+latency"].values()), res.latency_s


@needs_real
def test_real_trials_tuned_and_honest():
    """Tuned on each trial's own log (no truth): no worse than the defaults by more than 5 %
    on any trial; the online filter's tilt_std, with the truth's error accounted for as the
    benchmark does (the reference's 2.4 ms lag compensated, fitted leave-one-out, and less
    the still samples' error, the reference's own), not overconfident: NEES <= 1.4 (the
    tapping trial was 1.67 before the shock model)."""
    res = run_benchmark(REAL, ["tiltfusion", "tiltfusion-tuned", "tiltfusion+latency"], timing=False)
    for name in res.trials:
        assert res.rmse["tiltfusion-tuned"][name] < 1.05 * res.rmse["tiltfusion"][name], format_table(res)
        h = res.honesty[name]
        assert h["latency_s"] > 1e-3, (name, h)
        assert 0.3 < h["nees"] < 3.0 and h["nees_less_reference"] < 1.4, (name, h)
    assert "Honest sigma" in format_table(res)


@needs_real
def test_bench_cli_on_a_real_trial(tmp_path):
    one = [p for p in REAL if p.name.startswith("25_")] or REAL[:1]
    res = run("bench", "broad", one[0], "--estimators", "tiltfusion,vqf", "--json", tmp_path / "b.json",
              "--plot", tmp_path / "b.png")
    assert res.returncode == 0, res.stderr
    assert "| tiltfusion |" in res.stdout and "Laidig" in res.stdout
    d = json.loads((tmp_path / "b.json").read_text())
    assert "Laidig" in d["data"] and d["timing"]["tiltfusion_run_ns"] > 0
    assert (tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG"



def test_best_of_timing_takes_turns_and_keeps_the_best_round(monkeypatch):
    """_best_ns (both timings of the benchmark): each function runs once a round, in turns (a
    burst of load hits all), and the least of its rounds is kept, per unit of work."""
    from tiltfusion.experiments import broad

    ticks = iter(range(1000))  # a fake clock: each reading 1 s after the last
    monkeypatch.setattr(broad.time, "perf_counter", lambda: float(next(ticks)))
    calls, extra = [], iter([2, 0, 1])  # b's rounds take 3, 1 and 2 s

    def b():
        calls.append("b")
        for _ in range(next(extra)):
            next(ticks)

    res = broad._best_ns({"a": lambda: calls.append("a"), "b": b}, 3, 4)
    assert calls == ["a", "b"] * 3
    assert res == {"a": 1e9 / 4, "b": 1e9 / 4}
