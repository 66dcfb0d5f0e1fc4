"""Particle-swarm (PSO) gain tuner: synthesizable datapath, and its bit-exact reference model.

The tuner searches the three B-bit gain codes ``(Kp, Ki, Kd)`` of one channel. It never measures
anything itself: for each candidate it presents the codes on ``cand_kp/ki/kd``, pulses
``eval_start``, and waits for ``fitness_valid`` with a ``fitness`` (unsigned, lower is better)
from whatever runs the plant experiment (the :class:`~hdl.fitness_accumulator.FitnessAccumulator`
on the chip, a Python function in tests).

Algorithm (what the RTL does, and :class:`PsoTunerModel` replays bit for bit)
----------------------------------------------------------------------------
*Iteration 0.* Particle 0 is placed at the channel's current codes (``init_kp/ki/kd`` of the
tuner port) and is evaluated first: that evaluation is the *baseline* ("do no harm"). Particles
1..P-1 get uniform random codes. Every particle gets a random velocity. Every particle's personal
best is its first candidate; the global best starts as the baseline.

*Iterations 1..I-1*, particle by particle (P evaluations per iteration, so ``P * I`` nominal
evaluations in total: 2500 for the paper's 50 x 50), per dimension ``d``::

    v = sat(w*v + c1*R1*(pbest - x) + c2*R2*(gbest - x), -v_max, +v_max)
    x = sat(x + v, 0, 2**B - 1)

then the candidate ``round(x)`` is evaluated and compared: strictly lower fitness replaces the
personal best, and (at once: an *asynchronous* swarm, the next particle already sees it) strictly
lower than the global best replaces the global best. **Ties keep the older best.**
``pbest`` and ``gbest`` are the evaluated integer codes, not the continuous positions.

The result is the global best. ``improved`` is 1 only when its fitness is strictly lower than the
baseline's; otherwise the global best *is* the init codes (it only ever moves on a strict
improvement; only the local phase's ``local_ties`` moves it onto equal fitness), so the tuner
never recommends worse gains than the channel had.

Options that cut plant experiments (every evaluation is one in hardware):

- ``skip_unmoved``: a particle whose rounded code did not move is not evaluated again;
- ``memo_bits``: a :class:`~hdl.fitness_memo.FitnessMemo` answers a candidate whose codes were
  already measured in this tune (by any particle) from RAM; with a repeatable (replica) fitness
  the search is exactly the same, only the experiments change, and with a full memo
  (``memo_bits = 3 B``) experiments equal distinct codes. The memo is invalidated at ``start``,
  by a sweep that overlaps the baseline experiment;
- ``stall_iterations``: stop after that many iterations without a global-best improvement;
- ``eval_budget``: stop after that many experiments (a hard bound on the tuning time).

Local phase (global, then local)
--------------------------------
With ``local_dirs`` > 0 the swarm phase hands over to a pattern search around the global best
when it ends: after its last iteration, at a stall stop, or once ``swarm_budget`` experiments
are spent (a share of ``eval_budget``, which the local phase requires). The search keeps one
point ``g`` (the global best) and tries its neighbours ``g + s * D[k]``, ``D`` the first
``local_dirs`` of :data:`LOCAL_DIRECTIONS` (6: the axis directions, 18: and the face diagonals,
26: and the corners), in that order, starting at step size ``s = 1`` and direction ``k = 0``:

- a neighbour outside the code range is skipped (no evaluation, counts as a failure);
- a neighbour with a strictly lower fitness becomes ``g`` (and the global best); the same
  direction is tried again from there; at a step size above 1 the search returns to ``s = 1``,
  ``k = 0``. With ``local_ties``, a neighbour of *equal* fitness that took a plant experiment
  (not a memo answer) is moved onto as well, which walks the plateaus of a quantised fitness;
  a code answered from the memo was measured before, so the walk does not go back;
- otherwise (a failure) the next direction; after ``local_dirs`` failures in a row (a full scan
  of ``g``'s neighbours found nothing) the next step size, up to ``local_steps``; after that the
  tune ends, ``g`` a local optimum of the neighbourhood (no neighbour at steps
  ``1..local_steps`` better; with ``local_ties`` none equal and unmeasured either), unless the
  budget ended it first.

Every move costs one plant experiment (a memo answer can never be below the global best, which is
the least fitness measured), revisits are free with the memo, and the result is still never worse
than the baseline. With ``local_ties`` an unimproved tune may return other codes of the
baseline's fitness (``improved`` is 0 and the control box keeps the old codes). The local phase is
one more row of the records (:attr:`PsoResult.history`; the ``iteration`` output counts it) and
its slots count in ``evals_nominal``.

What it buys (``benchmarks/bench_generalise.py``, channels and the plant family's FIT half, 3
start codes, seeds 1..20): the ``field`` swarm alone hits the exact optimum in 0.77-0.78 of the
FIT-half tunes, with the local phase 0.93; 6 directions give 0.64-0.67, 18 give 0.89-0.91, strict
moves only 0.69-0.73, one step size 0.85: the quantised fitness has many +-1-code local optima
and plateaus, and diagonal valleys (Kp against Ki). Measured on a prototype and not built: a
stall restart (re-scatter the particles, keep the global best) lowered the FIT-half hit rate
(0.82-0.87 -> 0.56-0.75; re-scattering within 2 codes of the best 0.79-0.85); starting particle
0 at random codes too, with the baseline measured apart, made ``fast`` independent of the start
codes (motor 0.75 from each) but added nothing once the local phase ran (0.885 -> 0.89).

Fixed-point formats
-------------------
``F = frac_bits`` (default 8). One position LSB is ``2**-F`` code.

============  ==========================  =================================================
quantity      format                      notes
============  ==========================  =================================================
position x    unsigned Q(B).F             clamped to ``[0, (2**B - 1) * 2**F]``
velocity v    signed, ``B+F+1`` bits,     saturated to ``+-v_max_q``
              same LSB as x               (``v_max_q = round(v_max * 2**F)``)
w, c1, c2     unsigned Q3.8 (11 bits)     ``q = round(value * 256)``; w in [0, 2), c in [0, 4]
R1, R2        unsigned 0.8 (8 bits)       uniform in ``[0, 255/256]``, from the LFSR
codes         unsigned B bits             pbest, gbest, candidates
fitness       unsigned ``fitness_bits``
============  ==========================  =================================================

Every product goes through one shared multiplier and is rescaled by ``mulr(a, b) =
(a * b + 128) >> 8`` (round half up, i.e. towards +inf at exactly one half; ``>>`` is the
arithmetic shift, Python's and Amaranth's agree on signed values). Per dimension::

    t1 = mulr(mulr(R1, c1_q), (pbest << F) - x)
    t2 = mulr(mulr(R2, c2_q), (gbest << F) - x)
    t0 = mulr(v, w_q)
    v' = sat(t0 + t1 + t2, -v_max_q, v_max_q)
    x' = sat(x + v', 0, (2**B - 1) << F)
    code = (x' + 2**(F-1)) >> F        # round half up

The candidate code needs no saturation of its own: ``x' <= (2**B - 1) << F`` so the rounded code is
at most ``2**B - 1``. Nothing wraps: every sum that could leave its range is saturated.

Random numbers
--------------
One 16-bit :class:`~hdl.lfsr.Lfsr` (taps x^16+x^15+x^13+x^4+1) advances once per clock in the
particle-generation and update states only (never while waiting for a fitness, so the sequence
does not depend on the evaluation latency): 2 steps per dimension while generating, 6 while
updating. With ``s(k)`` the LFSR value ``k`` steps into a dimension's slot:

- initialisation (2 LFSR steps, 3 cycles per dimension): random code ``s(0) & (2**B - 1)``,
  velocity ``mulr(v_max_q, 2 * (s(0) >> 8) - 256)`` (uniform in ``[-v_max, +v_max * 254/256]``);
- update (6 LFSR steps, 8 cycles per dimension): ``R1 = s(0) & 255``, ``R2 = (s(2) >> 8) & 255``
  (the RTL reads R2 one step early, from the LFSR's next state).

The LFSR is not reloaded at ``start``: successive tunes draw fresh numbers (the model mirrors that
by keeping its LFSR position across :meth:`PsoTunerModel.run` calls). Consecutive draws share
LFSR bits (one fresh bit per clock); replacing the LFSR by an ideal generator in the model did not
improve the measured hit rates (100-seed study: random table 15% ideal vs 18% LFSR, deceptive 75%
vs 86%, bowl 100% both), so the cheap schedule stays.

Timing (clock cycles, excluding the fitness windows)
----------------------------------------------------
Iteration 0: 13 cycles per particle (9 generate + 1 candidate + 1 eval_start + 1 compare + 1 write
back). Later iterations: 30 cycles per evaluated particle (2 read + 24 update + 1 candidate + 1
eval_start + 1 compare + 1 write back), 28 per skipped particle (no eval_start, no compare);
the local phase 1 cycle to begin, 3 per neighbour tried (candidate, eval_start or memo answer,
compare) and 1 per neighbour outside the code range; plus 1 cycle of ``done``. A fitness answered ``L`` cycles after ``eval_start`` adds ``L`` cycles.
A memo hit costs what an evaluation does without the ``L`` (the lookup is made in the candidate
cycle, answered in the eval_start cycle). With a memo, the baseline's compare waits
(``memo_wait``) until the ``2**memo_bits``-cycle sweep begun at ``start`` is over: exactly
``max(0, 2**memo_bits - 11 - L)`` cycles, none when the baseline experiment is longer than the
sweep (on the chip, W ticks of d clocks each). :attr:`PsoResult.cycles` gives the model's count of the
overhead cycles, without the fitness and memo waits.

Cost (measured, ``benchmarks/bench_pso_tuner.py --synth``, Yosys ``synth_ice40``, tuner alone,
paper preset): 1090 LUT4, 509 FF, 7 RAM40 (the 103-bit particle word spans 7 16-bit-wide blocks),
no DSP; with ``-dsp``: 646 LUT4 and 1 MAC16. Whole core (``swarmpid verilog --report``, 3
channels): paper 1273 LUT4 / 634 FF / 7 RAM40; ``fast`` 1184 LUT4 / 637 FF / 10 RAM40 (its
1024 x 19-bit memo is 5 of them; without a memo 1087 LUT4 / 5 RAM40; 512 entries 8 RAM40,
2048 entries 14, all 4096 codes 23). ``field`` 1364 LUT4 / 662 FF / 10 RAM40 against ``fast``'s
1182 / 638 / 10 in the same tree: the local phase is ~175 LUT4 of it (the same swarm without it
1189 LUT4; 6 directions 1333, 18 directions 1340).

Fmax (``swarmpid verilog --report --fmax``, nextpnr-ice40 seed 1, 3 channels, paper preset): UP5K
31.3 MHz, HX8K 76.4 MHz, 1271 LUT4 / 711 FF; before the multiplier's operand stage and the
re-timed update (6 cycles per dimension then) 18.1 and 48.6 MHz, 1306 LUT4 / 686 FF. ``fast``:
30.5 / 81.8 MHz (19.4 / 53.7 before).
"""

