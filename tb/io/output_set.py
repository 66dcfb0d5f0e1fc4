"""Whole-run output sets: a run's files in ``--out`` are replaced together, or not at all.

A run of ``scenario``, ``demo`` or ``sweep`` writes a *set* of files into its output folder
``OUT`` (``overload.vcd``, ``overload.gtkw`` and ``overload.json``; the demo's VCDs, GTKWave
files, figures and ``summary.json``; a sweep study's CSVs and plot). An interrupted or failed
run leaves the previous complete set byte for byte; a finished run leaves the new set complete.
What this takes lives in the hidden folder ``OUT/.swarmpid``:

``lock``
    Held (:func:`fcntl.flock`, exclusive) by the one run that writes into ``OUT``: a second
    run is refused with :class:`OutputBusy`. The OS releases the lock when the process ends,
    however it ends (SIGKILL included), so a dead run never blocks the next one.
``run-<pid>-<random>/``
    The staging folder of the run holding the lock: ``new/`` holds the set being built,
    ``work/`` the run's temporary files (the digital and analog VCDs before their merge,
    ``.part`` files). A run's temporaries never go to the system temp folder. A staging folder
    found by a run that has just taken the lock belongs to a run that died (it holds no lock),
    and is removed.
``commit/``
    Present only while a set is moved into place: the commit journal (below).
``sets.json``
    The last commit's plan (below), whose ``sets`` are, for each set key (``demo``, a
    scenario's name, ``sweep_<study>``), the names that key's last commit wrote, so that a
    file the new set no longer has (a figure not drawn this time) goes with the old set
    instead of staying beside the new one.

The commit (:meth:`OutputSet.commit`):

1. every file of the set is complete in ``new/`` and flushed to disk (``fsync``), and
   ``new/.commit.json`` says which names to move into ``OUT``, which names of the old set to
   remove, and the ``sets.json`` after the commit;
2. ``new/`` is renamed to ``commit/``: **the commit point**, one atomic rename;
3. each file is moved from ``commit/`` onto its name in ``OUT`` (:func:`os.replace`), the old
   set's leftovers are removed, ``commit/.commit.json`` replaces ``sets.json``, and
   ``commit/`` is removed.

Step 3 needs nothing but what ``commit/`` holds and is idempotent; it runs with SIGINT,
SIGTERM and SIGHUP deferred (a signal arriving then takes effect right after it), so only
SIGKILL or a power loss can stop it half-way, and then the next run into ``OUT`` finishes it
(rolls forward) before anything else. So whatever the crash point, ``OUT`` holds the old
complete set (no ``commit/``: step 2 never happened) or the new complete set (``commit/``
pending counts as done: finishing it needs no data from the dead run).

Other files in ``OUT`` (other scenarios' sets, the user's own) are never touched. A symbolic
link in ``OUT`` named like an output is replaced by a regular file; the file it pointed to is
left untouched.
"""

import contextlib
import fcntl
import json
import os
import shutil
import signal
import sys
import tempfile
import threading

from .legacy_temp import remove_legacy_temp_folders

__all__ = ["HIDDEN", "OutputBusy", "OutputSet", "OutputSetError"]

#: the hidden folder inside ``OUT``
HIDDEN = ".swarmpid"
_LOCK = "lock"
_SETS = "sets.json"
_JOURNAL = "commit"
_PLAN = ".commit.json"
_RUN_PREFIX = "run-"
#: the signals deferred while a commit moves files (the ones the CLI turns into exceptions)
_DEFERRED = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP")
                  if hasattr(signal, n))


#: termination signals received by this process (the CLI's handler appends them): a commit
#: after one is refused even if the handler's exception never reached the run
PENDING_SIGNALS = []


class SignalledBeforeCommit(KeyboardInterrupt):
    """A termination signal arrived before the commit point and its exception was lost."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


class OutputSetError(ValueError):
    """An output folder that cannot take a run's files (one-line message naming it)."""


class OutputBusy(OutputSetError):
    """Another process holds the output folder's lock."""


