"""Open a file, pipe or FIFO once as text, gunzipped when it is gzip (for the VCD reader).

A pipe (``cat f.vcd | swarmpid waves /dev/stdin``) or a FIFO cannot be opened twice or seeked
back, so the gzip probe reads its first two bytes and puts them back in front of the stream.
"""

import gzip
import io

__all__ = ["open_text"]


class _Rewound(io.RawIOBase):
    """A stream that cannot seek (a pipe, a FIFO) with the bytes already read from it put back
    in front, so that probing for gzip's magic number consumes nothing."""

    def __init__(self, head, stream):
        self._head, self._stream = head, stream

    def readable(self):
        return True

    def readinto(self, buffer):
        if self._head:
            n = min(len(buffer), len(self._head))
            buffer[:n] = self._head[:n]
            self._head = self._head[n:]
            return n
        data = self._stream.read1(len(buffer))
        buffer[:len(data)] = data
        return len(data)

    def close(self):
        try:
            self._stream.close()
        finally:
            super().close()


def open_text(path):
    """Open ``path`` once (a pipe or FIFO cannot be opened twice) as UTF-8 text (undecodable
    bytes replaced), gunzipping it when it starts with gzip's magic number.

    Raises
    ------
    OSError
        When it cannot be opened (a FIFO waits for its writer, as ``cat`` does).
    """
    raw = open(path, "rb")     # noqa: SIM115 - closed with the returned stream
    try:
        head = raw.read(2)
        if raw.seekable():
            raw.seek(0)
            binary = raw
        else:
            binary = io.BufferedReader(_Rewound(head, raw))
        if head == b"\x1f\x8b":
            inner = binary
            binary = gzip.GzipFile(fileobj=inner, mode="rb")
            binary.myfileobj = inner        # so that closing the GzipFile closes the file
        return io.TextIOWrapper(binary, encoding="utf-8", errors="replace")
    except BaseException:
        raw.close()
        raise