from dataclasses import dataclass, field

from amaranth.hdl import Const, MemoryData, Module, Mux, Signal, signed, unsigned
from amaranth.lib import data, wiring
from amaranth.lib.memory import Memory
from amaranth.lib.wiring import In, Out

from .fitness_memo import FitnessMemo, FitnessMemoModel, memo_max_bits
from .lfsr import Lfsr, LfsrModel, lfsr_mask
from .signatures import tuner_port_signature
from .validation import check_bool as _check_bool, check_code_triple as _check_code_triple
from .validation import check_int as _check_int, check_real as _check_real

__all__ = ["PSO_PRESETS", "PsoConfig", "PsoResult", "PsoTuner", "PsoTunerModel", "pso_preset",
           "preset_for_bits"]


LFSR_WIDTH = 16
_LFSR_PERIOD = (1 << LFSR_WIDTH) - 1

# Cycles spent per particle outside the fitness wait (see the module docstring and the FSM).
CYCLES_INIT_PARTICLE = 13
CYCLES_UPDATE_PARTICLE = 30
CYCLES_SKIPPED_PARTICLE = 28
CYCLES_DONE = 1
# The local phase: 1 cycle to begin, 3 per evaluated neighbour (candidate, eval_start or memo
# answer, compare), 1 per neighbour outside the code range.
CYCLES_LOCAL_START = 1
CYCLES_LOCAL_SLOT = 3
CYCLES_LOCAL_SKIP = 1
#: The local phase's search directions, in the order it tries them: the 6 axis directions,
#: then the 12 face diagonals, then the 8 corners; ``local_dirs`` = 6, 18 or 26 uses the first
#: that many. Each is ``(dkp, dki, dkd)`` in {-1, 0, 1}.
LOCAL_DIRECTIONS = (
    ((1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1))
    + tuple(v for pair in ((0, 1), (0, 2), (1, 2)) for v in (
        tuple(sa if d == pair[0] else sb if d == pair[1] else 0 for d in range(3))
        for sa, sb in ((1, 1), (1, -1), (-1, 1), (-1, -1))))
    + tuple((a, b, c) for a in (1, -1) for b in (1, -1) for c in (1, -1)))
#: Allowed ``local_dirs``: off, axis, axis + face diagonals, all 26 neighbours.
LOCAL_NEIGHBOURHOODS = (0, 6, 18, 26)
# Index bits of memo_bits="auto": a 1024-word cache (5 RAM40 at B = 4). The full 4096-word memo
# (18 RAM40) saves ~4 experiments per tune on the channels and finds the optimum as often
# (``swarmpid sweep --study memo``).
AUTO_MEMO_BITS = 10
# LFSR steps per particle: 2 per dimension while initialising, 6 per dimension while updating.
_STEPS_INIT_DIM = 2
_STEPS_UPDATE_DIM = 6


#: Named parameter sets.
#:
#: ``paper``: the paper's P = 50, I = 50 (2500 plant experiments), no efficiency option.
#: ``paper-skip``: the same swarm with ``skip_unmoved`` and a 10-iteration stall stop (same
#: hardware, ~0.27x the experiments); the mixed-signal scenarios use it, shortened.
#: ``fast``: issue 7's preset, chosen by ``benchmarks/bench_presets.py`` on the three channels
#: (replica mode, from the reset codes): a small swarm with strong attraction and a one-code
#: velocity clamp, a 1024-entry fitness memo (a code measured before in the tune is not
#: measured again) and a budget of 150 plant experiments. The optimum on all three plants in
#: >= 97 of 100 seeds within the budget, at ~1/18 of the paper's experiments; less robust from
#: other start codes and on structureless or deceptive landscapes (see the benchmark and
#: tests/test_pso_model.py).
#: ``field``: issue 13's preset for plants nobody fitted it to, from whatever codes the channel
#: holds: a 16-particle swarm (v_max 2 codes) for 70 experiments, then the local phase (all 26
#: neighbours, step sizes 1..3, moves onto measured ties) up to the budget of 150. Chosen by
#: ``benchmarks/bench_generalise.py`` on the FIT half of the plant family and the channels, 3
#: start codes, seeds 1..20; held out (TEST half, seeds 1..60, 3 starts): the exact optimum in
#: 0.89 of the tunes (``fast``: 0.65), mean F/F_opt 1.03; thermal and gyro 1.00; the motor
#: 0.38-0.50 (``fast``: 1.00 from the reset codes, 0.60-0.68 from others): its optimum is a
#: two-code pit that the local phase does not reach from the neighbouring 14/15 plateau.
PSO_PRESETS = {
    "paper": dict(particles=50, iterations=50, skip_unmoved=False, stall_iterations=0),
    "paper-skip": dict(particles=50, iterations=50, skip_unmoved=True, stall_iterations=10),
    "fast": dict(particles=14, iterations=25, w=1.0, c1=3.0, c2=2.0, v_max=1.0, frac_bits=4,
                 skip_unmoved=True, stall_iterations=0, memo_bits="auto", eval_budget=150),
    "field": dict(particles=16, iterations=60, w=0.9, c1=2.5, c2=1.0, v_max=2.0, frac_bits=4,
                  skip_unmoved=True, stall_iterations=0, memo_bits="auto", eval_budget=150,
                  swarm_budget=70, local_dirs=26, local_steps=3, local_ties=True),
}


def pso_preset(name, **overrides):
    """Keyword arguments of the preset ``name`` with ``overrides`` applied.

    Parameters
    ----------
    name : str
        A key of :data:`PSO_PRESETS` (``"paper"``, ``"paper-skip"``, ``"fast"`` or
        ``"field"``).
    **overrides
        Any :class:`PsoTuner` constructor argument.

    Raises
    ------
    ValueError
        If ``name`` is not a preset.
    """
    if name not in PSO_PRESETS:
        raise ValueError(f"pso_preset name must be one of {', '.join(sorted(PSO_PRESETS))}, "
                         f"not {name!r}")
    kwargs = dict(PSO_PRESETS[name])
    kwargs.update(overrides)
    return kwargs


def preset_for_bits(name, gain_bits, **overrides):
    """:func:`pso_preset` for a B-bit chip, with ``gain_bits`` set and the preset's ``v_max``
    scaled with the code range.

    The presets' ``v_max`` values are in codes of a 4-bit grid; at B bits the swarm keeps its
    speed relative to the grid with ``v_max * (2**B - 1) / 15`` (capped at the range). A
    ``v_max`` in ``overrides`` is taken as given.

    >>> preset_for_bits("fast", 6)["v_max"]
    4.2
    >>> preset_for_bits("fast", 6, v_max=2.0)["v_max"]
    2.0
    """
    kwargs = pso_preset(name)
    top = (1 << gain_bits) - 1
    if kwargs.get("v_max") is not None and gain_bits != 4:
        kwargs["v_max"] = min(kwargs["v_max"] * top / 15, top)
    kwargs.update(overrides)
    kwargs["gain_bits"] = gain_bits
    return kwargs


# ---------------------------------------------------------------------------------------------
# Parameters, shared by the RTL and the model so that both validate and quantise identically.


