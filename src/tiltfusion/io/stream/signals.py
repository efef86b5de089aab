"""Ctrl-C, SIGTERM and SIGHUP end a stream alike, at a safe point of its loop."""

from __future__ import annotations

import signal
import threading


#: the signals that end a stream as Ctrl-C does (those the platform has)
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))


class Stopped(KeyboardInterrupt):
    """Raised by the stream's loop, at a safe point, after the first stop signal."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


class StopSignals:
    """SIGINT (Ctrl-C), SIGTERM and SIGHUP end a stream alike.

    While entered, a handler (main thread only) records every stop signal; it never
    raises. The stream's loop polls it (:attr:`requested`) between batches, where nothing
    is half done: a signal can arrive while bytes are being read or a batch is being
    filtered, and an exception raised there would lose them. The loop then stops, the
    source takes what is still in the port's buffer, and the files are completed. Further
    signals, e.g. the rest of a burst of Ctrl-Cs, are only counted: nothing can interrupt
    the completing of the files, nor make the process die of the signal afterwards.
    ``restore=False`` ignores them after exit (a process that is about to end with the
    stream's exit code).
    """

    def __init__(self, restore: bool = True):
        self.restore = restore
        self.signum: int | None = None
        self.count = 0
        self.armed = False
        self._old: dict[int, object] = {}

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        self.armed = False
        for sig, old in self._old.items():
            # not restoring: ignored, as the interpreter resets Python handlers when it ends
            # and a late signal would then kill the process
            signal.signal(sig, old if self.restore else signal.SIG_IGN)
        self._old.clear()

    def arm(self) -> None:
        """The stream's loop starts; a signal that came before stops it now."""
        self.armed = True
        self.check()

    @property
    def requested(self) -> bool:
        """A stop signal came while armed (or before)."""
        return self.armed and self.signum is not None

    def check(self) -> None:
        """Raise :class:`Stopped` at this safe point if a stop was requested."""
        if self.requested:
            self.armed = False
            raise Stopped(self.signum)

    def _handle(self, signum: int, frame) -> None:
        self.count += 1
        if self.signum is None:
            self.signum = signum


