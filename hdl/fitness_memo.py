"""Fitness memo: a direct-mapped memory of the fitness of codes already tried in this tune.

In hardware every PSO evaluation is a plant experiment, so an experiment repeated on a code that
was already measured is tuning time thrown away: a particle that lands on a code it or another
particle tried before gets the same answer from a repeatable (replica) experiment. The memo keeps
``(codes -> fitness)`` for the current tune so the tuner can answer such a candidate from memory
in the time of one RAM read. With ``index_bits = 3 * gain_bits`` it holds every code (4096 entries
at the paper's B = 4, 68 kbit) and plant experiments equal *distinct* codes; with fewer index bits
it is a cache (entries that collide overwrite each other), smaller and less effective.

Organisation
------------
The key is the codes concatenated, ``key = kp << 2B | ki << B | kd`` (``3B`` bits). With
``k = index_bits``::

    index = (key ^ (key >> k)) & (2**k - 1)      # XOR fold: neighbouring codes spread out
    tag   = key >> k                             # 3B - k bits (none for a full memo)

and one word ``{valid, tag, fitness}`` per index. ``(index, tag)`` determines ``key``, so a hit is
exact. The fold matters for a small memo: without it the index would be the low bits (Kd and part
of Ki) and a swarm converging along Kp would keep evicting itself.

Timing
------
The RAM is read every cycle at the address of the codes on ``kp/ki/kd``; ``hit`` and
``hit_fitness`` in the next cycle answer for those codes. ``write`` stores ``write_fitness`` for the
codes on ``kp/ki/kd`` in the same cycle (seen by lookups from the next cycle on). ``clear`` starts a
sweep that writes every word invalid, one per cycle: ``clearing`` is high for the ``2**k`` cycles
after the ``clear`` cycle; ``write`` is ignored and ``hit`` is 0 while it is high and in the
cycle after (a lookup made in the sweep's last cycle reads its word before the sweep clears it). The tuner starts
the sweep at ``start`` so that it overlaps the baseline experiment. Reset leaves the contents as
they are (a real RAM powers up with garbage): only a sweep makes them valid.
"""

from amaranth.hdl import MemoryData, Module, Signal, unsigned
from amaranth.lib import data, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from .validation import check_int

__all__ = ["FitnessMemo", "FitnessMemoModel", "MAX_MEMO_BITS", "memo_index_tag",
           "memo_max_bits"]

#: Largest index width (64 K entries): beyond it the memo stops being a sensible on-chip RAM.
MAX_MEMO_BITS = 16


def memo_max_bits(gain_bits):
    """Largest useful ``index_bits`` for B-bit gains: ``min(3 B, MAX_MEMO_BITS)``."""
    return min(3 * gain_bits, MAX_MEMO_BITS)


def memo_index_tag(codes, gain_bits, index_bits):
    """``(index, tag)`` of ``codes = (kp, ki, kd)`` (see the module docstring).

    >>> memo_index_tag((1, 2, 3), 4, 12)          # a full memo: the index is the key, no tag
    (291, 0)
    >>> memo_index_tag((1, 2, 3), 4, 8)
    (33, 1)
    """
    B, k = gain_bits, index_bits
    key = (codes[0] << 2 * B) | (codes[1] << B) | codes[2]
    return (key ^ (key >> k)) & ((1 << k) - 1), key >> k


def _check(owner, gain_bits, index_bits, fitness_bits):
    gain_bits = check_int(owner, "gain_bits", gain_bits, 2, 8)
    index_bits = check_int(owner, "index_bits", index_bits, 1, memo_max_bits(gain_bits))
    fitness_bits = check_int(owner, "fitness_bits", fitness_bits, 1, 32)
    return gain_bits, index_bits, fitness_bits


class FitnessMemoModel:
    """Cycle-exact model of :class:`FitnessMemo`, with a transaction-level API beside it.

    Parameters
    ----------
    gain_bits, index_bits, fitness_bits
        As :class:`FitnessMemo`.

    Examples
    --------
    >>> memo = FitnessMemoModel(gain_bits=4, index_bits=12)
    >>> memo.clear()
    >>> memo.store((1, 2, 3), 17)
    >>> memo.lookup((1, 2, 3)), memo.lookup((3, 2, 1))
    (17, None)
    """

    def __init__(self, *, gain_bits=4, index_bits=12, fitness_bits=16):
        self.gain_bits, self.index_bits, self.fitness_bits = _check(
            "FitnessMemoModel", gain_bits, index_bits, fitness_bits)
        self.depth = 1 << self.index_bits
        # None = a word never written (power-up garbage in hardware; here: it never hits, which
        # only matters before the first sweep, when the tuner does not look).
        self.words = [None] * self.depth
        self._sweep = 0             # words left to clear
        self._read = None           # (index, tag, word, clearing) of the previous cycle

    # -- transaction level (what the tuner relies on)
    def clear(self):
        """Invalidate every entry at once (the end state of a sweep)."""
        self.words = [(0, 0, 0)] * self.depth
        self._sweep = 0

    def lookup(self, codes):
        """The stored fitness of ``codes``, or None."""
        index, tag = memo_index_tag(codes, self.gain_bits, self.index_bits)
        word = self.words[index]
        if word is not None and word[0] and word[1] == tag:
            return word[2]
        return None

    def store(self, codes, fitness):
        """Remember ``fitness`` for ``codes`` (evicting whatever shared the index)."""
        index, tag = memo_index_tag(codes, self.gain_bits, self.index_bits)
        self.words[index] = (1, tag, fitness & ((1 << self.fitness_bits) - 1))

    # -- cycle level (what the RTL does, one call per clock edge)
    @property
    def clearing(self):
        return self._sweep > 0

    def cycle(self, codes, *, write=False, write_fitness=0, clear=False):
        """Outputs during this cycle, then advance one clock edge.

        Returns
        -------
        (hit, hit_fitness, clearing) : (int, int, int)
            ``hit_fitness`` is the addressed word's fitness field whether or not it hits
            (0 for a word never written).
        """
        hit, fit = 0, 0
        if self._read is not None:
            index, tag, word, read_clearing = self._read
            if word is not None:
                fit = word[2]
                hit = int(bool(word[0]) and word[1] == tag and not self.clearing
                          and not read_clearing)
        clearing = int(self.clearing)
        index, tag = memo_index_tag(codes, self.gain_bits, self.index_bits)
        # The read port samples the RAM before this edge's write lands (not transparent).
        self._read = (index, tag, self.words[index], self.clearing)
        if self.clearing:
            self.words[self.depth - self._sweep] = (0, 0, 0)
            self._sweep -= 1
        elif write:
            self.store(codes, write_fitness)
        if clear:
            self._sweep = self.depth
        return hit, fit, clearing