class PsoConfig:
    """Validated, quantised parameters of the PSO tuner (shared by RTL and model).

    Parameters
    ----------
    owner : str
        Class name used in error messages.
    particles : int
        Swarm size P, 1..64 (paper: 50).
    iterations : int
        Iterations I, 1..255 (paper: 50); iteration 0 evaluates the initial swarm, so the
        nominal evaluation count is ``P * I``.
    gain_bits : int
        Bits per gain code B, 2..8 (paper: 4).
    w : float
        Inertia weight, in [0, 2); quantised to Q3.8 (``w_q = round(w * 256)``).
    c1, c2 : float
        Cognitive / social acceleration, in [0, 4]; quantised to Q3.8.
    v_max : float or None
        Velocity clamp in codes, in (0, 2**B - 1]; quantised to ``round(v_max * 2**F)`` position
        LSBs (at least 1). ``None``: a quarter of the code range, ``(2**B - 1) / 4``.
    seed : int
        LFSR reset value, 1..65535.
    skip_unmoved : bool
        Skip the evaluation of a particle whose rounded code did not move (its last fitness is
        reused, which with a repeatable fitness changes nothing).
    stall_iterations : int
        Stop after this many consecutive iterations (counted from iteration 1) without a strict
        global-best improvement, 0..255; 0 = never stop early.
    channels : int
        Channels N of the chip, 1..64 (sets the width of the port's ``channel``/``block``).
    fitness_bits : int
        Width of the fitness input, 1..32.
    frac_bits : int
        Fractional bits F of positions and velocities, 1..8.
    memo_bits : int or "auto"
        Index bits k of the :class:`~hdl.fitness_memo.FitnessMemo`, 0..``min(3 B, 16)``; 0 = no
        memo. With a memo a candidate whose codes were already measured in this tune takes its
        fitness from memory instead of a new plant experiment; ``3 B`` remembers every code.
        ``"auto"``: ``min(3 B, 10)``: every code up to B = 3, a 1024-entry cache above.
    eval_budget : int
        Stop the tune after this many plant experiments (``eval_start`` pulses), 0..65535;
        0 = no budget. The stop comes after the particle that ran the last experiment, so a tune
        never runs more than ``eval_budget`` experiments; it returns the best found so far.
    local_dirs : int
        The local phase's neighbourhood (module docstring): 0 = no local phase, 6 (axis
        directions), 18 (and face diagonals) or 26 (all neighbours). Needs an ``eval_budget``.
    local_steps : int
        Largest step size of the local phase, 1..``2**B - 1`` (the neighbourhood is scanned at
        steps 1, 2, ... before the phase gives up).
    local_ties : bool
        Move onto an equal fitness that took a plant experiment (walks plateaus). Needs a memo.
    swarm_budget : int
        Experiments after which the swarm phase hands over to the local phase, 0..65535;
        0 = only at the end of the iterations or at a stall stop.

    Attributes
    ----------
    w_q, c1_q, c2_q : int
        Quantised coefficients (Q3.8, 256 = 1.0).
    v_max_q : int
        Velocity clamp in position LSBs.
    x_max_q : int
        ``(2**B - 1) << F``, the largest position.
    swarm_limit, max_slots : int
        See the properties.

    Raises
    ------
    TypeError
        If a parameter has the wrong type (message ``"<owner> <param> must be ..., not ..."``).
    ValueError
        If a parameter is out of range (same message form).
    """

    def __init__(self, owner, *, particles=50, iterations=50, gain_bits=4, w=0.7, c1=1.5,
                 c2=1.5, v_max=None, seed=1, skip_unmoved=False, stall_iterations=0, channels=3,
                 fitness_bits=16, frac_bits=8, memo_bits=0, eval_budget=0, local_dirs=0,
                 local_steps=1, local_ties=False, swarm_budget=0):
        self.owner = owner
        self.particles = _check_int(owner, "particles", particles, 1, 64)
        self.iterations = _check_int(owner, "iterations", iterations, 1, 255)
        self.gain_bits = _check_int(owner, "gain_bits", gain_bits, 2, 8)
        self.frac_bits = _check_int(owner, "frac_bits", frac_bits, 1, 8)
        self.w = _check_real(owner, "w", w, 0, 2, hi_open=True)
        self.c1 = _check_real(owner, "c1", c1, 0, 4)
        self.c2 = _check_real(owner, "c2", c2, 0, 4)
        top = (1 << self.gain_bits) - 1
        if v_max is None:
            v_max = top / 4
        self.v_max = _check_real(owner, "v_max", v_max, 0, top, lo_open=True)
        self.seed = _check_int(owner, "seed", seed, 1, _LFSR_PERIOD)
        self.skip_unmoved = _check_bool(owner, "skip_unmoved", skip_unmoved)
        self.stall_iterations = _check_int(owner, "stall_iterations", stall_iterations, 0, 255)
        self.channels = _check_int(owner, "channels", channels, 1, 64)
        self.fitness_bits = _check_int(owner, "fitness_bits", fitness_bits, 1, 32)
        if isinstance(memo_bits, str) and memo_bits == "auto":
            memo_bits = min(3 * self.gain_bits, AUTO_MEMO_BITS)
        self.memo_bits = _check_int(owner, "memo_bits", memo_bits, 0,
                                    memo_max_bits(self.gain_bits))
        self.eval_budget = _check_int(owner, "eval_budget", eval_budget, 0, 65535)
        self._check_local(owner, local_dirs, local_steps, local_ties, swarm_budget)
        self.w_q = int(round(self.w * 256))
        self.c1_q = int(round(self.c1 * 256))
        self.c2_q = int(round(self.c2 * 256))
        self.x_max_q = top << self.frac_bits
        self.v_max_q = min(max(1, int(round(self.v_max * (1 << self.frac_bits)))), self.x_max_q)

    def _check_local(self, owner, local_dirs, local_steps, local_ties, swarm_budget):
        """Validate the local phase's parameters (they need each other, a budget, a memo)."""
        if isinstance(local_dirs, bool) or not isinstance(local_dirs, int):
            raise TypeError(f"{owner} local_dirs must be one of 0, 6, 18, 26, not {local_dirs!r}")
        if local_dirs not in LOCAL_NEIGHBOURHOODS:
            raise ValueError(f"{owner} local_dirs must be one of 0, 6, 18, 26, "
                             f"not {local_dirs!r}")
        self.local_dirs = local_dirs
        self.local_steps = _check_int(owner, "local_steps", local_steps, 1,
                                      (1 << self.gain_bits) - 1)
        self.local_ties = _check_bool(owner, "local_ties", local_ties)
        self.swarm_budget = _check_int(owner, "swarm_budget", swarm_budget, 0, 65535)
        if not local_dirs:
            for name, value, off in (("local_steps", self.local_steps, 1),
                                     ("local_ties", self.local_ties, False),
                                     ("swarm_budget", self.swarm_budget, 0)):
                if value != off:
                    raise ValueError(f"{owner} {name} needs the local phase (local_dirs > 0)")
            return
        if not self.eval_budget:
            raise ValueError(f"{owner} local_dirs needs an eval_budget (the local phase stops "
                             f"at a local optimum or when the budget is spent)")
        if self.local_ties and not self.memo_bits:
            raise ValueError(f"{owner} local_ties needs a fitness memo (memo_bits > 0): a move "
                             f"onto an equal fitness is allowed only onto a code not measured "
                             f"before")

    def kwargs(self):
        """The constructor arguments (as given, after validation), without ``owner``."""
        return dict(particles=self.particles, iterations=self.iterations,
                    gain_bits=self.gain_bits, w=self.w, c1=self.c1, c2=self.c2,
                    v_max=self.v_max, seed=self.seed, skip_unmoved=self.skip_unmoved,
                    stall_iterations=self.stall_iterations, channels=self.channels,
                    fitness_bits=self.fitness_bits, frac_bits=self.frac_bits,
                    memo_bits=self.memo_bits, eval_budget=self.eval_budget,
                    local_dirs=self.local_dirs, local_steps=self.local_steps,
                    local_ties=self.local_ties, swarm_budget=self.swarm_budget)

    @property
    def swarm_limit(self):
        """Experiments after which the swarm phase ends, 0 = none: the smaller of
        ``eval_budget`` and (with the local phase) ``swarm_budget``, when the swarm's ``P * I``
        slots can reach it."""
        limits = [b for b in (self.eval_budget, self.swarm_budget) if b]
        limit = min(limits) if limits else 0
        return limit if limit < self.particles * self.iterations else 0

    @property
    def max_slots(self):
        """Most evaluation slots of one tune: ``P * I``, plus those of the local phase (each
        of its moves costs one experiment, and between two moves at most ``local_dirs`` slots
        fail per step size)."""
        slots = self.particles * self.iterations
        if self.local_dirs:
            slots += (self.eval_budget + 1) * (self.local_dirs * self.local_steps + 1)
        return slots

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self.kwargs().items())
        return f"PsoConfig({args})"


# ---------------------------------------------------------------------------------------------
# Reference model

_LFSR_CYCLE = None


def _lfsr_cycle():
    """The LFSR's whole state cycle (from state 1), doubled so a slot never needs a modulo,
    and the position of every state in it. Built once with :class:`~hdl.lfsr.LfsrModel`."""
    global _LFSR_CYCLE
    if _LFSR_CYCLE is None:
        model = LfsrModel(LFSR_WIDTH, seed=1)
        seq = [1] + model.sequence(_LFSR_PERIOD - 1)
        where = {s: i for i, s in enumerate(seq)}
        _LFSR_CYCLE = (seq + seq, where)
    return _LFSR_CYCLE


