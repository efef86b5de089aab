"""Many logs at once (filter --out-dir, --jobs, tiltfusion.batch on Dask) and the batch
run's outputs derived on demand."""

import numpy as np
import pytest

from tiltfusion import AdaptiveTiltKalman, Estimates, TiltKalman, simulate
from tiltfusion.batch import FilterJob, filter_log, format_summary, plan_outputs, run_dask
from tiltfusion.cli import main
from tiltfusion.io.logs import write_csv

PARAMS = ["--q-angle", "0.001", "--q-drift", "0.003", "--r", "0.03"]
JOB = FilterJob(overrides=(("q_angle", 0.001), ("q_drift", 0.003), ("r", 0.03)))


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("logs")
    paths = []
    for k in range(3):
        sim = simulate("dynamic", seed=20 + k, duration_s=6.0)
        p = d / f"run{k}.csv"
        write_csv(p, sim.as_columns())
        paths.append(p)
    bad = d / "bad.csv"
    bad.write_text("t,gyro,incl\n0,1,0\n0.02,abc,0\n")
    return paths, bad


def test_out_dir_filters_each_log_and_a_bad_one_does_not_stop_the_others(logs, tmp_path, capsys):
    good, bad = logs
    out = tmp_path / "est"
    assert main(["filter", str(good[0]), str(bad), str(good[1]), "--out-dir", str(out), *PARAMS]) == 2
    captured = capsys.readouterr()
    assert "bad.csv:3: column 'gyro': 'abc' is not a number" in captured.err
    table = captured.out
    assert "run0.csv" in table and "FAILED" in table and "2 of 3 log(s) filtered" in table
    for g in good[:2]:
        single = tmp_path / f"one_{g.name}"
        assert main(["filter", str(g), "--out", str(single), *PARAMS]) == 0
        assert (out / g.name).read_bytes() == single.read_bytes()  # the same job, the same bytes
        assert (out / (g.name + ".json")).exists()
    assert not (out / "bad.csv").exists()


def test_jobs_2_gives_the_same_files(logs, tmp_path):
    good, _ = logs
    assert main(["filter", *map(str, good), "--out-dir", str(tmp_path / "a"), "--jobs", "2", *PARAMS]) == 0
    assert main(["filter", *map(str, good), "--out-dir", str(tmp_path / "b"), *PARAMS]) == 0
    for g in good:
        assert (tmp_path / "a" / g.name).read_bytes() == (tmp_path / "b" / g.name).read_bytes()


def test_jobs_2_in_a_fresh_process_finishes_and_reports_each_file(logs, tmp_path):
    """--jobs 2 as a user runs it (a fresh interpreter, polars and the compiled filter loaded
    by two threads at once, one bad file, no parameters: each log tunes itself first) ends within a timeout:
    a deadlock fails here instead of hanging."""
    import os
    import subprocess
    import sys

    good, bad = logs
    out = tmp_path / "est"
    cmd = [sys.executable, "-m", "tiltfusion", "filter", *map(str, good), str(bad), "--out-dir", str(out),
           "--jobs", "2"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=dict(os.environ))
    assert res.returncode == 2, res.stderr
    assert "3 of 4 log(s) filtered" in res.stdout and "bad.csv:3: column 'gyro'" in res.stderr
    assert all((out / g.name).stat().st_size > 0 for g in good) and not (out / bad.name).exists()
    assert "options" not in res.stdout  # no parameters given: each log went through the self-tuning first


def test_outputs_are_planned_before_any_work(logs, tmp_path):
    good, _ = logs
    with pytest.raises(Exception, match="two logs are named"):
        plan_outputs([str(good[0]), str(good[0])], str(tmp_path))
    with pytest.raises(Exception, match="overwrite the input"):
        plan_outputs([str(good[0])], str(good[0].parent))
    assert main(["filter", str(good[0]), str(good[1]), "--out", str(tmp_path / "x.csv")]) == 2


def test_dask_runs_the_same_job(logs, tmp_path):
    pytest.importorskip("dask")
    good, bad = logs
    res = run_dask([str(good[2]), str(bad)], str(tmp_path / "dask"), JOB, scheduler="sync")
    assert res[0].error is None and res[0].rows == 300 and res[1].error and "abc" in res[1].error
    filter_log(str(good[2]), str(tmp_path / "ref.csv"), JOB)
    assert (tmp_path / "dask" / good[2].name).read_bytes() == (tmp_path / "ref.csv").read_bytes()
    assert "1 failed" in format_summary(res)


@pytest.mark.parametrize("cls", [TiltKalman, AdaptiveTiltKalman])
def test_fresh_run_derives_every_field_with_the_bits_of_a_full_run(cls):
    rng = np.random.default_rng(5)
    n = 5000
    t = np.cumsum(rng.uniform(0.005, 0.03, n))
    g, inc = rng.normal(0, 2, n), rng.normal(0, 1, n)
    inc[::7] = np.nan
    kf1, kf2 = cls(), cls()
    lazy = kf1.run(t[:3000], g[:3000], inc[:3000])
    lazy2 = kf1.run(t[3000:], g[3000:], inc[3000:])  # continues from the state the first run left
    full = Estimates(*(np.empty(n) for _ in range(8)))
    kf2.run(t, g, inc, out=full)
    for name in ("angle", "rate", "drift", "angle_var", "drift_var", "innovation", "innovation_var"):
        got = np.concatenate([getattr(lazy, name), getattr(lazy2, name)])
        assert np.array_equal(got, getattr(full, name), equal_nan=True), name
    assert kf1.angle == kf2.angle and np.array_equal(kf1.P, kf2.P)