class OutputSet:
    """The output folder of one run: lock, staging, commit (module docstring).

    Use as a context manager::

        with OutputSet("waves", label="--out") as outs:
            outs.prepare(["a.vcd", "a.json"])     # before the work: targets writable
            write(outs.stage("a.vcd")); write(outs.stage("a.json"))   # temporaries: outs.work
            outs.commit({"a": ["a.vcd", "a.json"]})

    Entering takes the lock (:class:`OutputBusy` if another run holds it), finishes a commit a
    dead run left, and removes dead runs' staging folders; leaving removes this run's staging
    folder and releases the lock. Without :meth:`commit` nothing in the folder changes.

    Parameters
    ----------
    out : str or os.PathLike
        The output folder (created, with its parents, if missing).
    label : str
        How messages name it (``"--out waves"``).
    """

    def __init__(self, out, label="--out"):
        self.out = os.fspath(out)
        self.label = f"{label} {self.out}"
        self.hidden = os.path.join(self.out, HIDDEN)
        self._fd = None
        self.run_dir = self.new = self.work = None

    # -- entering and leaving ------------------------------------------------------------

    def __enter__(self):
        if os.path.exists(self.out) and not os.path.isdir(self.out):
            raise OutputSetError(f"{self.label}: exists and is not a folder")
        try:
            os.makedirs(self.hidden, exist_ok=True)
            fd = os.open(os.path.join(self.hidden, _LOCK), os.O_RDWR | os.O_CREAT | os.O_CLOEXEC,
                         0o666)
        except OSError as exc:
            raise self._unwritable(exc) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_pid(fd)
            os.close(fd)
            raise OutputBusy(f"{self.label}: another swarmpid run{holder} is writing into this "
                             f"folder; wait for it to end or give another folder") from None
        self._fd = fd
        try:
            # a signal arriving here waits for the end of the set-up, then unwinds through
            # the clean-up below (else a staging folder made by mkdtemp could be left)
            with _signals_deferred():
                os.ftruncate(fd, 0)
                os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
                _roll_forward(self.out, self.hidden)
                self._remove_stale()
                self.run_dir = tempfile.mkdtemp(prefix=f"{_RUN_PREFIX}{os.getpid()}-",
                                                dir=self.hidden)
                self.new = os.path.join(self.run_dir, "new")
                self.work = os.path.join(self.run_dir, "work")
                os.mkdir(self.new)
                os.mkdir(self.work)
        except OSError as exc:
            self._close()
            raise self._unwritable(exc) from None
        except BaseException:
            self._close()
            raise
        return self

    def _unwritable(self, exc):
        """The one-line error for an ``OSError`` on the way in, naming the deepest folder of
        the path that exists (where the write was refused)."""
        probe = os.path.abspath(self.out)
        while not os.path.isdir(probe) and os.path.dirname(probe) != probe:
            probe = os.path.dirname(probe)
        return OutputSetError(f"{self.label}: cannot write in {probe} ({exc.strerror or exc})")

    def __exit__(self, exc_type, exc, tb):
        committed = self.new is None and self.run_dir is not None
        self._close()
        if isinstance(exc, OSError) and exc.filename is None and exc.errno is not None \
                and not committed:
            # a failed write into the staging folder (ENOSPC, EDQUOT, EIO) names no file:
            # name the folder, and say that the previous outputs are still there
            raise OutputSetError(f"{self.label}: {exc.strerror or exc} while writing the "
                                 f"run's outputs; nothing in it was replaced") from None
        return False

    def _close(self):
        """Remove the staging folder and release the lock (signals wait until it is done)."""
        with _signals_deferred():
            if self._fd is not None:
                self._remove_stale()    # ours, and any a signal kept us from naming
                self.run_dir = None
                os.close(self._fd)      # releases the lock
                self._fd = None

    def _remove_stale(self):
        """Staging folders of dead runs (only the lock holder creates one, and we hold it)."""
        for entry in os.listdir(self.hidden):
            if entry.startswith(_RUN_PREFIX):
                shutil.rmtree(os.path.join(self.hidden, entry), ignore_errors=True)

    # -- while the run works -------------------------------------------------------------

    def prepare(self, names):
        """Check that each output name can be replaced, before any work; remove the ``.part``
        files an older version of the tool left for these names (``.NAME.*.part``) and the
        temporary folders versions before output sets left in the system temp folder
        (:mod:`tb.io.legacy_temp`; one line on stderr says so).

        Raises
        ------
        OutputSetError
            A name that is a folder in ``OUT`` (one line naming it).
        """
        names = list(names)
        for name in names:
            target = os.path.join(self.out, name)
            if os.path.isdir(target) and not os.path.islink(target):
                raise OutputSetError(f"{self.label}: {name} is a folder; the run would "
                                     f"replace it with its file")
        wanted = {f".{name}." for name in names}
        for entry in os.listdir(self.out):
            if entry.endswith(".part") and any(entry.startswith(w) for w in wanted):
                with contextlib.suppress(OSError):
                    os.unlink(os.path.join(self.out, entry))
        # and what versions before output sets left in the system temp folder
        removed, size = remove_legacy_temp_folders()
        if removed:
            print(f"removed {removed} temporary folder{'s' * (removed > 1)} "
                  f"({size / 1e6:.1f} MB of VCDs) an older swarmpid left in "
                  f"{tempfile.gettempdir()}", file=sys.stderr)

    def stage(self, name):
        """Where the run writes output ``name`` (inside the staging folder)."""
        return os.path.join(self.new, name)

    def final(self, name):
        """Where output ``name`` will be once committed."""
        return os.path.join(self.out, name)

    def commit(self, sets):
        """Move the staged files into ``OUT`` as one set (module docstring, steps 1-3).

        Parameters
        ----------
        sets : mapping of str to iterable of str
            Set key -> the names of its files; together exactly the files staged.
        """
        names = {}
        for key, files in sets.items():
            for name in files:
                names[name] = key
        staged = {e for e in os.listdir(self.new) if not e.endswith(".part")}
        if staged != set(names):
            raise RuntimeError(f"OutputSet.commit: staged {sorted(staged)}, listed "
                               f"{sorted(names)}")
        old = _read_sets(self.hidden)
        remove = sorted({n for key in sets for n in old.get(key, ())} - set(names))
        after = {k: [n for n in v if n not in names] for k, v in old.items() if k not in sets}
        after = {k: v for k, v in after.items() if v}
        after.update({key: sorted(files) for key, files in sets.items()})
        for name in names:
            _fsync_path(self.stage(name))
        with open(os.path.join(self.new, _PLAN), "w") as f:
            json.dump({"move": sorted(names), "remove": remove, "sets": after}, f)
            f.flush()
            os.fsync(f.fileno())
        _fsync_path(self.new)
        journal = os.path.join(self.hidden, _JOURNAL)
        with _signals_deferred():
            if PENDING_SIGNALS:
                # a termination signal whose exception something swallowed (raised inside a
                # __del__ or a weakref callback, where Python only prints it): not committed
                raise SignalledBeforeCommit(PENDING_SIGNALS[-1])
            os.rename(self.new, journal)                 # the commit point
            self.new = None
            _fsync_path(self.hidden)
            _roll_forward(self.out, self.hidden)


