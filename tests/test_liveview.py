"""The live view: its JSON feed, and the page in headless Chromium fed by a live stream
from a simulated device (what it drew, against the served rows, the filter's estimates and
the canvas pixels; its round-number ticks)."""

import json
import math
import os
import shutil
import subprocess
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from tiltfusion import TiltKalman, get_profile, simulate
from tiltfusion.io import stream as st
from tiltfusion.errors import TiltfusionError
from tiltfusion.io.liveview import ROW_FIELDS, LiveView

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
    with pytest.raises(TiltfusionError, match="`view_port`"):
        LiveView(port=port)


class Chromium:
    """Headless Chromium driven over the DevTools protocol on a pipe (--remote-debugging-pipe:
    JSON messages ending in NUL, commands on its fd 3, replies on its fd 4): no extra package."""

    def __init__(self, url, profile_dir):
        cmd_r, self._cmd_w = os.pipe()
        self._out_r, out_w = os.pipe()

        def fds():  # in the child: the two ends where Chromium expects them
            os.dup2(cmd_r, 3)
            os.dup2(out_w, 4)

        self.proc = subprocess.Popen(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
             "--disable-background-networking", "--disable-component-update", "--disable-sync",
             "--remote-debugging-pipe", f"--user-data-dir={profile_dir}", "--window-size=1200,800", url],
            preexec_fn=fds, pass_fds=(3, 4), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(cmd_r)
        os.close(out_w)
        self._buf = b""
        self._id = 0
        page = next(t for t in self.call("Target.getTargets")["targetInfos"] if t["type"] == "page")
        self.session = self.call("Target.attachToTarget", targetId=page["targetId"], flatten=True)["sessionId"]

    def call(self, method, session=None, **params):
        self._id += 1
        msg = {"id": self._id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self._cmd_w, json.dumps(msg).encode() + b"\0")
        while True:
            while b"\0" not in self._buf:
                chunk = os.read(self._out_r, 1 << 16)
                if not chunk:
                    raise RuntimeError("Chromium closed the DevTools pipe")
                self._buf += chunk
            raw, self._buf = self._buf.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(reply["error"])
                return reply["result"]

    def js(self, expression):
        """The value of a JS expression in the page (JSON-able), or None while it throws."""
        r = self.call("Runtime.evaluate", session=self.session, expression=expression, returnByValue=True)
        return None if "exceptionDetails" in r else r["result"].get("value")

    def close(self):
        self.proc.kill()
        self.proc.wait(10)
        os.close(self._cmd_w)
        os.close(self._out_r)


def need_chromium():
    if CHROMIUM is None:
        if os.environ.get("CI") == "true":  # CI installs it (.ci/run): the browser test must really run there
            pytest.fail("Chromium is not installed; CI must install Debian's chromium (.ci/run)")
        pytest.skip("Chromium is not installed (.ci/run installs Debian's chromium)")


# what the page drew, the served rows and the canvas pixels under the drawn line, in one go
SNAPSHOT_JS = """(() => {
  const v = window.tfView, c = document.getElementById('plot'), ctx = c.getContext('2d');
  const text = id => document.getElementById(id).textContent;
  const under = (s) => s.px.map((px, i) => Array.from(ctx.getImageData(Math.round(px * v.dpr),
                                                                       Math.round(s.py[i] * v.dpr), 1, 1).data));
  return {points: v.points, time: v.time, width: v.width, height: v.height,
          panels: v.panels.map(p => ({title: p.title, ticks: p.ticks, step: p.step, labels: p.labels,
                                      yMin: p.yMin, yMax: p.yMax, y0: p.y0, h: p.h, x0: p.x0, w: p.w,
                                      series: Object.fromEntries(Object.entries(p.series).map(([k, s]) =>
                                        [k, {t: s.t, v: s.v, px: s.px, py: s.py, color: s.color,
                                             pixels: s.color === '#9aa0a6' ? [] : under(s)}]))})),
          values: Object.fromEntries(['state', 'received', 'samples', 'last-t', 'last-angle', 'last-rate']
                                     .map(id => [id, text(id)]))};
})()"""


def is_round(x, step):
    """x is a whole multiple of step, and step is 1, 2 or 5 times a power of ten."""
    mant = step / 10 ** math.floor(math.log10(step) + 1e-12)
    return any(abs(mant - m) < 1e-9 for m in (1, 2, 5)) and abs(x / step - round(x / step)) < 1e-6


