"""Progress of long commands (tune, sweep, demo, scenario runs) on a stream, usually stderr.

One reporter, :class:`Progress`, for every long-running piece of work, so all commands look the
same and a log stays short:

- on a terminal: one updating line with a bar, the rate and an ETA (drawn by tqdm);
- on anything else (a file, a pipe, CI's log): plain lines, at most one per 10 % of the work
  plus one per ``interval`` seconds in between;
- ``Progress(None)``: silent, so callers need no ``if``.

Examples
--------
>>> progress = Progress(sys.stderr, label="tune: ")          # doctest: +SKIP
>>> for i in range(n):                                        # doctest: +SKIP
...     work(i)
...     progress.update(i + 1, n, f"iteration {i + 1}")
>>> progress.note("best fitness 12.5")                        # doctest: +SKIP
"""

import sys
import time

from tqdm import tqdm

__all__ = ["Progress"]


class Progress:
    """Report ``done`` of ``total`` on a stream: a live bar on a terminal, else plain lines.

    Parameters
    ----------
    stream : file-like or None
        Where to write (``sys.stderr`` by default); ``None`` reports nothing. A stream whose
        ``isatty()`` is true gets the updating bar.
    label : str
        Text before every line (``"tune: "``); also the bar's description.
    unit : str
        What is counted (``"ticks"``): shows the rate in plain lines (``5103 ticks/s``) and
        names it on the bar. Empty: no rate in plain lines.
    interval : float
        Plain lines: at most one per this many seconds between two 10 % steps.
    clock : callable
        Seconds (monotonic); for tests.

    Notes
    -----
    A new ``total`` or :meth:`reset` starts a new phase (a new bar, a new 10 % count).
    """

    def __init__(self, stream=sys.stderr, label="", *, unit="", interval=5.0,
                 clock=time.perf_counter):
        self.stream = stream
        self.label = label
        self.unit = unit
        self.interval = float(interval)
        self._clock = clock
        self._tty = bool(stream is not None and getattr(stream, "isatty", lambda: False)())
        self._bar = None
        self._extra = None
        self._start_phase()

    def _start_phase(self):
        self._step = -1              # the last 10 % step a plain line was written for
        self._total = None
        self._t0 = self._last_line = self._clock()

    def reset(self):
        """Start a new phase of work: the next :meth:`update` counts from a fresh start."""
        self._close_bar()
        self._start_phase()

    def note(self, text):
        """Write one line ``label + text`` (ending a bar first); nothing when silent."""
        if self.stream is None:
            return
        self._close_bar()
        print(f"{self.label}{text}", file=self.stream, flush=True)

    def update(self, done, total, extra=""):
        """Report that ``done`` of ``total`` units of this phase are done.

        Cheap enough to call on every unit of work: the writing is rate-limited here (plain
        lines) or by tqdm (the bar).

        Parameters
        ----------
        done, total : int
            Progress so far; ``total <= 0`` is ignored. ``done >= total`` ends the phase's bar.
        extra : str
            Short text shown with the count (``"iteration 3"``).
        """
        if self.stream is None or total <= 0:
            return
        if total != self._total:
            if self._total is not None:
                self.reset()
            self._total = total
        if self._tty:
            self._update_bar(done, total, extra)
        else:
            self._update_lines(done, total, extra)

    def close(self):
        """End the bar, if one is drawn (the final state stays on screen)."""
        self._close_bar()

    # -- terminal -------------------------------------------------------------------------

    def _update_bar(self, done, total, extra):
        if self._bar is None:
            desc = self.label.rstrip().rstrip(":") or None
            self._bar = tqdm(total=total, file=self.stream, desc=desc, unit=self.unit or "it",
                             leave=True, dynamic_ncols=True, mininterval=0.2)
            self._extra = None
        if extra != self._extra:
            self._extra = extra
            self._bar.set_postfix_str(extra, refresh=False)
        self._bar.update(done - self._bar.n)
        if done >= total:
            self._close_bar()

    def _close_bar(self):
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    # -- log --------------------------------------------------------------------------------

    def _update_lines(self, done, total, extra):
        now = self._clock()
        step = int(10 * min(done / total, 1.0))
        if step <= self._step and (done >= total or now - self._last_line < self.interval):
            return
        self._step = max(step, self._step)
        self._last_line = now
        elapsed = now - self._t0
        # the percentage is rounded down: 29999/30000 is not yet 100 %
        text = f"{self.label}{done}/{total} ({int(100 * done / total)} %)"
        if extra:
            text += f" {extra}"
        if self.unit and done > 0 and elapsed > 0:
            text += f", {done / elapsed:.0f} {self.unit}/s"
        text += f", {elapsed:.1f} s"
        if 0 < done < total:
            text += f", ETA {elapsed * (total - done) / done:.0f} s"
        print(text, file=self.stream, flush=True)