def _roll_forward(out, hidden):
    """Finish a commit whose journal ``hidden/commit`` exists (idempotent; step 3)."""
    journal = os.path.join(hidden, _JOURNAL)
    if not os.path.isdir(journal):
        return
    plan_path = os.path.join(journal, _PLAN)
    if os.path.exists(plan_path):
        with open(plan_path) as f:
            plan = json.load(f)
        for name in plan["move"]:
            src = os.path.join(journal, name)
            if os.path.lexists(src):
                os.replace(src, os.path.join(out, name))
        for name in plan["remove"]:
            with contextlib.suppress(FileNotFoundError, IsADirectoryError):
                os.unlink(os.path.join(out, name))
        _fsync_path(out)
        os.replace(plan_path, os.path.join(hidden, _SETS))
    shutil.rmtree(journal, ignore_errors=True)


def _read_sets(hidden):
    try:
        with open(os.path.join(hidden, _SETS)) as f:
            data = json.load(f)
    except (OSError, ValueError):
        return {}
    sets = data.get("sets") if isinstance(data, dict) else None
    return {k: list(v) for k, v in sets.items()} if isinstance(sets, dict) else {}


def _read_pid(fd):
    try:
        text = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
    except OSError:
        return ""
    return f" (pid {text})" if text.isdigit() else ""


def _fsync_path(path):
    """Flush a file's or a folder's entries to disk (best effort: some file systems refuse)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextlib.contextmanager
def _signals_deferred():
    """SIGINT, SIGTERM and SIGHUP wait until the block ends, then take effect (the handler
    that was installed runs). Only the main thread installs handlers; elsewhere a no-op."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending = []

    def hold(signum, frame):
        pending.append(signum)

    previous = {}
    for sig in _DEFERRED:
        old = signal.getsignal(sig)
        if old is not None:             # None: a handler not installed from Python; leave it
            previous[sig] = signal.signal(sig, hold)
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
        if pending:
            signal.raise_signal(pending[0])
