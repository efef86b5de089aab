"""The live view: a local web page plotting the raw sensors and the estimate as they arrive.

:class:`LiveView` is a stream sink (see :mod:`tiltfusion.io.stream`) that keeps the last
``max_rows`` samples in memory and serves them on 127.0.0.1 with the standard library's
threading HTTP server:

    GET /                          the page (``index.html``: a canvas plot in plain JS, no CDN)
    GET /data?since=SEQ&window=S   JSON: the rows after sequence number SEQ (at most the
                                   last S seconds of them) and the stream's counts

The page polls ``/data`` every 50 ms (20 Hz) and draws with requestAnimationFrame;
polling keeps the server stateless and a slow or closed page costs the stream nothing.
"""

from __future__ import annotations

import json
import math
import threading
from collections import deque
from dataclasses import asdict
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from itertools import islice
from urllib.parse import parse_qs, urlparse

from tiltfusion.errors import TiltfusionError, setting

__all__ = ["LiveView", "ROW_FIELDS"]

#: the columns of /data, in the order the rows are kept
ROW_FIELDS = ("t", "gyro", "incl", "angle", "rate", "drift", "angle_std")
MAX_WINDOW_S = 60.0
MAX_ROWS_PER_REPLY = 20000


class LiveView:
    """A stream sink serving the live page; ``port=0`` picks a free port (see ``url``)."""

    def __init__(self, port: int = 8765, host: str = "127.0.0.1", max_rows: int = 120_000, source: str = ""):
        self._rows: deque = deque(maxlen=max_rows)
        self._seq = 0
        self._lock = threading.Lock()
        self._status: dict = {"state": "starting", "source": source}
        self._page = resources.files(__package__).joinpath("index.html").read_bytes()
        view = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self):  # noqa: N802 (http.server's name)
                url = urlparse(self.path)
                if url.path in ("/", "/index.html"):
                    self._send(200, "text/html; charset=utf-8", view._page)
                elif url.path == "/data":
                    q = parse_qs(url.query)
                    try:
                        since = int(q.get("since", ["0"])[0])
                        window = float(q.get("window", [str(MAX_WINDOW_S)])[0])
                    except ValueError:
                        self._send(400, "text/plain", b"since must be an integer, window a number of seconds")
                        return
                    body = json.dumps(view.snapshot(since, window), allow_nan=False).encode()
                    self._send(200, "application/json", body)
                else:
                    self._send(404, "text/plain", b"not found")

            def _send(self, code: int, ctype: str, body: bytes) -> None:
                self.send_response(code)
                self.send_header("Content-Type", ctype)
                self.send_header("Content-Length", str(len(body)))
                self.send_header("Cache-Control", "no-store")
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args):  # the terminal belongs to the read-out
                pass

        try:
            self.server = ThreadingHTTPServer((host, port), Handler)
        except OSError as e:
            raise TiltfusionError(f"live view: cannot listen on {host}:{port} ({e.strerror or e}): choose another "
                                  f"{setting('view_port')} (0: any free port), or {setting('view', False)}") from None
        self.server.daemon_threads = True
        self._thread = threading.Thread(target=self.server.serve_forever, name="tiltfusion-liveview",
                                        kwargs={"poll_interval": 0.1}, daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host, port = self.server.server_address[:2]
        return f"http://{host}:{port}/"

    # -- sink
    def add(self, s, e) -> None:
        with self._lock:
            self._seq += 1
            self._rows.append((self._seq, s.t, s.gyro, s.incl, e.angle, e.rate, e.drift, e.angle_var))

    def tick(self, stats) -> None:
        self._status = dict(asdict(stats), source=self._status["source"])  # replaced whole: no lock needed

    def close(self, complete: bool, keep_partial: bool = True) -> list[str]:
        self._status = dict(self._status, state="ended")
        self.server.shutdown()
        self.server.server_close()
        return []

    # -- server side
    def snapshot(self, since: int, window_s: float) -> dict:
        """Rows with a sequence number above ``since`` and within ``window_s`` of the newest,
        as columns (nan as null), with the newest sequence number and the stream's counts."""
        with self._lock:
            last = self._seq
            first = last - len(self._rows) + 1
            start = max(since + 1, first) - first
            rows = list(islice(self._rows, start, None))
        if rows:
            t_min = rows[-1][1] - min(max(window_s, 0.0), MAX_WINDOW_S)
            k = 0
            while k < len(rows) and rows[k][1] < t_min:
                k += 1
            rows = rows[max(k, len(rows) - MAX_ROWS_PER_REPLY):]
        cols = list(zip(*rows)) if rows else [()] * 8
        data = {name: [None if v != v else v for v in col] for name, col in zip(ROW_FIELDS, cols[1:7])}
        data["angle_std"] = [math.sqrt(v) if v == v else None for v in cols[7]]
        status = {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in self._status.items()}
        return {"seq": last, "rows": data, "status": status}
