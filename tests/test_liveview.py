"""The live view: its JSON feed, and the page in headless Chromium fed by a live stream
from a simulated device (a screenshot and the values the page shows)."""

import json
import re
import shutil
import subprocess
import tempfile
import threading
import urllib.error
import urllib.request

import numpy as np
import pytest

from tiltfusion import TiltKalman, get_profile, simulate
from tiltfusion import stream as st
from tiltfusion.errors import TiltfusionError
from tiltfusion.liveview import ROW_FIELDS, LiveView

CHROMIUM = next((shutil.which(n) for n in ("chromium", "chromium-browser") if shutil.which(n)), None)


class S:  # the two parts of a sample and an estimate the view reads
    def __init__(self, t, gyro, incl):
        self.t, self.gyro, self.incl = t, gyro, incl


def get(url):
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.headers.get("Content-Type"), r.read()


@pytest.fixture
def view():
    v = LiveView(port=0, source="test")
    yield v
    v.close(True)


def test_data_feed_since_window_and_nan(view):
    kf = TiltKalman()
    for i in range(300):
        e = kf.update(1.0, float("nan") if i == 299 else 0.5, 0.0 if i == 0 else 0.1)
        view.add(S(0.1 * i, 1.0, float("nan") if i == 299 else 0.5), e)
    view.tick(st.StreamStats(samples=300, garbled=2, state="streaming"))
    code, ctype, body = get(view.url + "data?since=0&window=5")
    d = json.loads(body)  # strict JSON: nan must have become null
    assert code == 200 and ctype == "application/json" and d["seq"] == 300
    assert set(d["rows"]) == set(ROW_FIELDS)
    assert d["rows"]["t"][0] == pytest.approx(29.9 - 5) and len(d["rows"]["t"]) == 51
    assert d["rows"]["incl"][-1] is None and d["rows"]["angle"][-1] == e.angle
    assert d["rows"]["angle_std"][-1] == pytest.approx(e.angle_std)
    assert d["status"]["garbled"] == 2 and d["status"]["source"] == "test"
    d = json.loads(get(view.url + "data?since=297")[2])
    assert len(d["rows"]["t"]) == 3
    d = json.loads(get(view.url + "data?since=300")[2])
    assert d["rows"]["t"] == []


def test_page_and_errors(view):
    code, ctype, body = get(view.url)
    assert code == 200 and ctype.startswith("text/html") and b"<canvas" in body and b"http" not in body.split(b"<script>")[1]
    for path, want in (("nothing", 404), ("data?since=x", 400)):
        with pytest.raises(urllib.error.HTTPError) as e:
            get(view.url + path)
        assert e.value.code == want
    port = view.server.server_address[1]
    with pytest.raises(TiltfusionError, match="--view-port"):
        LiveView(port=port)


def chromium(url, *args):
    with tempfile.TemporaryDirectory() as profile:
        return subprocess.run(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             f"--user-data-dir={profile}", "--virtual-time-budget=2500", "--window-size=1200,800", *args, url],
            capture_output=True, text=True, timeout=90)


@pytest.mark.skipif(CHROMIUM is None, reason="Chromium is not installed (.ci/run installs Debian's chromium)")
def test_page_in_chromium_plots_a_live_stream(tmp_path):
    from matplotlib.image import imread

    from tiltfusion.fakedevice import FakeDevice, play

    log = simulate("dynamic", seed=1, duration_s=60)
    dev = FakeDevice(tmp_path / "tty")
    source = st.PortSource(str(dev.path), 115200, get_profile("paper"))
    view = LiveView(port=0, source=source.describe())
    done = threading.Event()
    estimates = {}
    pb = play(dev, np.arange(len(log.t)) * 0.005, log.gyro, log.incl, rate_hz=200)
    runner = threading.Thread(target=st.run_stream, args=(source, TiltKalman(), [view]),
                              kwargs=dict(stop=done, duration_s=60,
                                          on_estimate=lambda s, e: estimates.__setitem__(round(s.t, 3), e)))
    runner.start()
    try:
        dom = chromium(view.url, "--dump-dom").stdout
        shot = tmp_path / "live.png"
        chromium(view.url, f"--screenshot={shot}")
    finally:
        done.set()
        pb.stop.set()
        runner.join(10)
        dev.close()
    values = dict(re.findall(r'id="([a-z-]+)" class="[^"]*">([^<]*)<', dom))
    assert values.get("state") == "streaming", dom[:2000]
    assert int(values["received"]) > 20 and int(values["samples"]) > 0
    # the values on the page are those the filter produced for that sample
    e = estimates[round(float(values["last-t"]), 3)]
    assert float(values["last-angle"]) == pytest.approx(e.angle, abs=6e-4)
    assert float(values["last-rate"]) == pytest.approx(e.rate, abs=6e-4)
    assert int(re.search(r'data-points="(\d+)"', dom).group(1)) > 100  # the canvas drew them

    img = imread(shot)[..., :3]
    assert img.shape[:2] == (800, 1200)
    blue = np.all(np.abs(img - np.array([0x15, 0x65, 0xC0]) / 255) < 0.08, axis=-1).sum()
    orange = np.all(np.abs(img - np.array([0xE6, 0x51, 0x00]) / 255) < 0.08, axis=-1).sum()
    assert blue > 300 and orange > 300, (blue, orange)  # the angle and rate lines are on the screenshot