@dataclass
class PsoResult:
    """Result of one tune (:meth:`PsoTunerModel.run`), the RTL's outputs at ``done`` and more.

    Attributes
    ----------
    codes : tuple of int
        Best codes ``(kp, ki, kd)`` (the port's ``kp/ki/kd`` at ``done``).
    fitness : int
        Their fitness (the RTL's ``best_fitness``).
    init_codes : tuple of int
        The channel's codes the tune started from.
    init_fitness : int
        The baseline fitness of ``init_codes`` (the first evaluation).
    improved : bool
        ``fitness < init_fitness`` (the port's ``improved``). When False, ``codes == init_codes``.
    evals_nominal : int
        Particle evaluation slots passed, skipped ones included (``P * iterations_run``, less
        the slots a budget stop cut off).
    evals_actual : int
        ``eval_start`` pulses, i.e. plant experiments.
    memo_hits : int
        Evaluations answered by the fitness memo (``evals_nominal = evals_actual + memo_hits +``
        skipped slots).
    iterations_run : int
        Iterations begun (I unless the stall option or the budget stopped early; an iteration
        cut short by the budget counts), plus 1 when the local phase ran.
    stopped_early : bool
        True when ``stall_iterations``, ``swarm_budget`` or ``eval_budget`` ended the swarm
        phase before I iterations.
    swarm_stop : str
        What ended the swarm phase: ``"iterations"`` (all I ran), ``"stall"`` or ``"budget"``
        (``swarm_budget`` or ``eval_budget``). Reporting only (functional coverage).
    local_stop : str
        What ended the local phase: ``""`` (it did not run), ``"optimum"`` (no neighbour
        better at any step size) or ``"budget"``.
    history : list of list of tuple
        Per iteration, the candidate codes of particles 0..P-1 (skipped ones included); the
        local phase's row (when it ran) holds every neighbour it tried, in order.
    evaluated : list of list of bool
        Per iteration and particle, False when no plant experiment ran (the slot was skipped,
        or the fitness memo answered it).
    best_history : list of int
        Global-best fitness after each iteration.
    best_codes_history : list of tuple
        Global-best codes after each iteration.
    requests : list of tuple
        Codes of every evaluation request, in order (what ``eval_start`` presented).
    trace : list or None
        With ``trace=True``: per iteration, the particle state after it, a list over particles
        of ``(x, v, pb, pbf)`` (``x``, ``v`` tuples in position LSBs, ``pb`` codes, ``pbf`` the
        personal-best fitness) -- the RTL's :attr:`PsoTuner.state_memory` words.
    cycles : int
        Tuner clock cycles from the cycle after ``start`` to ``done`` inclusive (the ``busy``
        cycles), minus the cycles spent waiting for ``fitness_valid`` and for the memo's
        invalidation sweep (``memo_wait``).
    """

    codes: tuple
    fitness: int
    init_codes: tuple
    init_fitness: int
    improved: bool
    evals_nominal: int
    evals_actual: int
    iterations_run: int
    stopped_early: bool
    history: list = field(repr=False)
    evaluated: list = field(repr=False)
    best_history: list = field(repr=False)
    best_codes_history: list = field(repr=False)
    requests: list = field(repr=False)
    cycles: int = 0
    memo_hits: int = 0
    trace: list = field(default=None, repr=False)
    swarm_stop: str = "iterations"
    local_stop: str = ""


class _TuneRun:
    """One :meth:`PsoTunerModel.tune` in progress: the swarm in fixed point, the LFSR position,
    the counters and the per-iteration records the :class:`PsoResult` reports.

    Its phases are generators like :meth:`PsoTunerModel.tune` (they yield the codes of each
    evaluation request and are sent its fitness), so a tune is one phase after the other.
    """

    def __init__(self, cfg, init, pos, check_fitness, trace):
        self.cfg = cfg
        self.init = init
        self.pos = pos
        self.check_fitness = check_fitness
        self.budget = cfg.swarm_limit
        self.out_of_budget = False
        self.memo = None
        if cfg.memo_bits:
            self.memo = FitnessMemoModel(gain_bits=cfg.gain_bits, index_bits=cfg.memo_bits,
                                         fitness_bits=cfg.fitness_bits)
            self.memo.clear()
        self.states = [] if trace else None
        self.history, self.evaluated, self.requests = [], [], []
        self.best_hist, self.best_codes_hist = [], []
        self.nominal = self.actual = self.hits = self.cycles = 0
        self.xs, self.vs, self.pbs, self.pbfs = [], [], [], []
        self.gb = init
        self.gbf = self.init_f = 0
        self.iterations_run = 0
        self.stopped_early = False
        self.swarm_stop, self.local_stop = "iterations", ""

    def fitness_of(self, cand):
        """Generator: the fitness of ``cand`` from the memo, else from one plant experiment
        (the request is yielded); returns ``(fitness, measured)``."""
        f = None if self.memo is None else self.memo.lookup(cand)
        if f is not None:
            self.hits += 1
            return f, False
        # One plant experiment: the eval_start, the answer, the memo's copy of it.
        self.actual += 1
        self.requests.append(cand)
        f = self.check_fitness((yield cand))
        if self.memo is not None:
            self.memo.store(cand, f)
        return f, True

    def budget_spent(self):
        """True (and remembered) once the plant experiments reached the budget."""
        if self.budget and self.actual == self.budget:
            self.out_of_budget = True
        return self.out_of_budget

    def end_iteration(self, cands, evald):
        """Record an iteration's candidates, which of them ran, and the global best after it."""
        self.history.append(cands)
        self.evaluated.append(evald)
        self.best_hist.append(self.gbf)
        self.best_codes_hist.append(self.gb)
        if self.states is not None:
            # len(xs) < P only when the budget ran out in iteration 0.
            self.states.append([(tuple(self.xs[p]), tuple(self.vs[p]), self.pbs[p],
                                 self.pbfs[p]) for p in range(len(self.xs))])

    def init_swarm(self):
        """Generator, iteration 0: particle 0 at the init codes (the baseline), the others at
        random codes, every particle with a random velocity."""
        cfg, init = self.cfg, self.init
        seq, _ = _lfsr_cycle()
        F = cfg.frac_bits
        code_mask = (1 << cfg.gain_bits) - 1
        half = 1 << (F - 1)
        vmax = cfg.v_max_q
        pos = self.pos
        cands, evald = [], []
        for p in range(cfg.particles):
            x = [0, 0, 0]
            v = [0, 0, 0]
            for d in range(3):
                s = seq[pos]
                x[d] = (init[d] if p == 0 else s & code_mask) << F
                v[d] = (vmax * (2 * ((s >> 8) & 255) - 256) + 128) >> 8
                pos += _STEPS_INIT_DIM
            cand = ((x[0] + half) >> F, (x[1] + half) >> F, (x[2] + half) >> F)
            self.nominal += 1
            f, measured = yield from self.fitness_of(cand)
            if p == 0:
                self.gb, self.gbf, self.init_f = cand, f, f
            elif f < self.gbf:
                self.gb, self.gbf = cand, f
            self.xs.append(x)
            self.vs.append(v)
            self.pbs.append(cand)
            self.pbfs.append(f)
            cands.append(cand)
            evald.append(measured)
            self.cycles += CYCLES_INIT_PARTICLE
            if self.budget_spent():
                break
        if pos >= _LFSR_PERIOD:
            pos -= _LFSR_PERIOD
        self.pos = pos
        self.end_iteration(cands, evald)
        self.iterations_run = 1
        self.stopped_early = self.out_of_budget
        if self.out_of_budget:
            self.swarm_stop = "budget"

    def update_swarm(self):
        """Generator, one iteration after the first: each particle's velocity and position
        update (the RTL's fixed-point datapath), then its evaluation unless it did not move
        (``skip_unmoved``); returns whether the global best improved."""
        cfg = self.cfg
        seq, _ = _lfsr_cycle()
        F = cfg.frac_bits
        half = 1 << (F - 1)
        xmax, vmax = cfg.x_max_q, cfg.v_max_q
        wq, c1q, c2q = cfg.w_q, cfg.c1_q, cfg.c2_q
        skip = cfg.skip_unmoved
        pos, gb, gbf = self.pos, self.gb, self.gbf
        improved = False
        cands, evald = [], []
        for p in range(cfg.particles):
            x, v, pb = self.xs[p], self.vs[p], self.pbs[p]
            old = ((x[0] + half) >> F, (x[1] + half) >> F, (x[2] + half) >> F)
            for d in range(3):
                r1 = seq[pos] & 255
                r2 = (seq[pos + 2] >> 8) & 255
                pos += _STEPS_UPDATE_DIM
                xd = x[d]
                cr1 = (r1 * c1q + 128) >> 8
                t1 = (cr1 * ((pb[d] << F) - xd) + 128) >> 8
                cr2 = (r2 * c2q + 128) >> 8
                t2 = (cr2 * ((gb[d] << F) - xd) + 128) >> 8
                t0 = (v[d] * wq + 128) >> 8
                vn = t0 + t1 + t2
                if vn > vmax:
                    vn = vmax
                elif vn < -vmax:
                    vn = -vmax
                xn = xd + vn
                if xn < 0:
                    xn = 0
                elif xn > xmax:
                    xn = xmax
                v[d] = vn
                x[d] = xn
            if pos >= _LFSR_PERIOD:
                pos -= _LFSR_PERIOD
            cand = ((x[0] + half) >> F, (x[1] + half) >> F, (x[2] + half) >> F)
            self.nominal += 1
            cands.append(cand)
            if skip and cand == old:
                # A repeatable fitness would give the same value, which can change neither
                # best (both are already <= it): reusing it means doing nothing.
                evald.append(False)
                self.cycles += CYCLES_SKIPPED_PARTICLE
                continue
            f, measured = yield from self.fitness_of(cand)
            evald.append(measured)
            if f < self.pbfs[p]:
                self.pbs[p], self.pbfs[p] = cand, f
            if f < gbf:
                gb, gbf = cand, f
                improved = True
            self.cycles += CYCLES_UPDATE_PARTICLE
            if self.budget_spent():
                break
        self.pos, self.gb, self.gbf = pos, gb, gbf
        self.end_iteration(cands, evald)
        self.iterations_run += 1
        return improved

    def iterate(self):
        """Generator, iterations 1..I-1: until the last, the budget or the stall rule."""
        n_iter, stall_limit = self.cfg.iterations, self.cfg.stall_iterations
        stall = 0
        for _ in range(1, 1 if self.out_of_budget else n_iter):
            improved = yield from self.update_swarm()
            if self.out_of_budget:
                self.stopped_early = True
                self.swarm_stop = "budget"
                break
            stall = 0 if improved else stall + 1
            if stall_limit and stall == stall_limit and self.iterations_run < n_iter:
                self.stopped_early = True
                self.swarm_stop = "stall"
                break

    def local_search(self):
        """Generator, the local phase (``local_dirs`` > 0) once the swarm phase ended with
        budget left: a pattern search from the global best over the first ``local_dirs`` of
        :data:`LOCAL_DIRECTIONS` at step sizes ``1..local_steps`` (see the module docstring)."""
        cfg = self.cfg
        n_dirs, max_step = cfg.local_dirs, cfg.local_steps
        self.budget, self.out_of_budget = cfg.eval_budget, False
        if not n_dirs or self.budget_spent():
            return
        top = (1 << cfg.gain_bits) - 1
        gb, gbf = self.gb, self.gbf
        k = fails = 0
        step = 1
        cands, evald = [], []
        self.cycles += CYCLES_LOCAL_START
        self.local_stop = "optimum"
        while True:
            vec = LOCAL_DIRECTIONS[k]
            cand = tuple(c + step * v for c, v in zip(gb, vec))
            moved = False
            if all(0 <= c <= top for c in cand):
                self.nominal += 1
                cands.append(cand)
                f, measured = yield from self.fitness_of(cand)
                evald.append(measured)
                self.cycles += CYCLES_LOCAL_SLOT
                # A memo hit is never below gbf (gbf is the least fitness measured), so every
                # move costs one experiment.
                moved = f < gbf or (cfg.local_ties and measured and f == gbf)
                if moved:
                    gb, gbf = cand, f
            else:
                self.cycles += CYCLES_LOCAL_SKIP
            if moved:
                fails = 0
                if step != 1:
                    step, k = 1, 0
            elif fails + 1 < n_dirs:
                fails, k = fails + 1, (k + 1) % n_dirs
            elif step < max_step:
                fails, k, step = 0, 0, step + 1
            else:
                break
            if self.budget_spent():
                self.local_stop = "budget"
                break
        self.gb, self.gbf = gb, gbf
        self.end_iteration(cands, evald)
        self.iterations_run += 1

    def result(self):
        """The :class:`PsoResult` of the finished tune (``done`` costs one more cycle)."""
        return PsoResult(
            codes=self.gb, fitness=self.gbf, init_codes=self.init, init_fitness=self.init_f,
            improved=self.gbf < self.init_f, evals_nominal=self.nominal,
            evals_actual=self.actual, iterations_run=self.iterations_run,
            stopped_early=self.stopped_early, history=self.history, evaluated=self.evaluated,
            best_history=self.best_hist, best_codes_history=self.best_codes_hist,
            requests=self.requests, cycles=self.cycles + CYCLES_DONE, memo_hits=self.hits,
            trace=self.states, swarm_stop=self.swarm_stop, local_stop=self.local_stop)


