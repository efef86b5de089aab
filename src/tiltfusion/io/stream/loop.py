"""The stream's loop: every sample of a source through the filter's step and on to the sinks."""

from __future__ import annotations

import threading
import time
from typing import Callable

from tiltfusion.estimators import Estimate, TiltKalman
from .signals import StopSignals
from .sinks import Sink
from .sources import ReplaySource, Source
from .samples import TICK_EVERY_S, Notify, Sample, StreamStats, StreamSummary


def run_stream(source: Source, kf: TiltKalman, sinks: list[Sink], notify: Notify | None = None,
               duration_s: float | None = None, on_estimate: Callable[[Sample, Estimate], None] | None = None,
               stats: StreamStats | None = None, stop: threading.Event | None = None,
               signals: StopSignals | None = None,
               step: Callable[[Sample, float], object] | None = None) -> StreamSummary:
    """Filter every sample the source yields with ``kf.update`` and hand it to the sinks,
    until the source ends, ``duration_s`` of wall time passed, ``stop`` is set (checked
    every ``TICK_EVERY_S``), or Ctrl-C, SIGTERM or SIGHUP (``signals``, entered by the
    caller, or one of its own in the main thread).

    The first sample of a fresh filter is an update only (dt = 0) and each later one a
    step of its time stamp less the previous, as in the batch ``run``, so the estimates
    equal the batch filter's on the same samples to the bit. ``on_estimate`` is called
    right after each estimate (for measuring latency). ``step(sample, dt)`` replaces
    ``kf.update`` (a 6-axis stream: :func:`imu_step`).

    The files are completed (renamed from ``.part``) after every end but an error. After
    an error a port's partial files stay as ``.part`` (live data cannot be had again); a
    replay's are removed (whole or nothing: the log can be replayed once fixed).
    """
    if signals is None:
        with StopSignals() as own:
            return run_stream(source, kf, sinks, notify, duration_s, on_estimate, stats, stop, own, step)
    notify = notify or (lambda msg: None)
    stats = stats if stats is not None else StreamStats()
    if step is None:
        update = kf.update

        def step(s: Sample, dt: float):
            return update(s.gyro, s.incl, dt)
    adds = [s.add for s in sinks]
    wall0 = time.monotonic()
    next_tick = 0.0
    t_prev: float | None = None
    interrupted = complete = False

    def take(batch: list[Sample]) -> None:
        nonlocal t_prev
        for s in batch:
            e = step(s, 0.0 if t_prev is None else s.t - t_prev)
            t_prev = s.t
            if on_estimate is not None:
                on_estimate(s, e)
            for add in adds:
                add(s, e)
        if batch:
            if stats.samples == 0:
                stats.first_t = batch[0].t
            stats.samples += len(batch)
            stats.last_t = t_prev

    batches = source.batches(stats, notify)
    try:
        try:
            signals.arm()
            for batch in batches:
                take(batch)
                signals.check()  # between batches: every byte read so far is a taken sample
                now = time.monotonic()
                if now >= next_tick:
                    next_tick = now + TICK_EVERY_S
                    for sink in sinks:
                        sink.tick(stats)
                    if (duration_s is not None and now - wall0 >= duration_s) or (stop is not None and stop.is_set()):
                        break
        except KeyboardInterrupt:
            interrupted = True
            signals.armed = False
            try:  # stopped outside the source: let it take what it holds too (a no-op if it ended)
                batches.throw(KeyboardInterrupt())
            except (KeyboardInterrupt, StopIteration):
                pass
            take(getattr(source, "pending", []))  # what had arrived when the signal came
        finally:
            signals.armed = False  # nothing may interrupt completing the files
        complete = True
    except KeyboardInterrupt:  # a signal between the loop's end and the line above
        interrupted = complete = True
    finally:
        signals.armed = False
        stats.state = "ended"
        try:
            batches.close()  # the port is closed before the files are completed
        except Exception:  # a port that fails to close must not cost the files
            pass
        files = _close_sinks(sinks, complete, keep_partial=not isinstance(source, ReplaySource))
    warnings = source.report.warnings() if isinstance(source, ReplaySource) else []
    return StreamSummary(stats, time.monotonic() - wall0, interrupted, files, warnings,
                         signals.signum if interrupted else None)


def _close_sinks(sinks: list[Sink], complete: bool, keep_partial: bool) -> list[str]:
    """Close every sink, even when one fails (its error is raised after the others closed)."""
    files: list[str] = []
    error: BaseException | None = None
    for sink in sinks:
        try:
            files += sink.close(complete, keep_partial=keep_partial)
        except Exception as e:  # one sink failing to close must not lose the others' files
            error = error or e
    if error is not None and complete:
        raise error
    return files
