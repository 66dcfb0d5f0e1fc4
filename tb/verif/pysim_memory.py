"""Amaranth's Python simulator without the cost of write ports that write nothing.

Amaranth 0.5's Python simulator calls every memory write port's ``write(addr, data, en)``
on every clock edge of its domain, whatever ``en`` is. With ``en`` = 0 the call still queues
the address, marks the memory as changed, runs every process waiting on it and, with a VCD
writer, re-evaluates and re-writes that row's fields. The PSO tuner's particle RAM
(``PsoTuner.state_memory``, 14 fields a row) is written once per evaluation but "written"
every cycle: in the demo's runs that was about a fifth of the wall time (cProfile: 8.5 of
40 s in ``_VCDWriter.update_memory``), all of it for rows that did not change.

:func:`skip_empty_writes` makes a write whose mask is 0 return at once. Nothing observable
changes: such a write leaves the row as it is, the processes it woke would compute what they
had, and the VCD writer would write no value (it writes changes only); the bridge's records
and VCDs are compared with and without it in ``tests/test_pysim_memory.py``, and
``benchmarks/bench_pysim_memory.py`` measures the gain side by side.

The patch touches a private class of ``amaranth.sim.pysim``; it is applied only when that
class has the method this module expects (Amaranth >= 0.5.4, < 0.6, as ``pyproject.toml``
pins), else the simulator is left alone and :func:`skip_empty_writes` returns False.
"""

import inspect

__all__ = ["skip_empty_writes", "empty_writes_skipped"]

_PATCHED = "_swarmpid_skips_empty_writes"


def _memory_state_class():
    try:
        from amaranth.sim import pysim
    except ImportError:                 # pragma: no cover - amaranth is a dependency
        return None
    cls = getattr(pysim, "_PyMemoryState", None)
    write = getattr(cls, "write", None)
    write = getattr(write, _PATCHED, write)        # the simulator's own, under the patch
    if write is None or list(inspect.signature(write).parameters) != [
            "self", "addr", "value", "mask"]:
        return None
    return cls


def skip_empty_writes(enable=True):
    """Make (``enable``) or unmake the Python simulator's zero-mask memory writes no-ops.

    Idempotent. Returns whether the patch is in place afterwards.

    >>> skip_empty_writes()
    True
    >>> empty_writes_skipped()
    True
    """
    cls = _memory_state_class()
    if cls is None:
        return False
    current = cls.write
    original = getattr(current, _PATCHED, None)
    if enable and original is None:
        def write(self, addr, value, mask=None, _write=current):
            if mask == 0:           # a disabled port: nothing is written
                return
            _write(self, addr, value, mask)
        setattr(write, _PATCHED, current)
        cls.write = write
    elif not enable and original is not None:
        cls.write = original
    return empty_writes_skipped()


def empty_writes_skipped():
    """Whether :func:`skip_empty_writes` is in effect."""
    cls = _memory_state_class()
    return cls is not None and getattr(cls.write, _PATCHED, None) is not None