class PsoTunerModel:
    """Pure-Python model of :class:`PsoTuner`, bit-exact: same parameters, same LFSR position and
    same fitness answers give the same candidates, counters and result.

    Parameters
    ----------
    particles, iterations, gain_bits, w, c1, c2, v_max, seed, skip_unmoved, stall_iterations,
    channels, fitness_bits, frac_bits, memo_bits, eval_budget, local_dirs, local_steps,
    local_ties, swarm_budget
        As :class:`PsoTuner` (see :class:`PsoConfig`).

    Attributes
    ----------
    config : PsoConfig
    lfsr_state : int
        The LFSR value the next tune starts from (the RTL's ``lfsr.value`` while idle).

    Raises
    ------
    TypeError, ValueError
        As :class:`PsoConfig`, with ``PsoTunerModel`` in the message.

    Examples
    --------
    >>> from hdl.landscapes import Bowl
    >>> bowl = Bowl(4, center=(3, 9, 12))
    >>> res = PsoTunerModel(particles=10, iterations=10, seed=7).run(bowl, (0, 0, 0))
    >>> res.codes, res.improved, res.evals_actual
    ((3, 9, 12), True, 100)
    """

    def __init__(self, **kwargs):
        self.config = PsoConfig("PsoTunerModel", **kwargs)
        self.reset()

    @classmethod
    def from_preset(cls, name, **overrides):
        """Model with the parameters of :data:`PSO_PRESETS` ``[name]`` and ``overrides``."""
        return cls(**pso_preset(name, **overrides))

    def reset(self):
        """Return the LFSR to its seed (the RTL after reset)."""
        seq, where = _lfsr_cycle()
        self._pos = where[self.config.seed]

    @property
    def lfsr_state(self):
        return _lfsr_cycle()[0][self._pos]

    def _check_init(self, init_codes):
        return _check_code_triple("PsoTunerModel", "init_codes", init_codes,
                                  self.config.gain_bits)

    def _check_fitness(self, value):
        return _check_int("PsoTunerModel", "fitness", value, 0,
                          (1 << self.config.fitness_bits) - 1)

    def tune(self, init_codes, *, trace=False):
        """Step-wise API: a generator that yields each evaluation request and is sent its fitness.

        >>> model = PsoTunerModel(particles=2, iterations=2)
        >>> gen = model.tune((1, 2, 3))
        >>> next(gen)                      # the baseline comes first
        (1, 2, 3)
        >>> try:
        ...     while True:
        ...         codes = gen.send(5)
        ... except StopIteration as stop:
        ...     result = stop.value
        >>> result.improved                # every answer was 5: nothing beats the baseline
        False

        Parameters
        ----------
        init_codes : tuple of 3 int
            The channel's current ``(kp, ki, kd)``.
        trace : bool
            Record the fixed-point particle state after every iteration (:attr:`PsoResult.trace`).

        Yields
        ------
        tuple of int
            Candidate codes whose fitness is requested (one ``eval_start`` each).

        Returns
        -------
        PsoResult
            As the generator's ``StopIteration.value``.
        """
        run = _TuneRun(self.config, self._check_init(init_codes), self._pos,
                       self._check_fitness, trace)
        yield from run.init_swarm()
        yield from run.iterate()
        yield from run.local_search()
        self._pos = run.pos
        return run.result()

    def run(self, fitness, init_codes, *, trace=False):
        """Run one tune to the end with ``fitness`` answering every request.

        Parameters
        ----------
        fitness : callable or numpy.ndarray
            ``fitness((kp, ki, kd)) -> int`` (unsigned, below ``2**fitness_bits``; lower is
            better), or a table indexed ``table[kp, ki, kd]``. An object with a ``table``
            attribute holding such an array (a :class:`~hdl.landscapes.Landscape`) is indexed
            through it directly, which is the same values, faster.
        init_codes : tuple of 3 int
            The channel's current codes, evaluated first.
        trace : bool
            As :meth:`tune`.

        Returns
        -------
        PsoResult

        Raises
        ------
        TypeError, ValueError
            If ``init_codes`` or a returned fitness is invalid.
        """
        table = getattr(fitness, "table", None)
        if table is None and hasattr(fitness, "shape") and hasattr(fitness, "tolist"):
            table = fitness
        if table is not None and table.size <= 1 << 15:
            nested = table.tolist()     # Python lists index ~10x faster than numpy scalars
            answer = lambda c: nested[c[0]][c[1]][c[2]]   # noqa: E731
        elif table is not None:
            answer = lambda c: int(table[c])              # noqa: E731
        else:
            answer = fitness
        gen = self.tune(init_codes, trace=trace)
        try:
            codes = next(gen)
            while True:
                codes = gen.send(answer(codes))
        except StopIteration as stop:
            return stop.value


# ---------------------------------------------------------------------------------------------
# RTL

