"""tb.io.progress: one updating bar on a terminal, short plain lines in a log, silence on None."""

import io

from tb.io.progress import Progress


class Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self):
        return True


class Clock:
    """A settable clock, so the rate limit is tested without sleeping."""

    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_none_is_silent():
    p = Progress(None, label="tune: ")
    p.update(1, 10, "x")
    p.note("hello")
    p.reset()
    p.update(10, 10)
    p.close()                       # nothing to write to, nothing raised


def test_log_gets_plain_lines_one_per_ten_percent():
    out = io.StringIO()
    p = Progress(out, label="tune: ", clock=Clock())
    for done in range(1, 1001):
        p.update(done, 1000, "evaluations")
    lines = out.getvalue().splitlines()
    assert len(lines) == 11                     # the start, then 10 %, 20 %, ..., 100 %
    assert all(line.startswith("tune: ") for line in lines)
    assert lines[0].startswith("tune: 1/1000 (0 %) evaluations")
    assert lines[1].startswith("tune: 100/1000 (10 %) evaluations")
    assert lines[-1].startswith("tune: 1000/1000 (100 %) evaluations")
    assert "\r" not in out.getvalue() and "\x1b" not in out.getvalue()
    assert "ETA" in lines[0] and "ETA" not in lines[-1]


def test_log_lines_between_steps_at_most_once_per_interval():
    out, clock = io.StringIO(), Clock()
    p = Progress(out, label="  ... tick ", unit="ticks", interval=5.0, clock=clock)
    for done in range(1, 5001):                 # 1 % of the work per second, 50 s
        clock.now = done / 100
        p.update(done, 10000)
    lines = out.getvalue().splitlines()
    # a line at the first call, then one every 5 s (the 10 % steps fall between them)
    assert len(lines) == 11
    assert lines[0] == "  ... tick 1/10000 (0 %), 100 ticks/s, 0.0 s, ETA 100 s"
    assert lines[1] == "  ... tick 501/10000 (5 %), 100 ticks/s, 5.0 s, ETA 95 s"
    assert lines[2].startswith("  ... tick 1000/10000 (10 %)")
    for done in range(5001, 5100):              # many calls within one interval: no line
        p.update(done, 10000)
    assert len(out.getvalue().splitlines()) == 11


def test_finished_phase_writes_no_more_lines_and_reset_starts_anew():
    out = io.StringIO()
    p = Progress(out, label="sweep: ", clock=Clock())
    p.update(4, 4, "tables")
    p.update(4, 4, "tables")
    assert out.getvalue().splitlines() == ["sweep: 4/4 (100 %) tables, 0.0 s"]
    p.reset()
    p.update(1, 2, "runs")
    assert out.getvalue().splitlines()[-1].startswith("sweep: 1/2 (50 %) runs")


def test_note_writes_one_labelled_line():
    out = io.StringIO()
    Progress(out, label="tune: ").note("table done in 1.0 s")
    assert out.getvalue() == "tune: table done in 1.0 s\n"


def test_terminal_gets_one_updating_bar_with_eta():
    out = Terminal()
    p = Progress(out, label="tune: ")
    for done in range(1, 201):
        p.update(done, 200, "iteration 3")
    text = out.getvalue()
    assert text.count("\n") == 1                # one line, redrawn with \r, ended once done
    assert "\r" in text
    final = text.rstrip("\n").split("\r")[-1]
    assert final.startswith("tune: 100%")
    assert "200/200" in final and "iteration 3" in final
    assert "<" in final                         # tqdm's [elapsed<remaining] is the ETA


def test_terminal_note_ends_the_bar_first():
    out = Terminal()
    p = Progress(out, label="sweep: ")
    p.update(1, 4)
    p.note("synthesizing")
    assert out.getvalue().endswith("\nsweep: synthesizing\n")