def test_page_in_chromium_plots_a_live_stream(tmp_path):
    """The page, fed by a live stream from a simulated device, draws the filter's estimates:
    wait until it has drawn enough points (no fixed time budget), then check what it drew
    against the served rows and the filter's own estimates, and that the canvas really has
    the line's colour where it says it drew it."""
    need_chromium()
    from tiltfusion.sim.fakedevice import FakeDevice, play

    log = simulate("dynamic", seed=1, duration_s=60)
    dev = FakeDevice(tmp_path / "tty")
    source = st.PortSource(str(dev.path), 115200, get_profile("paper"))
    view = LiveView(port=0, source=source.describe())
    done = threading.Event()
    estimates = {}
    pb = play(dev, np.arange(len(log.t)) * 0.005, log.gyro, log.incl, rate_hz=200)
    runner = threading.Thread(target=st.run_stream, args=(source, TiltKalman(), [view]),
                              kwargs=dict(stop=done, duration_s=120,
                                          on_estimate=lambda s, e: estimates.__setitem__(s.t, e)))
    runner.start()
    browser = None
    try:
        browser = Chromium(view.url, tmp_path / "profile")
        snap = None
        for _ in range(600):  # up to a minute on a loaded machine; usually a second
            snap = browser.js(SNAPSHOT_JS)
            angle = snap and snap["panels"] and snap["panels"][0]["series"]["angle"]
            if angle and len(angle["t"]) >= 400:
                break
            time.sleep(0.1)
        served = json.loads(get(view.url + "data?since=0&window=60")[2])["rows"]
    finally:
        if browser is not None:
            browser.close()
        done.set()
        pb.stop.set()
        runner.join(10)
        dev.close()
    assert snap is not None and len(snap["panels"]) == 3, snap
    values = snap["values"]
    assert values["state"] == "streaming" and int(values["received"]) >= 400
    e = min(estimates.items(), key=lambda kv: abs(kv[0] - float(values["last-t"])))[1]  # shown to 3 decimals
    assert float(values["last-angle"]) == pytest.approx(e.angle, abs=6e-4)
    assert float(values["last-rate"]) == pytest.approx(e.rate, abs=6e-4)

    # what was drawn is the served data, which is the filter's estimates, to the bit
    by_t = {t: k for k, t in enumerate(served["t"])}
    for panel, key, name in ((0, "angle", "angle"), (1, "rate", "rate"), (2, "drift", "drift"),
                             (0, "incl", None), (1, "gyro", None)):
        s = snap["panels"][panel]["series"][key]
        assert len(s["t"]) >= 300, (key, len(s["t"]))
        assert all(served[key][by_t[t]] == v for t, v in zip(s["t"], s["v"])), key
        if name:
            assert all(getattr(estimates[t], name) == v for t, v in zip(s["t"], s["v"])), key
        p = snap["panels"][panel]
        # and where: x from the time, y from the value, inside the panel
        px = p["x0"] + (np.array(s["t"]) - snap["time"]["tMin"]) / (snap["time"]["tMax"] - snap["time"]["tMin"]) * p["w"]
        py = p["y0"] + p["h"] - (np.array(s["v"]) - p["yMin"]) / (p["yMax"] - p["yMin"]) * p["h"]
        np.testing.assert_allclose(s["px"], px, atol=1e-6)
        np.testing.assert_allclose(s["py"], py, atol=1e-6)
        assert np.all((py >= p["y0"] - 1e-6) & (py <= p["y0"] + p["h"] + 1e-6)), key
    # the canvas has the line's colour under (nearly) every point it says it drew
    for panel, key, rgb in ((0, "angle", (0x15, 0x65, 0xC0)), (1, "rate", (0xE6, 0x51, 0x00))):
        pix = np.array(snap["panels"][panel]["series"][key]["pixels"], dtype=float)[:, :3]
        near = np.abs(pix - rgb).max(axis=1) < 60
        assert near.mean() > 0.9, (key, near.mean())
    # round-number ticks: steps of 1, 2, 5 x 10^k, ticks on multiples, the axis ends on ticks
    for p in snap["panels"]:
        assert 3 <= len(p["ticks"]) <= 8 and all(is_round(y, p["step"]) for y in p["ticks"]), p["ticks"]
        assert p["ticks"][0] == pytest.approx(p["yMin"]) and p["ticks"][-1] == pytest.approx(p["yMax"])
        assert all(float(lbl) == pytest.approx(y, abs=p["step"] / 100) for lbl, y in zip(p["labels"], p["ticks"]))
    tt = snap["time"]
    assert tt["ticks"] and all(is_round(x, tt["step"]) for x in tt["ticks"])
