"""The paper reproduction (Figs. 6-8): files written, numbers as the paper reports them."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tiltfusion.reproduce import FIGURES, run_reproduce

ROW_KEYS = ("incl_angle_err", "gyro_57_3_time", "kalman_angle_err", "gyro_zero_drift", "incl_rate_noise",
            "kalman_rate_err", "lock_on_time")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro")
    lines = []
    results = run_reproduce(out, seed=0, progress=lines.append)
    return out, results, lines


def test_files_written(run):
    out, results, lines = run
    names = list(FIGURES) + ["results.md", "results.json"]
    assert sorted(Path(f).name for f in results["files"]) == sorted(names)
    for name in names:
        p = out / name
        assert p.is_file() and p.stat().st_size > 0, name
        if name.endswith(".png"):
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
            assert p.stat().st_size > 20_000, name  # a drawn figure, not an empty canvas
    assert (out / "results.md").read_text().startswith("# ")
    assert not list(out.glob(".*.tmp")), "temporary files left behind"
    assert lines[-1] == f"wrote {len(names)} files into {out}"


def test_json_parses_and_matches_return(run):
    out, results, _ = run
    data = json.loads((out / "results.json").read_text())
    assert data == results
    assert data["seed"] == 0
    assert [r["key"] for r in data["paper_comparison"]] == list(ROW_KEYS)
    for r in data["paper_comparison"]:
        assert isinstance(r["measured"], float) and math.isfinite(r["measured"])
        assert r["verdict"] in ("agrees", "differs")
    for sc in ("static", "dynamic"):
        assert set(data["estimators"][sc]) == {"inclinometer", "gyro", "complementary", "kalman_arduino",
                                               "kalman_paper"}


# The paper's figures (PAPER_NOTES, Figs. 6a/6b) and the tolerances this test allows, owned
# here, not read from the code under test: key -> (paper, low, high), in the row's unit.
PAPER = {
    "incl_angle_err": (0.5, 0.35, 0.65),    # inclinometer noise error "about 0.5 deg"
    "gyro_57_3_time": (14.0, 12.0, 16.0),   # gyro integration reaches 57.3 deg "after about 14 s"
    "kalman_angle_err": (0.1, 0.0, 0.1),    # fused angle "within 0.1 deg"
    "gyro_zero_drift": (5.0, 3.5, 6.5),     # zero drift "about 5 deg/s"
    "incl_rate_noise": (23.0, 17.0, 29.0),  # differentiated inclinometer "about 23 deg/s"
    "kalman_rate_err": (3.0, 0.0, 3.0),     # fused rate "within 3 deg/s"
    "lock_on_time": (1.0, 0.0, 2.0),        # "locks on after about 1 s"
}


@pytest.mark.parametrize("key", ROW_KEYS)
def test_paper_row_agrees(run, key):
    _, results, _ = run
    row = next(r for r in results["paper_comparison"] if r["key"] == key)
    paper, lo, hi = PAPER[key]
    why = (f"{row['quantity']}: median {row['median']:.4g} {row['unit']} over {row['seeds']} seeds, "
           f"paper {paper} {row['unit']}, allowed {lo}..{hi}")
    assert row["paper_value"] == paper, why
    assert lo <= row["median"] <= hi, why
    assert row["verdict"] == "agrees", why
    # the figure holds on most single seeds, not only in the median
    assert row["seeds_agreeing"] >= 0.75 * row["seeds"], why
    assert row["min"] <= row["median"] <= row["max"]


def test_raw_sensor_figures_recomputed_here():
    """Three of the rows recomputed from the simulated static test directly, without the
    reproduce code: inclinometer peak error, gyro zero drift and the 57.3-deg time."""
    from tiltfusion import simulate

    log = simulate("static", seed=0)
    assert 0.35 <= np.max(np.abs(log.incl - log.true_angle)) <= 0.65
    assert 3.5 <= np.mean(log.gyro - log.true_rate) <= 6.5
    dt = np.diff(log.t, prepend=log.t[0])
    reach = np.flatnonzero(np.abs(np.cumsum(log.gyro * dt)) >= 57.3)
    assert len(reach) and 12.0 <= log.t[reach[0]] <= 16.0


@pytest.mark.parametrize("scenario", ["static", "dynamic"])
def test_paper_kalman_beats_either_sensor_alone(run, scenario):
    table = run[1]["estimators"][scenario]
    k = table["kalman_paper"]["rms_angle_err_deg"]
    assert k < table["inclinometer"]["rms_angle_err_deg"]
    assert k < table["gyro"]["rms_angle_err_deg"]


def test_consistency_note(run):
    out, results, _ = run
    md = (out / "results.md").read_text()
    assert "## Consistency note" in md and "WHITE" in md and "noise_corr_s = 0" in md
    c = results["consistency"]
    assert c["white_ratio_theory_per_s"] == pytest.approx(70.7, abs=0.05)
    assert c["white_ratio_per_s"] == pytest.approx(70.7, rel=0.2)
    assert c["white_rms_ratio_per_s"] == pytest.approx(70.7, rel=0.05)
    assert c["correlated_rms_ratio_per_s"] == pytest.approx(46, rel=0.1)
    assert f"{c['white_ratio_per_s']:.1f}" in md and "70.7" in md
