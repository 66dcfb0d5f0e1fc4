"""The memory figures the hostile-input tests assert on measure the child, not the test process.

CI failed once on ``waves /dev/zero``: "329 MB" for a CLI that peaks near 125 MB, because the
pytest worker that started it had grown to 329 MB and ``ru_maxrss`` of a forked-then-exec'd child
starts at its parent's size.
"""

from tests.capped_run import run_cli, run_forked


def _hold(mb):
    block = bytearray(mb << 20)
    block[::4096] = b"\x01" * len(block[::4096])      # touch every page: resident, not reserved
    return block


def test_run_cli_reports_the_child_not_a_big_parent():
    # a command's help: the CLI with a command's imports (numpy, scipy, Amaranth); the
    # top-level --help imports none of them (~17 MB)
    alone = run_cli(["tune", "--help"])
    held = _hold(400)
    try:
        beside = run_cli(["tune", "--help"])
    finally:
        del held
    assert alone.status == beside.status == 0
    # the interpreter with the CLI's imports: tens of MB, far from the 400 MB the parent holds
    assert 20 < beside.peak_mb < 300, beside.peak_mb
    assert abs(beside.peak_mb - alone.peak_mb) < 40, (alone.peak_mb, beside.peak_mb)


def test_run_forked_reports_growth_over_the_parent():
    def child():
        _hold(150)
        return 0
    r = run_forked(child)
    assert r.status == 0
    assert 140 < r.peak_mb < 200, r.peak_mb


def test_run_forked_tolerates_a_close_fd_the_parent_already_closed():
    """A feeder thread that writes a short input at once closes its pipe end before the fork;
    the child must not fail on closing it again (it did: status 99 with an empty stderr, one
    run in three of test_a_pipe_in_a_fork_of_every_kind). A high descriptor number stands for
    it: closed, and not taken by the files run_forked opens."""
    import os
    rfd, wfd = os.pipe()
    gone = os.dup2(wfd, 987)
    os.close(gone)
    os.close(wfd)
    res = run_forked(lambda: 0, stdin_fd=rfd, close_fds=[gone])
    os.close(rfd)
    assert (res.status, res.err) == (0, "")