class FitnessMemo(wiring.Component):
    """Direct-mapped fitness memo of one tune (see the module docstring).

    Parameters
    ----------
    gain_bits : int
        Bits per gain code B, 2..8.
    index_bits : int
        k, 1..``min(3 B, 16)``: the memo has ``2**k`` entries; ``3 B`` holds every code.
    fitness_bits : int
        Width of the stored fitness, 1..32.

    Attributes
    ----------
    kp, ki, kd : In(gain_bits)
        The codes to look up, and to store with ``write``.
    write : In(1)
        Store ``write_fitness`` for ``kp/ki/kd`` at this edge (ignored while ``clearing``).
    write_fitness : In(fitness_bits)
    clear : In(1)
        Start the invalidation sweep (``2**k`` cycles).
    hit : Out(1)
        The codes presented in the previous cycle are stored (0 while ``clearing``).
    hit_fitness : Out(fitness_bits)
        Their fitness when ``hit``.
    clearing : Out(1)
        The sweep is running.
    memory : amaranth.hdl.MemoryData
        The RAM (``2**k`` words of :attr:`word_layout`), for test benches.
    word_layout : amaranth.lib.data.StructLayout
        ``valid`` (1), ``tag`` (``3 B - k``, at least 1 bit wide), ``fitness``.

    Raises
    ------
    TypeError, ValueError
        ``"FitnessMemo index_bits must be an integer in 1..12, not 13"`` and the like.
    """

    def __init__(self, *, gain_bits=4, index_bits=12, fitness_bits=16):
        self.gain_bits, self.index_bits, self.fitness_bits = _check(
            "FitnessMemo", gain_bits, index_bits, fitness_bits)
        B, k, fb = self.gain_bits, self.index_bits, self.fitness_bits
        super().__init__({
            "kp": In(B), "ki": In(B), "kd": In(B),
            "write": In(1),
            "write_fitness": In(fb),
            "clear": In(1),
            "hit": Out(1),
            "hit_fitness": Out(fb),
            "clearing": Out(1),
        })
        # A zero-width tag field would be fine for Amaranth but not for every RAM inference
        # path; one constant-0 bit costs 1/18 of the RAM and keeps the layout uniform.
        self.tag_bits = max(3 * B - k, 1)
        self.word_layout = data.StructLayout({
            "valid": unsigned(1),
            "tag": unsigned(self.tag_bits),
            "fitness": unsigned(fb),
        })
        self.depth = 1 << k
        self.memory = MemoryData(shape=self.word_layout, depth=self.depth, init=[])

    def model(self):
        """A fresh :class:`FitnessMemoModel` with these parameters."""
        return FitnessMemoModel(gain_bits=self.gain_bits, index_bits=self.index_bits,
                                fitness_bits=self.fitness_bits)

    def elaborate(self, platform):
        B, k = self.gain_bits, self.index_bits
        m = Module()
        m.submodules.ram = ram = Memory(data=self.memory)
        rd = ram.read_port()
        wr = ram.write_port()

        key = Signal(3 * B)
        index = Signal(k)
        tag = Signal(self.tag_bits)
        m.d.comb += key.eq(self.kd | (self.ki << B) | (self.kp << 2 * B))
        if 3 * B > k:
            m.d.comb += [index.eq(key[:k] ^ key[k:]), tag.eq(key[k:])]
        else:
            m.d.comb += index.eq(key)

        tag_r = Signal(self.tag_bits)
        sweep = Signal(range(self.depth + 1))
        clearing = Signal()
        clearing_r = Signal()          # the read in flight was made while clearing
        m.d.comb += clearing.eq(sweep != 0)
        m.d.sync += [tag_r.eq(tag), clearing_r.eq(clearing)]

        m.d.comb += [
            rd.addr.eq(index),
            self.clearing.eq(clearing),
            self.hit.eq(rd.data.valid & (rd.data.tag == tag_r) & ~clearing & ~clearing_r),
            self.hit_fitness.eq(rd.data.fitness),
        ]
        with m.If(clearing):
            # Words are cleared in address order: depth - sweep is 0 .. depth - 1.
            m.d.comb += [wr.addr.eq(self.depth - sweep), wr.data.eq(0), wr.en.eq(1)]
            m.d.sync += sweep.eq(sweep - 1)
        with m.Else():
            m.d.comb += [wr.addr.eq(index), wr.en.eq(self.write)]
            m.d.comb += [wr.data.valid.eq(1), wr.data.tag.eq(tag),
                         wr.data.fitness.eq(self.write_fitness)]
        with m.If(self.clear):
            m.d.sync += sweep.eq(self.depth)
        return m
