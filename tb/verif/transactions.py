"""Transactions: what monitors see, as plain records that compare across simulators.

A :class:`Transaction` is one observed event of the design under test: an allocator grant, a
control-box state change, a gain load, a tuner start or result, a fault. It carries the clock
cycle it was seen in (cycle 0 is the first cycle of the testbench, after reset), the monitor
that saw it (``source``), what happened (``kind``) and the details (``fields``).

Field values are normalised to JSON types (``int``, ``str``, ``None``, lists of those), so a
transaction stream survives the trip from a cocotb simulator process to pytest unchanged and two
streams compare with ``==``. :func:`assert_same_stream` compares two streams and names the first
transaction where they differ.
"""

import enum
import json
from dataclasses import dataclass, field

__all__ = ["Transaction", "StreamMismatch", "first_difference", "assert_same_stream",
           "dumps", "loads", "TransactionLog", "normalise"]


def normalise(value):
    """Map ``value`` to the JSON-compatible form stored in :attr:`Transaction.fields`.

    ``bool`` becomes ``int`` (a 1-bit port reads as 0/1 on every backend, a Python comparison
    gives ``True``: both must compare equal), enum members become their names (cocotb and
    Amaranth give the raw code, models give ``BlockState`` members), tuples become lists.

    Raises
    ------
    TypeError
        For a value with no JSON form (a float would not survive bit-exact comparison either,
        so it is rejected rather than rounded).
    """
    if isinstance(value, bool):
        return int(value)
    if isinstance(value, enum.Enum):
        return value.name
    if value is None or isinstance(value, (int, str)):
        return value
    if isinstance(value, (list, tuple)):
        return [normalise(v) for v in value]
    raise TypeError(f"Transaction field values must be int, str, None or lists of them, "
                    f"not {value!r}")


@dataclass(frozen=True)
class Transaction:
    """One observed event.

    Parameters
    ----------
    cycle : int
        Clock cycle of the testbench in which the monitor saw the event (cycle 0 is the first
        cycle after reset; ``SimBackend.cycle`` at the time of sampling).
    source : str
        The monitor that emitted it (``"alloc"``, ``"ctrl"``, ``"gains"``, ``"store"``,
        ``"tuner"``, ``"fault"``...).
    kind : str
        What happened (``"grant"``, ``"release"``, ``"state"``, ``"load"``, ``"start"``...).
    fields : dict
        Details; values are normalised with :func:`normalise`. Equality ignores key order.

    Examples
    --------
    >>> t = Transaction(7, "alloc", "grant", {"block": 0, "channel": 1})
    >>> str(t)
    '@7 alloc.grant block=0 channel=1'
    >>> Transaction.from_json(t.to_json()) == t
    True
    """

    cycle: int
    source: str
    kind: str
    fields: dict = field(default_factory=dict)

    def __post_init__(self):
        if isinstance(self.cycle, bool) or not isinstance(self.cycle, int):
            raise TypeError(f"Transaction cycle must be an int, not {self.cycle!r}")
        # frozen dataclass: normalise through object.__setattr__ (the copy also keeps callers
        # from mutating a recorded transaction through the dict they passed in)
        object.__setattr__(self, "fields", {str(k): normalise(v)
                                            for k, v in dict(self.fields).items()})

    def __hash__(self):
        return hash((self.cycle, self.source, self.kind,
                     json.dumps(self.fields, sort_keys=True)))

    def __str__(self):
        details = " ".join(f"{k}={v}" for k, v in self.fields.items())
        return f"@{self.cycle} {self.source}.{self.kind}" + (f" {details}" if details else "")

    def get(self, key, default=None):
        """``fields[key]`` or ``default``."""
        return self.fields.get(key, default)

    def to_json(self):
        """A JSON-serialisable dict."""
        return {"cycle": self.cycle, "source": self.source, "kind": self.kind,
                "fields": dict(self.fields)}

    @classmethod
    def from_json(cls, obj):
        """Inverse of :meth:`to_json`."""
        return cls(obj["cycle"], obj["source"], obj["kind"], obj.get("fields", {}))


def dumps(transactions):
    """Serialise a transaction list to a JSON string."""
    return json.dumps([t.to_json() for t in transactions])


def loads(text):
    """Inverse of :func:`dumps`."""
    return [Transaction.from_json(o) for o in json.loads(text)]


def first_difference(expected, actual):
    """Index of the first transaction where the streams differ, or ``None`` if equal.

    A stream that is a strict prefix of the other differs at the index where it ends.
    """
    for i, (a, b) in enumerate(zip(expected, actual)):
        if a != b:
            return i
    if len(expected) != len(actual):
        return min(len(expected), len(actual))
    return None


class StreamMismatch(AssertionError):
    """Two transaction streams differ; the message names the first differing transaction.

    Attributes
    ----------
    index : int
        Position of the first difference.
    expected, actual : Transaction or None
        The transactions at that position (``None`` where a stream has ended).
    """

    def __init__(self, message, index, expected, actual):
        super().__init__(message)
        self.index, self.expected, self.actual = index, expected, actual


def assert_same_stream(expected, actual, expected_name="expected", actual_name="actual",
                       context=3):
    """Raise :class:`StreamMismatch` unless the two streams are equal.

    The message names the first differing transaction of each stream, with ``context``
    transactions before it (which both streams share) so the reader sees where it happened.

    Parameters
    ----------
    expected, actual : sequence of Transaction
    expected_name, actual_name : str
        What to call the streams in the message (``"amaranth"``, ``"icarus"``...).
    context : int
        Equal transactions to show before the difference.
    """
    expected, actual = list(expected), list(actual)
    i = first_difference(expected, actual)
    if i is None:
        return
    e = expected[i] if i < len(expected) else None
    a = actual[i] if i < len(actual) else None
    width = max(len(expected_name), len(actual_name))
    lines = [f"transaction streams differ at #{i} "
             f"({expected_name}: {len(expected)} transactions, "
             f"{actual_name}: {len(actual)}):",
             f"  {expected_name:>{width}}: {e if e is not None else '<end of stream>'}",
             f"  {actual_name:>{width}}: {a if a is not None else '<end of stream>'}"]
    if context and i:
        lines.append("  after:")
        lines.extend(f"    #{k} {expected[k]}" for k in range(max(0, i - context), i))
    raise StreamMismatch("\n".join(lines), i, e, a)


class TransactionLog(list):
    """The list monitors append to; subscribers (checkers) see every transaction as it comes.

    A subscriber that raises stops the testbench at the offending transaction, which is the
    point: an invariant violation is reported in the cycle it happens, with the stream so far.
    """

    def __init__(self, iterable=()):
        super().__init__(iterable)
        self._subscribers = []

    def subscribe(self, callback):
        """Call ``callback(transaction)`` for every transaction emitted from now on."""
        self._subscribers.append(callback)
        return callback

    def emit(self, transaction):
        """Append ``transaction`` and hand it to the subscribers."""
        self.append(transaction)
        for cb in self._subscribers:
            cb(transaction)
        return transaction
