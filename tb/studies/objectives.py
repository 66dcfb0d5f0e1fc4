"""Named fitness objectives: what the chip counts, and over which experiments (issue 20).

An objective is three settings of :class:`tb.bridge.evaluation.Evaluator`: the error weight
``beta_shift`` (the accumulator's left shift), ``late_weights`` (the window's second half
counted 2x, its last quarter 4x) and ``small_step`` (a second step experiment of that fraction
of the step, its fitness added). Names (``benchmarks/bench_objective.py`` measures them):

``paper``
    The paper's ``F = err + ovs``, one experiment.
``b<k>``
    ``beta_shift = k``.
``late<k>``
    Late weights, ``beta_shift = k``.
``small<k>``, ``tiny<k>``
    A second experiment at 1/5 (``tiny``: 1/20) of the step, ``beta_shift = k``.
``small-late<k>``, ``tiny-late<k>``
    Both.
``<small or tiny name>-x<g>``
    A third experiment: the small step again with the error's gain at the PID block's input
    times ``g`` (2, 3 or 4; one switched resistor in the input stage), its fitness added
    (``stress_gain``): codes without gain margin pay for it. E.g. ``small-late3-x2``. In the
    replica model, the live loop, the bridge and the RTL (``SwarmPidCore(stress_step=True)``).

:data:`CHOSEN` is the objective chosen on the plant family's FIT half (largest sum of the four
goals' pass fractions, ``bench_objective.py``) among those the RTL and the live loop run; it is
not the default, which stays the paper's. ``small-late3-x2`` wins on FIT by a hair over
``small-late3`` (3.42 against 3.38: more robust, higher IAE); since the stress experiment is in
the RTL and the live loop too, it is the chosen one (before, among the objectives they ran,
``small-late3`` was).

Examples
--------
>>> parse_objective("small-late3")
{'beta_shift': 3, 'late_weights': True, 'small_step': 0.2}
>>> parse_objective("paper")
{'beta_shift': 0, 'late_weights': False, 'small_step': None}
>>> parse_objective("small-late3-x2")
{'beta_shift': 3, 'late_weights': True, 'small_step': 0.2, 'stress_gain': 2.0}
"""

import re

__all__ = ["parse_objective", "objective_names", "SMALL_STEPS", "CHOSEN", "experiments_of"]

#: The second experiment's step, as a fraction of the channel's step, by name.
SMALL_STEPS = {"small": 0.2, "tiny": 0.05}
#: The objective chosen on the FIT half of the plant family (issue 20).
CHOSEN = "small-late3-x2"
_KINDS = ("b", "late", "small", "tiny", "small-late", "tiny-late")
_NAME = re.compile(r"^(b|late|small|tiny|small-late|tiny-late)(\d{1,2})(?:-x([234]))?$")


def objective_names(max_shift=4):
    """Every name of the grammar with shifts ``0..max_shift`` (``b0`` is ``paper``)."""
    return ("paper",) + tuple(f"{k}{n}" for k in _KINDS for n in range(max_shift + 1)
                              if (k, n) != ("b", 0))


def parse_objective(name):
    """The Evaluator settings of an objective name (module docstring).

    Raises
    ------
    ValueError
        ``"unknown objective 'x': paper, b<k>, late<k>, small<k>, tiny<k>, small-late<k> or
        tiny-late<k> (k = 0..16), the small/tiny ones with -x2, -x3 or -x4"``.
    """
    if name == "paper":
        return {"beta_shift": 0, "late_weights": False, "small_step": None}
    m = _NAME.match(name) if isinstance(name, str) else None
    base = None if m is None else m.group(1).replace("-late", "")
    if m is None or int(m.group(2)) > 16 or (m.group(3) and base not in SMALL_STEPS):
        raise ValueError(f"unknown objective {name!r}: paper, b<k>, late<k>, small<k>, "
                         f"tiny<k>, small-late<k> or tiny-late<k> (k = 0..16), the small/tiny "
                         f"ones with -x2, -x3 or -x4")
    kind, k = m.group(1), int(m.group(2))
    out = {"beta_shift": k, "late_weights": kind.endswith("late"),
           "small_step": SMALL_STEPS.get(base)}
    if m.group(3):
        out["stress_gain"] = float(m.group(3))
    return out


def experiments_of(name):
    """Plant experiments per candidate evaluation of an objective (1, 2 or 3)."""
    o = parse_objective(name)
    return 1 + (o["small_step"] is not None) + ("stress_gain" in o)
