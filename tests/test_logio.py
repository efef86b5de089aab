"""Reading logs: every defect is refused with file, row and column, or repaired as documented."""

import numpy as np
import pytest

from tiltfusion import InputError, TiltKalman, get_profile, simulate
from tiltfusion.io.logs import LogReport, atomic_write, read_log, read_log_chunks, write_csv

PAPER = get_profile("paper")


def _write(tmp_path, text, name="log.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _err(path, **kw):
    with pytest.raises(InputError) as e:
        read_log(path, PAPER, **kw)
    return e.value


GOOD = "t,gyro,incl\n0,1.0,0.5\n0.02,1.1,0.4\n0.04,1.2,0.3\n"


def test_reads_units_in_order(tmp_path):
    log = read_log(_write(tmp_path, GOOD), PAPER)
    assert log.t.tolist() == [0, 0.02, 0.04]
    assert log.gyro.tolist() == [1.0, 1.1, 1.2]
    assert log.incl.tolist() == [0.5, 0.4, 0.3]


def test_voltage_columns_are_converted_with_the_profile(tmp_path):
    g, inc = PAPER.gyro, PAPER.inclinometer
    text = "t,gyro_v,incl_v,extra\n0,%r,%r,x\n0.02,2.5,2.5,y\n" % (float(g.to_volts(10.0)), float(inc.to_volts(-20.0)))
    log = read_log(_write(tmp_path, text), PAPER)
    np.testing.assert_allclose(log.gyro, [10.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(log.incl, [-20.0, 0.0], atol=1e-12)


def test_unit_column_wins_over_voltage(tmp_path):
    rep = LogReport(file="x")
    read_log(_write(tmp_path, "t,gyro_v,gyro,incl\n0,2.5,3.0,0\n"), PAPER, report=rep)
    assert rep.columns == ("t", "gyro", "incl")


@pytest.mark.parametrize("text,row,column,words", [
    ("t,gyro\n0,1\n", 1, None, "missing column"),
    ("time,gyro,incl\n0,1,1\n", 1, None, "'t'"),
    ("t,gyro,incl\n0,1,0\n0.02,abc,1\n", 3, "gyro", "'abc' is not a number"),
    ("t,gyro,incl\n0,1,0\n0.02,nan,1\n", 3, "gyro", "nan"),
    ("t,gyro,incl\n0,1,0\nnan,1,1\n", 3, "t", "nan"),
    ("t,gyro,incl\n0,1,0\n0.02,inf,1\n", 3, "gyro", "not a finite"),
    ("t,gyro,incl\n0,1,0\n0.02,1,-inf\n", 3, "incl", "not a finite"),
    ("t,gyro,incl\n0,1,0\n,1,1\n", 3, "t", "empty field"),
    ("t,gyro,incl\n0,1,0\n0.02,,1\n", 3, "gyro", "empty field"),
    ("t,gyro,incl\n0,1,0\n0,1,1\n", 3, "t", "repeats"),
    ("t,gyro,incl\n0,1,0\n0.02,1,1\n0.01,1,1\n", 4, "t", "backwards"),
    ("t,gyro,incl\n0,1,0\n0.02,150,1\n", 3, "gyro", "beyond the gyro's range"),
    ("t,gyro,incl\n0,1,0\n0.02,1,60\n", 3, "incl", "beyond the inclinometer's range"),
    ("t,gyro_v,incl\n0,7.5,0\n", 2, "gyro_v", "beyond the gyro's range"),
    ("t,gyro,incl\n0,1,0\n0.02,1\n", 3, None, "field"),
])
def test_defects_name_file_row_column(tmp_path, text, row, column, words):
    p = _write(tmp_path, text)
    e = _err(p)
    assert e.file == str(p)
    assert e.row == row
    assert e.column == column
    assert words in str(e)
    assert str(p) in str(e) and "\n" not in str(e)


def test_empty_file_and_header_only(tmp_path):
    assert "empty file" in str(_err(_write(tmp_path, "")))
    assert "no data rows" in str(_err(_write(tmp_path, "t,gyro,incl\n")))


def test_missing_file(tmp_path):
    assert "no such file" in str(_err(tmp_path / "nope.csv"))


def test_missing_and_saturated_incl_become_prediction_steps(tmp_path):
    text = "t,gyro,incl\n0,0,1\n0.02,0,\n0.04,0,nan\n0.06,0,45\n0.08,0,1\n"
    rep = LogReport(file="x")
    log = read_log(_write(tmp_path, text), PAPER, report=rep)
    assert np.isnan(log.incl[1:4]).all() and log.incl[4] == 1
    assert rep.missing_incl == 2 and rep.saturated_incl == 1
    assert any("prediction-only" in w for w in rep.warnings())
    est = TiltKalman().run(log.t, log.gyro, log.incl)
    assert np.isnan(est.innovation[1:4]).all()
    assert np.all(np.diff(est.angle_var[:4]) > 0)  # uncertainty grows while predicting


def test_gaps_are_bridged_and_reported(tmp_path):
    rows = [f"{0.02 * k:.2f},0,0" for k in range(20)] + ["2.0,0,0", "2.02,0,0"]
    rep = LogReport(file="x")
    log = read_log(_write(tmp_path, "t,gyro,incl\n" + "\n".join(rows) + "\n"), PAPER, report=rep)
    assert len(log.t) == 22
    assert rep.gaps and rep.gaps[0][0] == 22  # file line of the row after the gap
    assert "gap" in " ".join(rep.warnings())


def test_chunks_cover_every_row_once(tmp_path):
    sim = simulate("dynamic", seed=3)
    p = tmp_path / "sim.csv"
    write_csv(p, sim.as_columns())
    parts = list(read_log_chunks(p, PAPER, chunk_rows=77))
    assert sum(len(c.t) for c in parts) == len(sim)
    assert parts[1].first_row == 2 + 77
    np.testing.assert_allclose(np.concatenate([c.gyro for c in parts]), sim.gyro, rtol=0, atol=1e-8)
    # chunked filtering is the same as filtering the whole log
    kf = TiltKalman()
    chunked = np.concatenate([kf.run(c.t, c.gyro, c.incl).angle for c in parts])
    whole = read_log(p, PAPER)
    np.testing.assert_allclose(chunked, TiltKalman().run(whole.t, whole.gyro, whole.incl).angle, rtol=0, atol=1e-12)


def test_atomic_write_leaves_nothing_on_error(tmp_path):
    target = tmp_path / "out.csv"
    target.write_text("old\n")
    with pytest.raises(RuntimeError):
        with atomic_write(target) as f:
            f.write("half")
            raise RuntimeError("boom")
    assert target.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.csv"]


def test_atomic_write_into_missing_directory(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        with atomic_write(tmp_path / "no" / "x.csv") as f:
            f.write("x")


def test_write_behind_keeps_the_order_and_raises_a_write_error():
    """The writer thread of `filter` (io.log_writers.WriteBehind): chunks land in order, and a
    failed write is raised at the next write or on leaving, never lost."""
    import errno
    import io

    import numpy as np
    import pytest

    from tiltfusion.io.log_writers import CsvWriter, WriteBehind

    buf = io.StringIO()
    with WriteBehind(CsvWriter(buf, ("a",))) as w:
        for k in range(50):
            w.write({"a": np.array([float(k)])})
    assert buf.getvalue().split() == ["a"] + [repr(float(k)) for k in range(50)]

    class Full(CsvWriter):
        def write(self, data):
            if data["a"][0] == 3:
                raise OSError(errno.ENOSPC, "No space left on device")
            super().write(data)

    for last in (3, 10):  # the failing write is the last one, or one before more
        with pytest.raises(OSError, match="No space"):
            with WriteBehind(Full(io.StringIO(), ("a",))) as w:
                for k in range(last + 1):
                    w.write({"a": np.array([float(k)])})
