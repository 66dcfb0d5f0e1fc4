"""Writing a command's output to standard output, so that a failed write names it.

``swarmpid verilog > /dev/full`` failed with ``[Errno 28] No space left on device`` and no
word of *where*: an ``OSError`` from a write on a stream carries no file name. The commands
that print their result (``verilog``, ``spice``, ``waves``) write it through
:func:`write_stdout`, which says ``standard output``.
"""

import sys

__all__ = ["write_stdout", "STDOUT_NAME"]

#: The name a failed write on standard output is reported with.
STDOUT_NAME = "standard output"


def write_stdout(*texts):
    """Write ``texts`` to ``sys.stdout`` and flush it.

    Raises
    ------
    BrokenPipeError
        As it comes (the reader went away: ``swarmpid waves ... | head``; not an error).
    OSError
        Any other failed write, with :data:`STDOUT_NAME` as its file name.
    """
    try:
        for text in texts:
            sys.stdout.write(text)
        sys.stdout.flush()
    except BrokenPipeError:
        raise
    except OSError as exc:
        if exc.filename is not None:
            raise
        raise type(exc)(exc.errno, exc.strerror, STDOUT_NAME) from None