class PsoTuner(wiring.Component):
    """PSO gain tuner: particle memory, one shared multiplier, LFSR randoms, FSM sequencer.

    See the module docstring for the algorithm, the fixed-point formats, the random-number
    schedule and the cycle counts; :class:`PsoTunerModel` is its bit-exact model.

    Parameters
    ----------
    particles : int
        P, 1..64 (paper 50).
    iterations : int
        I, 1..255 (paper 50). ``P * I`` nominal evaluations.
    gain_bits : int
        B, 2..8 (paper 4).
    w, c1, c2 : float
        Inertia and accelerations; w in [0, 2), c in [0, 4]; quantised to 1/256.
    v_max : float or None
        Velocity clamp in codes; ``None`` = ``(2**B - 1) / 4``.
    seed : int
        LFSR reset value, 1..65535.
    skip_unmoved : bool
        Do not re-evaluate a particle whose rounded code did not move.
    stall_iterations : int
        Stop after this many iterations without global-best improvement; 0 = off.
    channels : int
        N, 1..64: width of the port's ``channel``/``block`` and of ``eval_channel/eval_block``.
    fitness_bits : int
        Width of ``fitness``, 1..32.
    frac_bits : int
        Fractional bits F of positions and velocities, 1..8.
    memo_bits : int or "auto"
        Index bits of the fitness memo, 0..``min(3 B, 16)``; 0 = none (see :class:`PsoConfig`).
    eval_budget : int
        Most plant experiments per tune, 0..65535; 0 = no budget.
    local_dirs, local_steps, local_ties, swarm_budget
        The local phase after the swarm (module docstring; :class:`PsoConfig`): 0, 6, 18 or 26
        directions (0 = none), the largest step size, moves onto measured ties, the swarm's
        share of the budget.

    Attributes
    ----------
    port : In(tuner_port_signature(channels, gain_bits))
        The control box <-> tuner port, flipped (``start``, ``channel``, ``block``,
        ``init_kp/ki/kd`` in; ``busy``, ``done``, ``kp/ki/kd``, ``improved`` out), with the
        protocol of :func:`hdl.signatures.tuner_port_signature`. ``kp/ki/kd``, ``improved``
        hold their value after ``done`` until the next ``start``.
    cand_kp, cand_ki, cand_kd : Out(gain_bits)
        Candidate codes; stable from the cycle of ``eval_start`` until ``fitness_valid``.
    eval_start : Out(1)
        One-cycle strobe: start the evaluation of the candidate codes.
    fitness_valid : In(1)
        One-cycle strobe with ``fitness``; accepted from the cycle after ``eval_start`` on,
        ignored at any other time.
    fitness : In(fitness_bits)
        Unsigned; lower is better.
    cand_strobe : Out(1)
        One-cycle strobe whenever ``cand_*`` shows a new particle candidate, evaluated or
        skipped (with ``eval_start`` in the same cycle when evaluated): for recording the swarm.
    eval_channel, eval_block : Out(range(max(channels, 2)))
        The ``channel`` and ``block`` latched at ``start``: where the candidates must be applied.
    iteration : Out(8)
        Current iteration, 0..I-1; during the local phase one more than the swarm's last.
    particle : Out(6)
        Current particle, 0..P-1.
    evals_nominal : Out(range(config.max_slots + 1))
        Evaluation slots passed this tune (skipped particles and local-phase neighbours
        included); ``max_slots`` is ``P * I`` without the local phase.
    evals_actual : Out(range(config.max_slots + 1))
        ``eval_start`` pulses this tune.
    memo_hits : Out(range(config.max_slots + 1))
        Evaluations answered by the fitness memo this tune (0 without a memo).
    memo_wait : Out(1)
        High while the tuner waits for the memo's invalidation sweep (after the baseline's
        fitness came back sooner than ``2**memo_bits`` cycles after ``start``).
    best_fitness : Out(fitness_bits)
        Fitness of the global best.
    init_fitness : Out(fitness_bits)
        Fitness of the init codes (the baseline).
    state_memory : amaranth.hdl.MemoryData
        The particle memory (``particles`` rows of :attr:`word_layout`: fields ``x``, ``v``,
        ``pb``, ``pbf``), exposed so test benches can inspect it (``ctx.get(state_memory[i])``).
    word_layout : amaranth.lib.data.StructLayout
        Layout of one particle word.

    Raises
    ------
    TypeError, ValueError
        As :class:`PsoConfig`, e.g. ``"PsoTuner particles must be an integer in 1..64, not 0"``.
    """

    def __init__(self, *, src_loc_at=0, **kwargs):
        self.config = cfg = PsoConfig("PsoTuner", **kwargs)
        n_evals = cfg.max_slots
        ch_shape = range(max(cfg.channels, 2))
        super().__init__({
            "port": In(tuner_port_signature(cfg.channels, cfg.gain_bits)),
            "cand_kp": Out(cfg.gain_bits),
            "cand_ki": Out(cfg.gain_bits),
            "cand_kd": Out(cfg.gain_bits),
            "eval_start": Out(1),
            "fitness_valid": In(1),
            "fitness": In(cfg.fitness_bits),
            "cand_strobe": Out(1),
            "eval_channel": Out(ch_shape),
            "eval_block": Out(ch_shape),
            "iteration": Out(8),
            "particle": Out(6),
            "evals_nominal": Out(range(n_evals + 1)),
            "evals_actual": Out(range(n_evals + 1)),
            "memo_hits": Out(range(n_evals + 1)),
            "memo_wait": Out(1),
            "best_fitness": Out(cfg.fitness_bits),
            "init_fitness": Out(cfg.fitness_bits),
        }, src_loc_at=src_loc_at)
        B, F = cfg.gain_bits, cfg.frac_bits
        self.word_layout = data.StructLayout({
            "x": data.ArrayLayout(unsigned(B + F), 3),
            "v": data.ArrayLayout(signed(B + F + 1), 3),
            "pb": data.ArrayLayout(unsigned(B), 3),
            "pbf": unsigned(cfg.fitness_bits),
        })
        self.state_memory = MemoryData(shape=self.word_layout, depth=cfg.particles, init=[])

    @classmethod
    def from_preset(cls, name, **overrides):
        """Tuner with the parameters of :data:`PSO_PRESETS` ``[name]`` and ``overrides``."""
        # src_loc_at=1: attribute the object (and any unused-elaboratable warning) to the caller.
        return cls(**pso_preset(name, **overrides), src_loc_at=1)

    def model(self):
        """A fresh :class:`PsoTunerModel` with this tuner's parameters (LFSR at its seed)."""
        return PsoTunerModel(**self.config.kwargs())

    class _Nets:
        """Signals and submodules shared by the parts of one elaborated tuner (a namespace)."""

    def elaborate(self, platform):
        """The tuner: registers and particle memory, datapath, outputs, memo, FSM sequencer."""
        m = Module()
        s = self._Nets()
        self._elab_state(m, s)
        self._elab_datapath(m, s)
        self._elab_outputs(m, s)
        self._elab_memo(m, s)
        if self.config.local_dirs:
            self._elab_local_datapath(m, s)
        with m.FSM(init="IDLE"):
            self._elab_fsm_request(m, s)
            self._elab_fsm_evaluation(m, s)
            self._elab_fsm_sequencing(m, s)
            self._elab_fsm_update(m, s)
            if self.config.local_dirs:
                self._elab_fsm_local(m, s)
            self._elab_fsm_result(m, s)
        return m

    def _elab_state(self, m, s):
        """The LFSR, the particle memory and its ports, and the tuner's registers."""
        cfg = self.config
        P, I, B = cfg.particles, cfg.iterations, cfg.gain_bits
        fb = cfg.fitness_bits
        m.submodules.lfsr = s.lfsr = Lfsr(LFSR_WIDTH, seed=cfg.seed)

        codes3 = data.ArrayLayout(unsigned(B), 3)
        word = self.word_layout
        # Per-particle state lives in RAM (one word per particle, read-modify-write per visit);
        # the global best and the working copy of the visited particle live in registers.
        m.submodules.mem = mem = Memory(data=self.state_memory)
        s.rd = mem.read_port()
        s.wr = mem.write_port()

        # Latched request.
        s.init_r = Signal(codes3)
        s.ch_r = Signal(range(max(cfg.channels, 2)))
        s.blk_r = Signal(range(max(cfg.channels, 2)))
        # Working copy of the particle being visited.
        s.cur = Signal(word)
        s.old_code = Signal(codes3)
        s.cand = Signal(codes3)
        s.fit_r = Signal(fb)
        # Global best.
        s.gb = Signal(codes3)
        s.gbf = Signal(fb)
        s.initf = Signal(fb)
        # Sequencing.
        s.particle = Signal(range(P))
        s.iteration = Signal(8)
        s.stall = Signal(8)
        s.improved_iter = Signal()
        s.dim = Signal(range(3))
        s.step = Signal(range(8))
        s.nominal = Signal(range(cfg.max_slots + 1))
        s.actual = Signal(range(cfg.max_slots + 1))
        s.hits = Signal(range(cfg.max_slots + 1))
        s.cand_strobe = Signal()
        if cfg.local_dirs:
            # Local phase: direction index, failed directions in a row, step size, phase flag;
            # whether the last evaluation was a plant experiment (not a memo answer).
            s.lk = Signal(range(cfg.local_dirs))
            s.lfails = Signal(range(cfg.local_dirs + 1))
            s.lstep = Signal(range(cfg.local_steps + 1), init=1)
            s.local = Signal()
            s.measured = Signal()

    def _round_code(self, x):
        """Candidate code of position ``x``: round half up (``x <= x_max_q``, so it fits B bits)."""
        F = self.config.frac_bits
        return (x + (1 << (F - 1)))[F:F + self.config.gain_bits]

    def _elab_datapath(self, m, s):
        """The shared multiplier, the rounded codes and the velocity/position update."""
        cfg = self.config
        B, F = cfg.gain_bits, cfg.frac_bits
        xw = B + F                  # position width
        vw = B + F + 1              # velocity width (signed); |v| <= v_max_q <= x_max_q
        aw = max(vw, 9) + 1         # multiplier operand A: v, pbest - x, R (0..255), v_max_q
        bw = 12                     # operand B: Q3.8 coefficient (<= 1024), c*R (<= 1020), 2R-256
        # Shared multiplier with registered operands and a registered, rescaled output: the FSM
        # drives the operand multiplexer (mul_a, mul_b) in one cycle, the operands are latched
        # (ma, mb), and the product is in mr two cycles after the selection. The operand stage
        # exists for timing (issue 14): without it the FSM state -> operand mux -> 14 x 12 LUT
        # multiplier -> rounding path limited the UP5K to ~18 MHz. The FSM's schedule is laid
        # out around the two-cycle latency (GEN 3 cycles, UPD 8 cycles per dimension).
        s.mul_a = Signal(signed(aw))
        s.mul_b = Signal(signed(bw))
        s.ma = Signal(signed(aw))
        s.mb = Signal(signed(bw))
        s.mr = Signal(signed(aw + 5))
        s.acc = Signal(signed(aw + 7))
        m.d.sync += [s.ma.eq(s.mul_a), s.mb.eq(s.mul_b),
                     s.mr.eq((s.ma * s.mb + 128) >> 8)]

        s.new_code = Signal(data.ArrayLayout(unsigned(B), 3))
        for d in range(3):
            m.d.comb += s.new_code[d].eq(self._round_code(s.cur.x[d]))

        # Velocity/position update for the current dimension (used in update step 7). The sum
        # t0 + t1 + t2 is complete in acc (registered) before it: adding the last product here
        # put mr -> adder -> two saturations -> cur.x on the critical path (~24 MHz on the UP5K).
        x_d = s.cur.x[s.dim]
        s.v_new = Signal(signed(vw))
        s.x_sum = Signal(signed(vw + 1))
        s.x_new = Signal(unsigned(xw))
        m.d.comb += [
            s.v_new.eq(Mux(s.acc > cfg.v_max_q, cfg.v_max_q,
                           Mux(s.acc < -cfg.v_max_q, -cfg.v_max_q, s.acc))),
            s.x_sum.eq(x_d + s.v_new),
            s.x_new.eq(Mux(s.x_sum < 0, 0, Mux(s.x_sum > cfg.x_max_q, cfg.x_max_q, s.x_sum))),
        ]

    def _elab_outputs(self, m, s):
        """The component's outputs and the particle memory's address and write data."""
        m.d.comb += [
            self.cand_kp.eq(s.cand[0]), self.cand_ki.eq(s.cand[1]), self.cand_kd.eq(s.cand[2]),
            self.port.kp.eq(s.gb[0]), self.port.ki.eq(s.gb[1]), self.port.kd.eq(s.gb[2]),
            self.port.improved.eq(s.gbf < s.initf),
            self.eval_channel.eq(s.ch_r), self.eval_block.eq(s.blk_r),
            self.iteration.eq(s.iteration), self.particle.eq(s.particle),
            self.evals_nominal.eq(s.nominal), self.evals_actual.eq(s.actual),
            self.memo_hits.eq(s.hits),
            self.best_fitness.eq(s.gbf), self.init_fitness.eq(s.initf),
            self.cand_strobe.eq(s.cand_strobe),
            s.rd.addr.eq(s.particle),
            s.wr.addr.eq(s.particle),
            s.wr.data.eq(s.cur),
        ]
        m.d.sync += s.cand_strobe.eq(0)

    def _elab_memo(self, m, s):
        """The optional fitness memo (``s.memo``, None without one) and its default wiring."""
        cfg = self.config
        s.memo = None
        if cfg.memo_bits:
            m.submodules.memo = s.memo = FitnessMemo(gain_bits=cfg.gain_bits,
                                                     index_bits=cfg.memo_bits,
                                                     fitness_bits=cfg.fitness_bits)
            # The memo is addressed by the candidate, except in CAND, where it is looked up with
            # the code being formed so that the answer is there in EVAL (no extra cycle).
            m.d.comb += [s.memo.kp.eq(s.cand[0]), s.memo.ki.eq(s.cand[1]),
                         s.memo.kd.eq(s.cand[2]), s.memo.write_fitness.eq(s.fit_r)]

    def _elab_fsm_request(self, m, s):
        """FSM states IDLE (latch a request) and GEN (iteration 0: random code and velocity)."""
        cfg = self.config
        B, F = cfg.gain_bits, cfg.frac_bits
        rand = s.lfsr.value
        with m.State("IDLE"):
            with m.If(self.port.start):
                m.d.sync += [
                    s.init_r[0].eq(self.port.init_kp),
                    s.init_r[1].eq(self.port.init_ki),
                    s.init_r[2].eq(self.port.init_kd),
                    s.ch_r.eq(self.port.channel),
                    s.blk_r.eq(self.port.block),
                    s.particle.eq(0), s.iteration.eq(0), s.stall.eq(0), s.improved_iter.eq(0),
                    s.dim.eq(0), s.step.eq(0), s.nominal.eq(0), s.actual.eq(0), s.hits.eq(0),
                ]
                if cfg.local_dirs:
                    m.d.sync += s.local.eq(0)
                if s.memo is not None:
                    # The sweep runs while the baseline is generated and measured.
                    m.d.comb += s.memo.clear.eq(1)
                m.next = "GEN"

        # Iteration 0: random code and velocity per dimension (3 cycles per dimension, the LFSR
        # stepping in the first two). Step 0 takes the code and selects the velocity's product
        # from s(0); step 1 waits for the multiplier; step 2 stores its result.
        with m.State("GEN"):
            m.d.comb += [
                self.port.busy.eq(1),
                s.lfsr.enable.eq(s.step != 2),
                s.mul_a.eq(cfg.v_max_q),
                s.mul_b.eq(_signed_unit(rand[8:16])),
            ]
            with m.If(s.step == 0):
                code = Mux(s.particle == 0, s.init_r[s.dim], rand[:B])
                m.d.sync += [s.cur.x[s.dim].eq(code << F), s.step.eq(1)]
            with m.Elif(s.step == 1):
                m.d.sync += s.step.eq(2)
            with m.Else():
                m.d.sync += [s.cur.v[s.dim].eq(s.mr), s.step.eq(0)]
                with m.If(s.dim == 2):
                    m.d.sync += s.dim.eq(0)
                    m.next = "CAND"
                with m.Else():
                    m.d.sync += s.dim.eq(s.dim + 1)

    def _elab_fsm_evaluation(self, m, s):
        """FSM states CAND, EVAL, WAIT, CMP: show the candidate, get its fitness, update bests."""
        cfg = self.config
        memo = s.memo
        with m.State("CAND"):
            m.d.comb += self.port.busy.eq(1)
            if memo is not None:
                m.d.comb += [memo.kp.eq(s.new_code[0]), memo.ki.eq(s.new_code[1]),
                             memo.kd.eq(s.new_code[2])]
            m.d.sync += [s.cand.eq(s.new_code), s.cand_strobe.eq(1), s.nominal.eq(s.nominal + 1)]
            moved = s.new_code.as_value() != s.old_code.as_value()
            if cfg.skip_unmoved:
                with m.If((s.iteration != 0) & ~moved):
                    m.next = "WR"
                with m.Else():
                    m.next = "EVAL"
            else:
                m.next = "EVAL"

        with m.State("EVAL"):
            m.d.comb += self.port.busy.eq(1)
            if memo is not None:
                with m.If(memo.hit):
                    m.d.sync += [s.fit_r.eq(memo.hit_fitness), s.hits.eq(s.hits + 1)]
                    m.next = "CMP"
                with m.Else():
                    m.d.comb += self.eval_start.eq(1)
                    m.d.sync += s.actual.eq(s.actual + 1)
                    m.next = "WAIT"
                if cfg.local_ties:
                    # A move onto an equal fitness needs a new experiment (not a memo answer).
                    m.d.sync += s.measured.eq(~memo.hit)
            else:
                m.d.comb += self.eval_start.eq(1)
                m.d.sync += s.actual.eq(s.actual + 1)
                m.next = "WAIT"

        with m.State("WAIT"):
            m.d.comb += self.port.busy.eq(1)
            with m.If(self.fitness_valid):
                m.d.sync += s.fit_r.eq(self.fitness)
                m.next = "CMP"

        with m.State("CMP"):
            m.d.comb += self.port.busy.eq(1)
            compare = Const(1)
            if memo is not None:
                # Only the baseline can get here before the sweep ends; it waits, so that
                # its fitness is stored and every later lookup sees a clean memo.
                compare = ~memo.clearing
                m.d.comb += [self.memo_wait.eq(memo.clearing), memo.write.eq(compare)]
            if cfg.local_dirs:
                self._elab_compare_with_local(m, s, compare)
                return
            with m.If(compare):
                # Strict comparisons: a tie keeps the older best.
                with m.If((s.iteration == 0) | (s.fit_r < s.cur.pbf)):
                    m.d.sync += [s.cur.pb.eq(s.cand), s.cur.pbf.eq(s.fit_r)]
                with m.If((s.iteration == 0) & (s.particle == 0)):
                    m.d.sync += [s.gb.eq(s.cand), s.gbf.eq(s.fit_r), s.initf.eq(s.fit_r)]
                with m.Elif(s.fit_r < s.gbf):
                    m.d.sync += [s.gb.eq(s.cand), s.gbf.eq(s.fit_r), s.improved_iter.eq(1)]
                m.next = "WR"

    def _elab_fsm_sequencing(self, m, s):
        """FSM state WR: write the particle back, then next particle, next iteration or stop."""
        cfg = self.config
        P, I, S = cfg.particles, cfg.iterations, cfg.stall_iterations
        # Where the swarm phase ends: the local phase, or the result.
        after_swarm = "LINIT" if cfg.local_dirs else "DONE"
        with m.State("WR"):
            m.d.comb += [self.port.busy.eq(1), s.wr.en.eq(1)]
            spent = Const(0)
            if 0 < cfg.eval_budget < P * I or (cfg.local_dirs and cfg.eval_budget):
                spent = s.actual == cfg.eval_budget
            with m.If(spent):
                m.next = "DONE"
            if cfg.local_dirs and 0 < cfg.swarm_limit < cfg.eval_budget:
                # The swarm's share of the budget is spent: on to the local phase.
                with m.Elif(s.actual == cfg.swarm_limit):
                    m.next = after_swarm
            with m.Elif(s.particle == P - 1):
                m.d.sync += s.particle.eq(0)
                with m.If(s.iteration == 0):
                    if I == 1:
                        m.next = after_swarm
                    else:
                        m.d.sync += [s.iteration.eq(1), s.improved_iter.eq(0), s.stall.eq(0)]
                        m.next = "RD"
                with m.Else():
                    new_stall = Mux(s.improved_iter, 0, s.stall + 1)
                    stop = s.iteration == I - 1
                    if S:
                        stop = stop | (new_stall == S)
                    with m.If(stop):
                        m.next = after_swarm
                    with m.Else():
                        m.d.sync += [s.iteration.eq(s.iteration + 1), s.stall.eq(new_stall),
                                     s.improved_iter.eq(0)]
                        m.next = "RD"
            with m.Else():
                m.d.sync += s.particle.eq(s.particle + 1)
                with m.If(s.iteration == 0):
                    m.next = "GEN"
                with m.Else():
                    m.next = "RD"

    def _elab_fsm_update(self, m, s):
        """FSM states RD, LD, UPD: read a particle, then its swarm update through the multiplier."""
        cfg = self.config
        F = cfg.frac_bits
        rand = s.lfsr.value
        x_d, v_d = s.cur.x[s.dim], s.cur.v[s.dim]
        pb_d, gb_d = s.cur.pb[s.dim], s.gb[s.dim]
        with m.State("RD"):
            # The read port's address is `particle`; its data appears in the next cycle.
            m.d.comb += self.port.busy.eq(1)
            m.next = "LD"

        with m.State("LD"):
            m.d.comb += self.port.busy.eq(1)
            m.d.sync += [s.cur.eq(s.rd.data), s.dim.eq(0), s.step.eq(0)]
            for d in range(3):
                m.d.sync += s.old_code[d].eq(self._round_code(s.rd.data.x[d]))
            m.next = "UPD"

        # Iterations >= 1: eight cycles per dimension through the shared multiplier, whose
        # result is in mr two cycles after its operands are selected: the products selected in
        # steps 0..4 arrive in steps 2..6 and are summed in acc, step 7 saturates v and x. The
        # LFSR steps in steps 0..5 (6 steps per dimension, as the model's schedule has it):
        # step 0 sees s(0), step 1 sees s(1), so R2, the model's s(2) >> 8, is taken from the
        # LFSR's next state.
        rand_next = Mux(rand[0], (rand >> 1) ^ Const(lfsr_mask(LFSR_WIDTH), LFSR_WIDTH),
                        rand >> 1)
        with m.State("UPD"):
            m.d.comb += [self.port.busy.eq(1), s.lfsr.enable.eq(s.step < 6)]
            with m.Switch(s.step):
                with m.Case(0):     # c1 * R1
                    m.d.comb += [s.mul_a.eq(rand[:8]), s.mul_b.eq(cfg.c1_q)]
                with m.Case(1):     # c2 * R2
                    m.d.comb += [s.mul_a.eq(rand_next[8:16]), s.mul_b.eq(cfg.c2_q)]
                with m.Case(2):     # (c1 R1) * (pbest - x)
                    m.d.comb += [s.mul_a.eq((pb_d << F) - x_d), s.mul_b.eq(s.mr)]
                with m.Case(3):     # (c2 R2) * (gbest - x)
                    m.d.comb += [s.mul_a.eq((gb_d << F) - x_d), s.mul_b.eq(s.mr)]
                with m.Case(4):     # w * v; t1 arrives
                    m.d.comb += [s.mul_a.eq(v_d), s.mul_b.eq(cfg.w_q)]
                    m.d.sync += s.acc.eq(s.mr)
                with m.Case(5):     # t2 arrives
                    m.d.sync += s.acc.eq(s.acc + s.mr)
                with m.Case(6):     # t0 arrives
                    m.d.sync += s.acc.eq(s.acc + s.mr)
                with m.Case(7):     # saturate v, then x
                    m.d.sync += [s.cur.v[s.dim].eq(s.v_new), s.cur.x[s.dim].eq(s.x_new)]
            with m.If(s.step == 7):
                m.d.sync += s.step.eq(0)
                with m.If(s.dim == 2):
                    m.d.sync += s.dim.eq(0)
                    m.next = "CAND"
                with m.Else():
                    m.d.sync += s.dim.eq(s.dim + 1)
            with m.Else():
                m.d.sync += s.step.eq(s.step + 1)

    def _elab_local_datapath(self, m, s):
        """The local phase's candidate: the global best moved ``lstep`` codes along direction
        ``lk`` of :data:`LOCAL_DIRECTIONS` (``s.lcand``), and whether it is inside the code range
        (``s.lvalid``)."""
        cfg = self.config
        B = cfg.gain_bits
        top = (1 << B) - 1
        s.lcand = Signal(data.ArrayLayout(unsigned(B), 3))
        s.lvalid = Signal()
        up = [Signal(name=f"lup{d}") for d in range(3)]
        down = [Signal(name=f"ldown{d}") for d in range(3)]
        with m.Switch(s.lk):
            for k, vec in enumerate(LOCAL_DIRECTIONS[:cfg.local_dirs]):
                with m.Case(k):
                    m.d.comb += [up[d].eq(vec[d] > 0) for d in range(3)]
                    m.d.comb += [down[d].eq(vec[d] < 0) for d in range(3)]
        ok = []
        for d in range(3):
            g = s.gb[d]
            m.d.comb += s.lcand[d].eq(Mux(up[d], g + s.lstep, Mux(down[d], g - s.lstep, g)))
            ok.append(~(up[d] & (g > top - s.lstep)) & ~(down[d] & (g < s.lstep)))
        m.d.comb += s.lvalid.eq(ok[0] & ok[1] & ok[2])

    def _elab_local_advance(self, m, s):
        """A failed (or skipped) direction: the next one; after ``local_dirs`` failures in a
        row the next step size from direction 0; after the largest step size, the result."""
        cfg = self.config
        n_dirs = cfg.local_dirs
        with m.If(s.lfails + 1 < n_dirs):
            m.d.sync += [s.lfails.eq(s.lfails + 1),
                         s.lk.eq(Mux(s.lk == n_dirs - 1, 0, s.lk + 1))]
        with m.Elif(s.lstep < cfg.local_steps):
            m.d.sync += [s.lfails.eq(0), s.lk.eq(0), s.lstep.eq(s.lstep + 1)]
        with m.Else():
            m.next = "DONE"

    def _elab_compare_with_local(self, m, s, compare):
        """CMP of a tuner with the local phase: the swarm's compare as without it, or the local
        phase's (move onto a strictly better neighbour, or with ``local_ties`` onto an equal one
        that took a plant experiment; else the next direction; stop at the budget). One write
        port for the global best serves both (it halves the best's multiplexers)."""
        cfg = self.config
        better = s.fit_r < s.gbf
        baseline = (s.iteration == 0) & (s.particle == 0)
        move = better
        if cfg.local_ties:
            move = better | (s.measured & (s.fit_r == s.gbf))
        with m.If(compare & Mux(s.local, move, baseline | better)):
            m.d.sync += [s.gb.eq(s.cand), s.gbf.eq(s.fit_r)]
        with m.If(compare & ~s.local):
            # Strict comparisons: a tie keeps the older best.
            with m.If((s.iteration == 0) | (s.fit_r < s.cur.pbf)):
                m.d.sync += [s.cur.pb.eq(s.cand), s.cur.pbf.eq(s.fit_r)]
            with m.If(baseline):
                m.d.sync += s.initf.eq(s.fit_r)
            with m.Elif(better):
                m.d.sync += s.improved_iter.eq(1)
            m.next = "WR"
        with m.If(s.local):
            m.next = "LCAND"
            with m.If(move):
                m.d.sync += s.lfails.eq(0)
                with m.If(s.lstep != 1):
                    m.d.sync += [s.lstep.eq(1), s.lk.eq(0)]
            with m.Else():
                self._elab_local_advance(m, s)
            with m.If(s.actual == cfg.eval_budget):
                m.next = "DONE"

    def _elab_fsm_local(self, m, s):
        """FSM states LINIT (enter the local phase: one more row of the history) and LCAND
        (show the neighbour, or skip it when it leaves the code range)."""
        with m.State("LINIT"):
            m.d.comb += self.port.busy.eq(1)
            m.d.sync += [s.iteration.eq(s.iteration + 1), s.particle.eq(0), s.lk.eq(0),
                         s.lfails.eq(0), s.lstep.eq(1), s.local.eq(1)]
            m.next = "LCAND"

        with m.State("LCAND"):
            m.d.comb += self.port.busy.eq(1)
            with m.If(s.lvalid):
                if s.memo is not None:
                    m.d.comb += [s.memo.kp.eq(s.lcand[0]), s.memo.ki.eq(s.lcand[1]),
                                 s.memo.kd.eq(s.lcand[2])]
                m.d.sync += [s.cand.eq(s.lcand), s.cand_strobe.eq(1),
                             s.nominal.eq(s.nominal + 1)]
                m.next = "EVAL"
            with m.Else():
                self._elab_local_advance(m, s)

    def _elab_fsm_result(self, m, s):
        """FSM state DONE: one cycle of ``done`` with the result on the port, then IDLE."""
        with m.State("DONE"):
            m.d.comb += [self.port.busy.eq(1), self.port.done.eq(1)]
            m.next = "IDLE"


def _signed_unit(byte):
    """``2 * byte - 256``: the LFSR byte as a signed Q1.8 fraction in [-1, 254/256] (for the
    random initial velocity ``mulr(v_max_q, 2 * byte - 256)``)."""
    return (byte << 1) - Const(256, 10)    # unsigned - unsigned is signed in Amaranth
