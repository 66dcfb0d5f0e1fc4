"""Atomic output files: a failed or interrupted run never leaves a truncated file behind.

Everything the tool writes (Verilog, VCD, PNG, CSV, JSON) goes to a temporary file in the target's
own folder and is moved over the target with :func:`os.replace` only once it is complete, so a good
earlier file is either kept whole or replaced whole. The temporary's name carries the writer's
process id (``.NAME.PID.XXXX.part``): a run killed with SIGKILL cannot remove its own, so the next
write of ``NAME`` removes those of processes that no longer exist.
"""

import contextlib
import os
import tempfile

__all__ = ["atomic_write", "atomic_path", "remove_stale_parts"]


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary path next to ``path``; move it onto ``path`` when the block succeeds.

    For writers that want a file name (matplotlib's ``savefig``, pyvcd, external tools).
    On an exception the temporary file is removed and ``path`` is untouched. A ``path`` that
    exists and is neither a regular file nor a folder (``/dev/null``, ``/dev/stdout``, a named
    pipe) is written directly: there is nothing to keep whole, and replacing it would turn a
    device into a regular file. Errors name ``path``, not the temporary.
    """
    path = os.fspath(path)
    if os.path.exists(path) and not (os.path.isfile(path) or os.path.isdir(path)):
        yield path
        return
    folder = os.path.dirname(os.path.abspath(path))
    base = os.path.basename(path)
    remove_stale_parts(folder, base)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{base}.{os.getpid()}.", suffix=".part", dir=folder)
    except OSError as exc:
        raise _naming(exc, path) from None
    os.close(fd)
    try:
        yield tmp
        # mkstemp creates the file 0600; an output file should follow the umask like any other.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and exc.filename == tmp:
            raise _naming(exc, path) from None
        raise


def remove_stale_parts(folder, base):
    """Remove ``folder``'s ``.BASE.PID.*.part`` temporaries whose process ``PID`` is gone.

    Returns the names removed. A temporary of a live process (a concurrent writer) is kept, and
    so is any file that does not follow the pattern.
    """
    prefix, removed = f".{base}.", []
    try:
        names = os.listdir(folder)
    except OSError:
        return removed
    for name in names:
        if not (name.startswith(prefix) and name.endswith(".part")):
            continue
        pid = name[len(prefix):].split(".", 1)[0]
        if not pid.isdigit() or _alive(int(pid)):
            continue
        with contextlib.suppress(OSError):
            os.unlink(os.path.join(folder, name))
            removed.append(name)
    return removed


def _alive(pid):
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True     # another user's process, or not a pid: leave the file alone
    return True


def _naming(exc, path):
    """``exc`` (an OSError about the temporary file) about ``path`` instead."""
    return type(exc)(exc.errno, exc.strerror, path)


@contextlib.contextmanager
def atomic_write(path, mode="w", **kwargs):
    """Open a temporary file for writing; it replaces ``path`` when the block succeeds.

    >>> import os, tempfile
    >>> p = os.path.join(tempfile.mkdtemp(), "x.txt")
    >>> with atomic_write(p) as f:
    ...     _ = f.write("hello")
    >>> open(p).read()
    'hello'
    """
    with atomic_path(path) as tmp:
        with open(tmp, mode, **kwargs) as f:
            yield f
