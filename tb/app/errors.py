"""The one exception of the application layer.

It lives in its own module, below :mod:`tb.app.cli` and every command, so that the commands can
raise it without importing the CLI that imports them.
"""

__all__ = ["UsageError"]


class UsageError(Exception):
    """A mistake in what the user asked for: reported as one line, exit status 2.

    :func:`tb.app.cli.main` prints ``"<prog>: error: <message>"`` on stderr and returns 2; no
    traceback is shown (set ``SWARMPID_DEBUG=1`` to see one).
    """
