"""``SwarmPidCore``: the digital core of the chip, top module ``swarmpid_core`` in Verilog.

It joins the blocks of the paper's Fig. 7: per-channel sample prescalers, the decoder/allocator
that connects PID blocks to disturbed channels, the control box with its 2-tier FSMs and tuner
queue, the per-block gain registers (the switch controls of the R/C banks), a per-channel gain
store, and either the on-chip PSO tuner or a tuner port brought out to the pins.
"""

from types import MappingProxyType

from amaranth.hdl import Const, Module, Mux, Signal
from amaranth.lib import data, wiring
from amaranth.lib.cdc import FFSynchronizer
from amaranth.lib.wiring import In, Out, connect

from .allocator import Allocator
from .control_box import BlockState, ControlBox
from .fitness_accumulator import FitnessAccumulator
from .gain_registers import GainRegisters
from .live_experiment import LiveExperiment, Phase
from .pso_tuner import PsoTuner, pso_preset
from .signatures import tuner_port_signature
from .tune_confirmation import TuneConfirmation
from .two_step_experiment import TwoStepExperiment
from .validation import check_int

__all__ = ["SwarmPidCore", "check_core_params", "resolve_fault_retry", "FAULT_RETRY_T_O",
           "LIVE_EXPERIMENT_KEYS", "DEFAULT_INPUT_SYNC", "DEFAULT_SWITCH_REGS", "PLAIN_CORE"]

#: The default ``fault_retry`` in units of ``t_o``: a channel given up may request again after
#: this many times the PID's own budget. A retried channel requests like any other, so the
#: others' waiting bound D is unchanged (``tests/test_faults.py``); the multiple only sets how
#: much of the shared blocks' time a plant that stays broken can take (one give-up cycle, about
#: ``max_retunes`` tunes, per ``FAULT_RETRY_T_O * t_o`` ticks of quiet), against how soon a
#: plant that recovered while its driver sat on a rail is served again.
FAULT_RETRY_T_O = 4

#: The :class:`~hdl.live_experiment.LiveExperiment` parameters ``live_experiment`` may set,
#: and the core's own ``guard_codes`` (who holds the loop during a guard).
LIVE_EXPERIMENT_KEYS = ("guard_ticks", "guard_timeout", "trip_ticks", "guard_codes", "confirm",
                        "invalidate_timeouts", "small_guard_shift", "channel_guard_shifts")
#: ``live_experiment["guard_codes"]``: the channel's stored (incumbent) codes, or the best codes
#: with integral action measured so far in this tune (a guard register beside the tuner).
GUARD_CODES = ("incumbent", "best")
#: With ``confirm``, the confirmation's guards wait ``guard_ticks << 2`` quiet ticks and time out
#: after ``guard_timeout << 2`` (:class:`~hdl.live_experiment.LiveExperiment` ``long_shift``).
CONFIRM_LONG_SHIFT = 2


def _check_live_experiment(live, tuner, fitness, channels):
    """Validate ``SwarmPidCore(live_experiment=...)``; return a new dict or None."""
    if live is None:
        return None
    if not isinstance(live, dict):
        raise TypeError(f"SwarmPidCore live_experiment must be None or a dict of "
                        f"LiveExperiment parameters ({', '.join(LIVE_EXPERIMENT_KEYS)}), "
                        f"not {live!r}")
    if tuner != "pso" or fitness != "accumulator":
        raise ValueError(f"SwarmPidCore live_experiment needs tuner='pso' and "
                         f"fitness='accumulator', not tuner={tuner!r}, fitness={fitness!r}")
    for key in live:
        if key == "fitness_bits":
            raise ValueError("SwarmPidCore live_experiment must not set 'fitness_bits': it "
                             "follows the core's own parameter")
        if key not in LIVE_EXPERIMENT_KEYS:
            raise ValueError(f"SwarmPidCore live_experiment has no parameter {key!r} (it "
                             f"takes {', '.join(LIVE_EXPERIMENT_KEYS)})")
    live = dict(live)
    policy = live.get("guard_codes", GUARD_CODES[0])
    if policy not in GUARD_CODES:
        raise ValueError(f"SwarmPidCore live_experiment guard_codes must be one of "
                         f"{', '.join(GUARD_CODES)}, not {policy!r}")
    live["guard_codes"] = policy
    for key in ("confirm", "invalidate_timeouts"):
        flag = live.get(key, False)
        if not isinstance(flag, bool):
            raise TypeError(f"SwarmPidCore live_experiment {key} must be a bool, not {flag!r}")
        live[key] = flag
    live["small_guard_shift"] = check_int("SwarmPidCore", "live_experiment small_guard_shift",
                                          live.get("small_guard_shift", 0), 0, 4)
    shifts = live.get("channel_guard_shifts")
    if shifts is None:
        shifts = (0,) * channels
    what = f"None or a sequence of {channels} integers in 0..4 (one per channel)"
    if isinstance(shifts, (str, bytes, dict)) or not hasattr(shifts, "__len__"):
        raise TypeError(f"SwarmPidCore live_experiment channel_guard_shifts must be {what}, "
                        f"not {shifts!r}")
    if len(shifts) != channels:
        raise ValueError(f"SwarmPidCore live_experiment channel_guard_shifts must be {what}, "
                         f"not {len(shifts)} of them")
    live["channel_guard_shifts"] = tuple(
        check_int("SwarmPidCore", f"live_experiment channel_guard_shifts[{n}]", k, 0, 4)
        for n, k in enumerate(shifts))
    return live


def check_input_sync(owner, input_sync):
    """``input_sync``: 0 (no synchroniser) or 2..4 flip-flop stages."""
    v = check_int(owner, "input_sync", input_sync, 0, 4,
                  what="0 or an integer in 2..4 (synchroniser stages)")
    if v == 1:
        raise ValueError(f"{owner} input_sync must be 0 or an integer in 2..4 (synchroniser "
                         f"stages), not 1: one flop does not give a metastable state time to "
                         f"resolve")
    return v


#: The core's default ``input_sync`` and ``switch_regs``: the chip as it is taped out
#: (2-flop synchronisers on the asynchronous comparator inputs, switch controls from
#: flip-flops), as ``swarmpid verilog``/``build`` generate it. ``input_sync=0,
#: switch_regs=False`` is the plain logic of the paper's timing (the formal proofs use it).
DEFAULT_INPUT_SYNC, DEFAULT_SWITCH_REGS = 2, True

#: The options of the plain core: no synchronisers, combinational switch controls. The logic
#: of the paper's timing, which the formal proofs, the invariant runs' exact bounds and the
#: testbenches' recorded streams state (``SwarmPidCore(**PLAIN_CORE, ...)``).
PLAIN_CORE = MappingProxyType({"input_sync": 0, "switch_regs": False})


def check_switch_regs(owner, switch_regs):
    """``switch_regs``: a bool."""
    if not isinstance(switch_regs, bool):
        raise TypeError(f"{owner} switch_regs must be a bool, not {switch_regs!r}")
    return switch_regs


def resolve_fault_retry(owner, fault_retry, t_o):
    """The core's ``fault_retry`` in ticks: ``fault_retry`` checked, or the default for ``None``.

    >>> resolve_fault_retry("SwarmPidCore", None, 64)
    256
    >>> resolve_fault_retry("SwarmPidCore", 0, 64)
    0
    """
    if fault_retry is None:
        if isinstance(t_o, bool) or not isinstance(t_o, int) or t_o < 1:
            return 0    # the control box rejects t_o with its own message
        return min(FAULT_RETRY_T_O * t_o, 1 << 24)
    return check_int(owner, "fault_retry", fault_retry, 0, 1 << 24,
                     what="an integer in 0..16777216 (ticks; 0 = never)")


def check_core_params(channels, pid_blocks, gain_bits, sample_div, initial_gains,
                      owner="SwarmPidCore"):
    """Validate the core's own parameters; return ``(sample_div, initial_gains)`` normalised
    to one entry per channel."""
    check_int(owner, "channels", channels, 1, 16)
    check_int(owner, "pid_blocks", pid_blocks, 1, channels,
              what=f"an integer in 1..channels (1..{channels})")
    check_int(owner, "gain_bits", gain_bits, 2, 8)
    if isinstance(sample_div, int) and not isinstance(sample_div, bool):
        sample_div = (sample_div,) * channels
    if not isinstance(sample_div, (tuple, list)) or len(sample_div) != channels:
        raise ValueError(f"{owner} sample_div must be an integer or one integer per channel "
                         f"({channels}), not {sample_div!r}")
    for d in sample_div:
        check_int(owner, "sample_div", d, 1, 1 << 24,
                  what="an integer in 1..16777216 (clocks per tick)")
    top = (1 << gain_bits) - 1
    if initial_gains is None:
        # Mid-scale codes: a neutral start that the tuner improves on, and which lies inside
        # every channel's bank range by construction.
        initial_gains = ((top + 1) // 2,) * 3
    if (isinstance(initial_gains, (tuple, list)) and len(initial_gains) == 3
            and all(isinstance(c, int) for c in initial_gains)):
        initial_gains = (tuple(initial_gains),) * channels
    if (not isinstance(initial_gains, (tuple, list)) or len(initial_gains) != channels
            or not all(isinstance(g, (tuple, list)) and len(g) == 3 for g in initial_gains)):
        raise ValueError(f"{owner} initial_gains must be one (kp, ki, kd) code triple, or one "
                         f"per channel ({channels}), not {initial_gains!r}")
    for g in initial_gains:
        for c in g:
            check_int(owner, "initial_gains", c, 0, top, what=f"codes in 0..{top}")
    return tuple(sample_div), tuple(tuple(g) for g in initial_gains)


class SwarmPidCore(wiring.Component):
    """The chip's digital core.

    Data path, per clock cycle:

    * each channel's prescaler produces ``tick[n]``, one strobe every ``sample_div[n]`` clocks:
      the analog sample instants of that channel (a slow thermal plant and a fast gyro loop share
      one clock this way);
    * ``request[n] = out_of_band[n] & ~served[n] & ~faulted[n]`` goes to the :class:`Allocator`,
      whose one-hot ``select`` lines are the analog multiplexer's switch controls;
    * when the allocator assigns channel ``n`` to block ``m``, the block's
      :class:`GainRegisters` load channel ``n``'s codes from the gain store (each channel keeps
      its own tuned gains, whichever block serves it; see ``docs/architecture.md``);
    * the :class:`ControlBox` sees the served channel's comparator bit and ticks, runs the
      2-tier FSM, and hands blocks that miss ``t_o`` to the tuner;
    * while block ``m`` is being tuned, its switch outputs show the tuner's candidate codes
      (``online`` evaluation: candidates go into the live loop, paper Fig. 10); a result that
      beats the old codes is written to the block's registers and to the channel's store;
    * with ``live_experiment``, each of those plant experiments is a self-applied test step
      (:class:`~hdl.live_experiment.LiveExperiment`): ``test_offset`` asks the analog side to
      lower the evaluated channel's reference by its test step while the block shows its own
      (incumbent) codes, until the comparator has tripped and been quiet again (the guard);
      then the reference returns, the candidate codes go onto the switches and the
      accumulator's window opens (``measure_start``). Every candidate, and the start codes
      measured first for do-no-harm, answers the same step from near rest;
    * a channel given up by the control box (``fault``) is flagged in ``faulted[n]`` and not
      served again until its comparator is quiet on one of its ticks, or, with
      ``fault_retry`` > 0, until ``fault_retry`` of its ticks have passed: then it may request
      again (its driver holds whatever the failed attempt left, so without a retry a channel
      whose plant recovers while its output sits on a rail is never served again).

    Parameters
    ----------
    channels : int
        Number of sensor channels N, 1..16 (default 3: motor, thermal, gyro).
    pid_blocks : int
        Number of analog PID blocks M, 1..channels (default 1).
    gain_bits : int
        Bits per gain code B, 2..8 (default 4, the paper's).
    t_o, settle, max_retunes : int
        Control-box timing in ticks of the served channel; see :class:`ControlBox`.
    fault_retry : int, optional
        Ticks of a given-up channel after which it is unmasked even if its comparator is not
        quiet, 0..16777216; 0 = never (only a quiet tick unmasks it: the paper's policy, under
        which a channel whose driver was left on a rail may never be served again). Default
        (None): :data:`FAULT_RETRY_T_O` x ``t_o``, see :func:`resolve_fault_retry`.
    sample_div : int or sequence of int
        Clock cycles per sample tick, one value for all channels or one per channel.
    initial_gains : (int, int, int) or sequence of them, optional
        Reset codes (kp, ki, kd) of the gain store, for all channels or per channel.
        Default: mid-scale.
    tuner : {"pso", "external"}
        ``"pso"`` (default): the on-chip :class:`~hdl.pso_tuner.PsoTuner` serves the control
        box's queue. ``"external"`` brings the tuner port out as ``tuner`` instead (a testbench
        or an off-chip tuner drives it).
    tuners : int
        T, the number of tuner ports, 1..M (default 1, the paper's one shared tuner). T > 1
        needs ``tuner="external"``: the control box hands the FIFO's head to the lowest free
        tuner (:class:`~hdl.control_box.ControlBox`) and ``tuner`` is an array of T ports.
    pso : dict, optional
        :class:`~hdl.pso_tuner.PsoTuner` parameters (``particles``, ``iterations``, ``w``,
        ``seed``, ``skip_unmoved``, ...); default the ``paper`` preset. ``gain_bits`` and
        ``channels`` follow the core's.
    fitness : {"accumulator", "external"}
        ``"accumulator"`` (default, the chip): a :class:`~hdl.fitness_accumulator.
        FitnessAccumulator` counts the 1-bit sensor streams ``err_bit``/``ovs_bit`` of the block
        under tuning on its channel's ticks. ``"external"``: the fitness comes in on
        ``fitness_valid``/``fitness`` (replica studies and synthetic-fitness testbenches).
    window : int
        Ticks per evaluation window W of the accumulator.
    beta_shift, alpha_shift : int
        Fitness weights as shifts (0, 0: the paper's equal weights).
    late_weights : bool
        The accumulator counts error ticks in the window's second half twice and in its last
        quarter four times (:class:`~hdl.fitness_accumulator.FitnessAccumulator`); False
        (default): the paper's plain count. Only with ``fitness="accumulator"`` and the PSO
        tuner.
    two_step : bool
        Every evaluation is two plant experiments with the candidate's codes, the channel's
        step and then a small step (``small_step`` high: the analog side scales its reference
        step), the tuner answered with the sum of the two fitness counts
        (:class:`~hdl.two_step_experiment.TwoStepExperiment`); ``eval_start`` then pulses
        once per experiment. False (default): one experiment. Needs the PSO tuner and the
        accumulator. With ``live_experiment`` each of the two is a guarded test step (the
        second one while ``small_step`` is high: the analog side then applies the small test
        step as its offset), under the same guard codes: the guard register and the
        confirmation take the evaluation's sum, timed out if either guard was.
    stress_step : bool
        With ``two_step``: a third experiment per evaluation, the small step again with
        ``stress_step`` high (the analog side multiplies the error's gain at the PID block's
        input, one switched resistor in its input stage; objective ``small-late3-x2``), its count added
        (timed out if any of the three guards was). False (default): two experiments.
    input_sync : int
        Flip-flop stages of a synchroniser (:class:`amaranth.lib.cdc.FFSynchronizer`) on
        every input from the analog side (``out_of_band``, ``err_bit``, ``ovs_bit``): the
        comparators are asynchronous to the clock, and a metastable ``out_of_band`` seen
        differently by two flops could give the allocator two grants. 2 (default,
        :data:`DEFAULT_INPUT_SYNC`), 3, 4, or 0 (none: the plain logic, the paper's timing;
        what the formal proofs take). The control path then behaves exactly as the
        unsynchronised one fed ``out_of_band`` ``input_sync`` clocks later; the accumulator's
        start and sample strobes are delayed as much as the sensor bits, so each window
        counts the same samples of the experiment (the answer reaches the tuner
        ``input_sync`` clocks later).
    switch_regs : bool
        Drive the outputs to analog switches (``select``, ``kp``/``ki``/``kd``,
        ``test_offset``, ``small_step``) from flip-flops, one clock after the logic decides
        it. The registered codes are the ones the gain registers take in that cycle, so a
        block's banks only ever show its channel's stored codes, a tune's candidate or its
        result: without the stage, a newly assigned block shows the previous channel's codes
        for one cycle and a tune's result follows a one-cycle flash of the old codes. Select
        and codes move together, so the allocator's break-before-make holds at the switches;
        the accumulator's strobes take the extra clock as they take ``input_sync``'s. True
        (default, :data:`DEFAULT_SWITCH_REGS`, as ``swarmpid verilog`` generates it) or False
        (the plain core: the switches driven by the logic's combinational nets).
    fitness_bits : int
        Width of the fitness word.
    live_experiment : dict, optional
        None (default): the candidate codes go onto the switches for the whole tune and the
        window opens at ``eval_start`` (the live loop as the last candidate left it). A dict of
        :class:`~hdl.live_experiment.LiveExperiment` parameters (``guard_ticks``,
        ``guard_timeout``, ``trip_ticks``, in ticks of the tuned channel; ``{}`` = its
        defaults): every plant experiment is a test step with a settle guard (class
        docstring), and ``guard_codes`` says who holds the loop during the guard:
        ``"incumbent"`` (default) the channel's stored codes; ``"best"`` a guard register of
        the best codes with integral action (Ki code > 0) answered so far in this tune, ties
        keeping the older, emptied by a guard time-out (then each candidate guards its own
        experiment until the next valid answer with Ki > 0; the tune's first experiment, the
        baseline, is guarded by the stored codes). ``confirm=True`` puts a
        :class:`~hdl.tune_confirmation.TuneConfirmation` on the tuner port: a claimed
        improvement is installed only after the start codes and the result, re-measured back
        to back (guarded as the tune's last experiments were, with four times the quiet ticks
        and time-out), confirm it strictly.
        ``invalidate_timeouts=True``: an experiment whose guard timed out answers the tuner
        with the worst fitness (all ones), so it can neither become the best nor beat the
        baseline (the confirmation re-measures a start whose own guard timed out).
        ``small_guard_shift`` (0..4, default 0; needs ``two_step``): the guards before the
        small and stress experiments wait ``guard_ticks << small_guard_shift`` quiet ticks and
        time out after ``guard_timeout << small_guard_shift`` (their windows count a fraction
        of the large step, so the large guard's residual weighs more; a confirmation's guards
        stay the confirmation's).
        ``channel_guard_shifts`` (one shift 0..4 per channel, default all 0): a guard on
        channel ``n`` is ``2**channel_guard_shifts[n]`` times as long again, quiet ticks and
        time-out (on top of the confirmation's or the small step's factor): a slow plant needs
        more of its own ticks to come to rest than a fast one (the thermal channel's 400
        quiet ticks against the motor's and gyro's 200, :mod:`tb.bridge.mixed_signal`).
        Only with ``tuner="pso"`` and ``fitness="accumulator"``.

    Attributes
    ----------
    out_of_band : In(N)
        Per-channel disturbance (window) comparators: 1 = error outside the band.
    select : Out(ArrayLayout(N, M))
        Per block, one-hot analog multiplexer select lines (zero when free).
    kp, ki, kd : Out(ArrayLayout(B, M))
        Per block, the codes on its R/C bank switches.
    busy : Out(M)
        Block ``m`` serves a channel.
    state : Out(ArrayLayout(BlockState, M))
        Control-box state per block.
    tuning : Out(M)
        Block ``m`` is being tuned.
    tick : Out(N)
        The per-channel sample strobes (for the analog side and for monitors).
    faulted : Out(N)
        Channel ``n`` was given up after ``max_retunes`` tunings and is masked.
    store_kp, store_ki, store_kd : Out(ArrayLayout(B, N))
        The per-channel gain store.
    tuner : Out(tuner_port_signature(N, B))
        Control side of the tuner port (``tuner="external"`` only; with T > 1 tuners an
        array of T ports, ``tuner[t]``).
    err_bit, ovs_bit : In(M)
        Per block, the 1-bit delta-sigma streams of ``|e|`` and of the held overshoot of the
        loop it closes (``tuner="pso"``, ``fitness="accumulator"``).
    fitness_valid, fitness : In(1), In(fitness_bits)
        The fitness of the candidate on ``cand_k*`` (``fitness="external"``).
    eval_start : Out(1)
        Strobe: a plant experiment with the candidate codes begins (``tuner="pso"``; with
        ``two_step`` twice per evaluation).
    small_step : Out(1)
        ``two_step`` only: the current experiment is the small step.
    stress_step : Out(1)
        ``stress_step`` only: the current experiment is the stressed small step.
    cand_kp, cand_ki, cand_kd : Out(B)
        The tuner's candidate codes; block ``m`` shows them while ``tuning[m]``.
    cand_strobe : Out(1)
        Strobe: a new particle candidate (evaluated or skipped) is on ``cand_k*``.
    eval_channel : Out(range(max(N, 2)))
        The channel being tuned.
    tuner_busy : Out(1)
        The tuner is running.
    iteration, particle : Out(8), Out(6)
        Where the swarm is.
    evals_nominal, evals_actual : Out
        Evaluation slots passed and plant experiments made in the current (or last) tune.
    best_fitness, init_fitness : Out(fitness_bits)
        Fitness of the global best and of the channel's codes before the tune.
    result_kp, result_ki, result_kd, improved : Out(B), Out(1)
        The last tune's result and whether it beat the channel's codes (held after it ends).
    test_offset : Out(N)
        ``live_experiment`` only: bit ``n`` is 1 while channel ``n``'s reference is to be
        lowered by its test step (the guard phase of an experiment on ``n``).
    experiment_phase : Out(Phase)
        ``live_experiment`` only: the :class:`~hdl.live_experiment.Phase` (IDLE, GUARD,
        MEASURE) of the current experiment.
    guard_timed_out : Out(1)
        ``live_experiment`` only: the last guard ended on ``guard_timeout``, not settled
        (held until the next experiment starts).
    comparator_stuck : Out(N)
        ``live_experiment`` only: sticky per channel. Bit ``n`` is set when an experiment on
        channel ``n`` finds its comparator stuck (no trip within ``trip_ticks`` ticks of the
        test step) and cleared when a later experiment on ``n`` trips it (or by reset).
    measure_start : Out(1)
        ``live_experiment`` only: strobe in the first cycle of the measured window (the
        accumulator's ``start``; its first counted sample is the next tick).

    Raises
    ------
    TypeError, ValueError
        For a parameter of the wrong type or out of range (messages name the parameter),
        e.g. ``"SwarmPidCore live_experiment needs tuner='pso' and fitness='accumulator',
        not tuner='external', fitness='accumulator'"``.
    """

    def __init__(self, channels=3, pid_blocks=1, gain_bits=4, t_o=64, settle=8, max_retunes=3,
                 sample_div=1, initial_gains=None, tuner="pso", pso=None,
                 fitness="accumulator", window=256, beta_shift=0, alpha_shift=0,
                 fitness_bits=16, fault_retry=None, live_experiment=None, late_weights=False,
                 two_step=False, input_sync=DEFAULT_INPUT_SYNC,
                 switch_regs=DEFAULT_SWITCH_REGS, stress_step=False, tuners=1):
        sample_div, initial_gains = check_core_params(channels, pid_blocks, gain_bits,
                                                      sample_div, initial_gains)
        self.input_sync = check_input_sync("SwarmPidCore", input_sync)
        self.switch_regs = check_switch_regs("SwarmPidCore", switch_regs)
        self.fault_retry = resolve_fault_retry("SwarmPidCore", fault_retry, t_o)
        if tuner not in ("pso", "external"):
            raise ValueError(f"SwarmPidCore tuner must be 'pso' or 'external', not {tuner!r}")
        if tuners != 1 and tuner != "external":
            # T on-chip PSO tuners would each need their own experiment path (accumulator,
            # live experiment, bridge port); only the external form is built.
            raise ValueError(f"SwarmPidCore tuners={tuners!r} needs tuner='external' (the "
                             f"on-chip PSO tuner is built once)")
        if fitness not in ("accumulator", "external"):
            raise ValueError(f"SwarmPidCore fitness must be 'accumulator' or 'external', "
                             f"not {fitness!r}")
        self.fitness_kind = fitness
        live = _check_live_experiment(live_experiment, tuner, fitness, channels)
        self._pso = self._acc = self._live = self._confirm = self._two = None
        if tuner == "pso":
            params = dict(pso_preset("paper")) if pso is None else dict(pso)
            for key in ("gain_bits", "channels", "fitness_bits"):
                if key in params:
                    raise ValueError(f"SwarmPidCore pso must not set {key!r}: it follows the "
                                     f"core's own parameter")
            self._pso = PsoTuner(gain_bits=gain_bits, channels=channels,
                                 fitness_bits=fitness_bits, **params)
            if fitness == "accumulator":
                self._acc = FitnessAccumulator(window, beta_shift, alpha_shift, fitness_bits,
                                               late_weights=late_weights)
        if not isinstance(two_step, bool):
            raise TypeError(f"SwarmPidCore two_step must be a bool, not {two_step!r}")
        if not isinstance(stress_step, bool):
            raise TypeError(f"SwarmPidCore stress_step must be a bool, not {stress_step!r}")
        if stress_step and not two_step:
            raise ValueError("SwarmPidCore stress_step needs two_step (the stress experiment "
                             "is the small step at the stressed gain)")
        if live is not None and live["small_guard_shift"] and not two_step:
            raise ValueError("SwarmPidCore live_experiment small_guard_shift needs two_step "
                             "(it lengthens the small step's guards)")
        if two_step:
            if self._acc is None:
                raise ValueError("SwarmPidCore two_step needs tuner='pso' and "
                                 "fitness='accumulator'")
            self._two = TwoStepExperiment(fitness_bits, stress=stress_step)
        if late_weights is not False and self._acc is None:
            raise ValueError(f"SwarmPidCore late_weights needs tuner='pso' and "
                             f"fitness='accumulator', not tuner={tuner!r}, fitness={fitness!r}")
        self.channels, self.pid_blocks, self.gain_bits = channels, pid_blocks, gain_bits
        self.sample_div, self.initial_gains = sample_div, initial_gains
        self.tuner_kind = tuner
        # Built here, not in elaborate(), so that their parameter checks run at construction
        # and the CLI can report a bad t_o before anything is generated.
        self._allocator = Allocator(channels, pid_blocks)
        self._control = ControlBox(channels, pid_blocks, gain_bits, t_o=t_o, settle=settle,
                                   max_retunes=max_retunes, tuners=tuners)
        self.tuners = tuners
        if live is not None:
            # after the control box: a bad settle (the bridge's default guard_ticks) is
            # reported as the control box's parameter
            self._build_live(live, gain_bits, fitness_bits)
        self.t_o, self.settle, self.max_retunes = t_o, settle, max_retunes
        n, m, b = channels, pid_blocks, gain_bits
        members = {
            "out_of_band": In(n),
            "select": Out(data.ArrayLayout(n, m)),
            "kp": Out(data.ArrayLayout(b, m)),
            "ki": Out(data.ArrayLayout(b, m)),
            "kd": Out(data.ArrayLayout(b, m)),
            "busy": Out(m),
            "state": Out(data.ArrayLayout(BlockState, m)),
            "tuning": Out(m),
            "tick": Out(n),
            "faulted": Out(n),
            "store_kp": Out(data.ArrayLayout(b, n)),
            "store_ki": Out(data.ArrayLayout(b, n)),
            "store_kd": Out(data.ArrayLayout(b, n)),
        }
        if tuner == "external":
            port = Out(tuner_port_signature(n, b))
            members["tuner"] = port if tuners == 1 else port.array(tuners)
        else:
            t = self._pso
            if fitness == "accumulator":
                members["err_bit"] = In(m)
                members["ovs_bit"] = In(m)
            else:
                members["fitness_valid"] = In(1)
                members["fitness"] = In(fitness_bits)
            members.update({
                "eval_start": Out(1),
                "cand_kp": Out(b), "cand_ki": Out(b), "cand_kd": Out(b),
                "cand_strobe": Out(1),
                "eval_channel": Out(range(max(n, 2))),
                "tuner_busy": Out(1),
                "iteration": Out(8),
                "particle": Out(6),
                "evals_nominal": Out(t.evals_nominal.shape()),
                "evals_actual": Out(t.evals_actual.shape()),
                "best_fitness": Out(fitness_bits),
                "init_fitness": Out(fitness_bits),
                "result_kp": Out(b), "result_ki": Out(b), "result_kd": Out(b),
                "improved": Out(1),
            })
            if self._live is not None:
                members.update({
                    "test_offset": Out(n),
                    "experiment_phase": Out(Phase),
                    "guard_timed_out": Out(1),
                    "comparator_stuck": Out(n),
                    "measure_start": Out(1),
                })
            if self._two is not None:
                members["small_step"] = Out(1)
                if self._two.has_stress:
                    members["stress_step"] = Out(1)
            if self._confirm is not None:
                members.update({
                    "confirm_active": Out(1),
                    "confirm_start_fitness": Out(fitness_bits),
                    "confirm_result_fitness": Out(fitness_bits),
                })
        super().__init__(members)

    def _build_live(self, live, gain_bits, fitness_bits):
        """The :class:`~hdl.live_experiment.LiveExperiment` (and the confirmation) of a checked
        ``live_experiment`` dict."""
        self._guard_codes = live.pop("guard_codes")
        self._confirm = TuneConfirmation(gain_bits, fitness_bits) if live.pop("confirm") \
            else None
        self._invalidate_timeouts = live.pop("invalidate_timeouts")
        # the confirmation's two guards are CONFIRM_LONG_SHIFT-fold longer (near rest); the
        # small (and stress) steps' guards small_guard_shift-fold
        small_shift = live.pop("small_guard_shift")
        # all-zero channel shifts build no channel input: the block as before
        self._channel_guard_shifts = live.pop("channel_guard_shifts")
        chan_shifts = self._channel_guard_shifts if any(self._channel_guard_shifts) else None
        self._live = LiveExperiment(fitness_bits=fitness_bits, **live,
                                    long_shift=CONFIRM_LONG_SHIFT if self._confirm else 0,
                                    small_shift=small_shift, channel_shifts=chan_shifts)

    @property
    def live_experiment(self):
        """The live experiment's parameters with every default filled in (``guard_ticks``,
        ``guard_timeout``, ``trip_ticks``, ``guard_codes``, ``confirm``,
        ``invalidate_timeouts``, ``small_guard_shift``, ``channel_guard_shifts``), or None
        when it is off."""
        if self._live is None:
            return None
        params = {key: getattr(self._live, key) for key in LIVE_EXPERIMENT_KEYS[:3]}
        params["guard_codes"] = self._guard_codes
        params["confirm"] = self._confirm is not None
        params["invalidate_timeouts"] = self._invalidate_timeouts
        params["small_guard_shift"] = self._live.small_shift
        params["channel_guard_shifts"] = self._channel_guard_shifts
        return params

    @property
    def allocator(self):
        """The :class:`~hdl.allocator.Allocator` submodule (for observation by testbenches and
        the formal proofs; do not drive its ports)."""
        return self._allocator

    @property
    def control_box(self):
        """The :class:`~hdl.control_box.ControlBox` submodule (for observation, as
        :attr:`allocator`)."""
        return self._control

    @property
    def pso_config(self):
        """The tuner's :class:`~hdl.pso_tuner.PsoConfig` (``tuner="pso"``), else None."""
        return None if self._pso is None else self._pso.config

    def _synchronised_inputs(self, mod):
        """The analog side's inputs as the logic sees them: through ``input_sync`` flops, or
        as they come (``input_sync=0``). Sets ``self._oob``, ``self._err``, ``self._ovs``."""
        names = ["out_of_band"] + (["err_bit", "ovs_bit"] if hasattr(self, "err_bit") else [])
        seen = {}
        for name in names:
            port = getattr(self, name)
            if not self.input_sync:
                seen[name] = port
                continue
            s = Signal(len(port), name=f"{name}_sync")
            mod.submodules[f"sync_{name}"] = FFSynchronizer(port, s, stages=self.input_sync)
            seen[name] = s
        self._oob = seen["out_of_band"]
        self._err, self._ovs = seen.get("err_bit"), seen.get("ovs_bit")

    def elaborate(self, platform):
        mod = Module()
        self._synchronised_inputs(mod)
        self._switch_drivers()
        mod.submodules.allocator = self._allocator
        mod.submodules.control = self._control
        regs = []
        for j in range(self.pid_blocks):
            r = GainRegisters(self.gain_bits)
            mod.submodules[f"gains{j}"] = r
            regs.append(r)
        self._regs = regs     # for testbenches: each block's load strobe
        self._prescalers(mod)
        store = self._gain_store(mod)
        faulted = self._allocation(mod, regs, store)
        self._faults(mod, faulted)
        if self.tuner_kind == "external":
            self._external_tuner(mod, regs)
        else:
            pso = self._tuner_wiring(mod)
            live = self._live_wiring(mod, pso) if self._live is not None else None
            self._fitness_wiring(mod, pso, live)
            self._switch_mux(mod, regs, pso, live)
        self._switch_registers(mod)
        return mod

    #: The outputs that drive analog switches (banks, multiplexers, the test offset, the
    #: small step), registered by ``switch_regs``.
    SWITCH_OUTPUTS = ("select", "kp", "ki", "kd", "test_offset", "small_step", "stress_step")

    def _switch_drivers(self):
        """The signals the logic drives for each switch output: the port itself, or (with
        ``switch_regs``) a combinational net that :meth:`_switch_registers` clocks onto it."""
        self._sw = {}
        for name in self.SWITCH_OUTPUTS:
            port = getattr(self, name, None)
            if port is None:
                continue
            self._sw[name] = Signal(port.shape(), name=f"{name}_next") if self.switch_regs \
                else port
        self._registered = {n for n in self._sw if self.switch_regs}

    def _switch_registers(self, mod):
        """``switch_regs``: every switch output comes straight from a flip-flop (reset: no
        block connected, every switch open), so no combinational hazard of the select, code
        and offset logic reaches an analog switch."""
        if not self.switch_regs:
            return
        for name, net in self._sw.items():
            if name in self._registered:
                mod.d.sync += getattr(self, name).eq(net)
            else:
                mod.d.comb += getattr(self, name).eq(net)

    def _shown_codes(self, reg):
        """A block's own codes as its switches show them: what its registers hold, or, with
        ``switch_regs``, in a cycle that loads them, the codes being loaded. Registered, this
        is what the registers hold one cycle later, so a newly assigned channel never sees the
        previous channel's codes and a tune's result never follows a flash of the old ones."""
        codes = (reg.kp, reg.ki, reg.kd)
        if not self.switch_regs:
            return codes
        return tuple(Mux(reg.load, new, old) for new, old in
                     zip((reg.load_kp, reg.load_ki, reg.load_kd), codes))

    def _prescalers(self, mod):
        """Per-channel sample prescalers: ``tick[n]`` every ``sample_div[n]`` clocks."""
        for i, div in enumerate(self.sample_div):
            if div == 1:
                mod.d.comb += self.tick[i].eq(1)
                continue
            count = Signal(range(div), name=f"presc{i}")
            with mod.If(count == div - 1):
                mod.d.sync += count.eq(0)
            with mod.Else():
                mod.d.sync += count.eq(count + 1)
            mod.d.comb += self.tick[i].eq(count == div - 1)

    def _gain_store(self, mod):
        """The gain store, one code triple per channel; returns its registers
        ``store[channel][0..2]`` (kp, ki, kd)."""
        n, b = self.channels, self.gain_bits
        store = [[Signal(b, name=f"store_{k}{i}", init=self.initial_gains[i][idx])
                  for idx, k in enumerate(("kp", "ki", "kd"))] for i in range(n)]
        for i in range(n):
            mod.d.comb += [self.store_kp[i].eq(store[i][0]), self.store_ki[i].eq(store[i][1]),
                           self.store_kd[i].eq(store[i][2])]
        return store

    def _allocation(self, mod, regs, store):
        """Allocator and control box wiring, and the loading of the blocks' gain registers
        (from the store on assign, from a tuning result on ``load``). Returns the ``faulted``
        mask (driven by :meth:`_faults`), which gates the allocator's requests."""
        n, m = self.channels, self.pid_blocks
        alloc, ctrl = self._allocator, self._control
        served = Signal(n)
        served_expr = 0
        for j in range(m):
            served_expr = served_expr | alloc.select[j]
        mod.d.comb += served.eq(served_expr)
        faulted = Signal(n)
        mod.d.comb += [
            alloc.request.eq(self._oob & ~served & ~faulted),
            alloc.release.eq(ctrl.release),
            self.busy.eq(alloc.busy),
            self.faulted.eq(faulted),
        ]
        for j in range(m):
            chan = alloc.channel[j]
            mod.d.comb += [
                self._sw["select"][j].eq(alloc.select[j]),
                ctrl.assign[j].eq(alloc.assign[j]),
                ctrl.channel[j].eq(chan),
                ctrl.out_of_band[j].eq(self._oob.bit_select(chan, 1)),
                ctrl.tick[j].eq(self.tick.bit_select(chan, 1)),
                ctrl.cur_kp[j].eq(regs[j].kp),
                ctrl.cur_ki[j].eq(regs[j].ki),
                ctrl.cur_kd[j].eq(regs[j].kd),
                self.state[j].eq(ctrl.state[j]),
                self.tuning[j].eq(ctrl.tuning[j]),
            ]
            # A block that is handed a channel takes that channel's codes; a tuning result that
            # improves on them replaces them (the control box only loads improved results).
            if ctrl.tuners == 1:
                load = (ctrl.load_kp, ctrl.load_ki, ctrl.load_kd)
            else:     # T tuners: one load-code register per block
                load = (ctrl.load_kp[j], ctrl.load_ki[j], ctrl.load_kd[j])
            with mod.If(ctrl.load[j]):
                mod.d.comb += [regs[j].load.eq(1), regs[j].load_kp.eq(load[0]),
                               regs[j].load_ki.eq(load[1]), regs[j].load_kd.eq(load[2])]
                for i in range(n):
                    with mod.If(chan == i):
                        mod.d.sync += [store[i][0].eq(load[0]), store[i][1].eq(load[1]),
                                       store[i][2].eq(load[2])]
            with mod.Elif(alloc.assign[j]):
                mod.d.comb += regs[j].load.eq(1)
                for i in range(n):
                    with mod.If(chan == i):
                        mod.d.comb += [regs[j].load_kp.eq(store[i][0]),
                                       regs[j].load_ki.eq(store[i][1]),
                                       regs[j].load_kd.eq(store[i][2])]
        return faulted

    def _faults(self, mod, faulted):
        """The fault mask: a channel given up by its block (``fault``) is masked until its
        comparator is quiet on one of its ticks, or until ``fault_retry`` of its ticks."""
        n = self.channels
        alloc, ctrl = self._allocator, self._control
        fault_set = Signal(n)
        fault_expr = 0
        for j in range(self.pid_blocks):
            fault_expr = fault_expr | Mux(ctrl.fault[j], Const(1, n) << alloc.channel[j], 0)
        mod.d.comb += fault_set.eq(fault_expr)
        fault_clear = Signal(n)
        retry_due = Const(0, n)
        if self.fault_retry:
            # Per channel: ticks since it was flagged; the flag falls on the fault_retry-th.
            retry_due = Signal(n)
            for i in range(n):
                age = Signal(range(self.fault_retry), name=f"fault_age{i}")
                last = age == self.fault_retry - 1
                mod.d.comb += retry_due[i].eq(self.tick[i] & last)
                with mod.If(fault_set[i] | ~faulted[i]):
                    mod.d.sync += age.eq(0)
                with mod.Elif(self.tick[i]):
                    mod.d.sync += age.eq(Mux(last, 0, age + 1))
        mod.d.comb += fault_clear.eq(self.tick & (~self._oob | retry_due))
        mod.d.sync += faulted.eq((faulted & ~fault_clear) | fault_set)

    def _external_tuner(self, mod, regs):
        """``tuner="external"``: the tuner port to the pins. The candidate codes never reach
        the core, so the block under tuning keeps showing its registers."""
        if self.tuners == 1:
            connect(mod, wiring.flipped(self.tuner), self._control.tuner)
        else:
            for t in range(self.tuners):
                connect(mod, wiring.flipped(self.tuner[t]), self._control.tuner[t])
        sw = self._sw
        for j in range(self.pid_blocks):
            kp, ki, kd = self._shown_codes(regs[j])
            mod.d.comb += [sw["kp"][j].eq(kp), sw["ki"][j].eq(ki), sw["kd"][j].eq(kd)]

    def _tuner_wiring(self, mod):
        """The on-chip PSO tuner on the control box's port, and its status outputs."""
        mod.submodules.tuner = pso = self._pso
        port = self._port_wiring(mod, pso)
        mod.d.comb += [
            self.eval_start.eq(pso.eval_start if self._two is None else self._two.acc_start),
            self.cand_kp.eq(pso.cand_kp), self.cand_ki.eq(pso.cand_ki),
            self.cand_kd.eq(pso.cand_kd),
            self.cand_strobe.eq(pso.cand_strobe),
            self.eval_channel.eq(pso.eval_channel),
            self.tuner_busy.eq(port.busy),
            self.iteration.eq(pso.iteration),
            self.particle.eq(pso.particle),
            self.evals_nominal.eq(pso.evals_nominal),
            self.evals_actual.eq(pso.evals_actual),
            self.best_fitness.eq(pso.best_fitness),
            self.init_fitness.eq(pso.init_fitness),
            self.result_kp.eq(pso.port.kp), self.result_ki.eq(pso.port.ki),
            self.result_kd.eq(pso.port.kd), self.improved.eq(port.improved),
        ]
        return pso

    def _port_wiring(self, mod, pso):
        """The tuner on the control box's port, directly or (``confirm``) through the
        :class:`~hdl.tune_confirmation.TuneConfirmation`, which holds back a claimed
        improvement until the start codes and the result have been re-measured. Returns the
        port as the control box sees it."""
        ctl = self._control.tuner
        conf = self._confirm
        if conf is None:
            connect(mod, ctl, pso.port)
            return pso.port
        mod.submodules.confirmation = conf
        init = (ctl.init_kp, ctl.init_ki, ctl.init_kd)
        mod.d.comb += [
            pso.port.start.eq(ctl.start), pso.port.channel.eq(ctl.channel),
            pso.port.block.eq(ctl.block),
            pso.port.init_kp.eq(init[0]), pso.port.init_ki.eq(init[1]),
            pso.port.init_kd.eq(init[2]),
            conf.tuner_busy.eq(pso.port.busy), conf.tuner_done.eq(pso.port.done),
            conf.tuner_improved.eq(pso.port.improved),
            conf.tuner_kp.eq(pso.port.kp), conf.tuner_ki.eq(pso.port.ki),
            conf.tuner_kd.eq(pso.port.kd),
            conf.init_kp.eq(init[0]), conf.init_ki.eq(init[1]), conf.init_kd.eq(init[2]),
            ctl.busy.eq(conf.busy), ctl.done.eq(conf.done), ctl.improved.eq(conf.improved),
            ctl.kp.eq(conf.kp), ctl.ki.eq(conf.ki), ctl.kd.eq(conf.kd),
            self.confirm_active.eq(conf.active),
            self.confirm_start_fitness.eq(conf.start_fitness),
            self.confirm_result_fitness.eq(conf.result_fitness),
        ]
        return ctl

    def _live_wiring(self, mod, pso):
        """The :class:`~hdl.live_experiment.LiveExperiment` between the tuner's experiment
        handshake and the accumulator (``live_experiment``), and its outputs.

        The test step makes the evaluated channel's comparator go out of band on purpose
        (``test_offset`` lowers its reference by a whole step, 10 x the band). Nothing else
        in the core may take that for a disturbance, and nothing does:

        * the channel is served by the block being tuned, and the control box ignores
          ``out_of_band`` and ``tick`` of a block in TUNING (its t_o timer and settle count
          run only in ACTIVE; TUNING ends on the tuner's ``done`` alone);
        * the allocator's request is ``out_of_band & ~served & ~faulted``: a served channel
          never requests, so the dip cannot grab a second block;
        * the fault mask only ever holds channels that no block serves (``fault`` releases
          the block in the same cycle), so the served channel's bit is 0 and the dip can
          neither set nor clear it; the other channels' comparators are untouched;
        * ``offset`` is high only between an ``eval_start`` and the following ``acc_start``,
          i.e. inside a tune and before its last answer, so it is 0 again when ``done``
          returns the block to ACTIVE (timer and quiet count cleared): tier 1 then judges the
          loop at its real set point.
        """
        n = self.channels
        mod.submodules.live = live = self._live
        chan = pso.eval_channel
        sample = self.tick.bit_select(chan, 1)
        oob = self._oob.bit_select(chan, 1)
        one = Const(1, n) << chan
        # an evaluation is asked for by the tuner, or by the confirmation; with two_step it
        # is two experiments, each a guarded test step (the second one the small step)
        request = pso.eval_start if self._confirm is None else \
            pso.eval_start | self._confirm.start
        if self._two is not None:
            mod.submodules.two_step = self._two
            mod.d.comb += self._two.start.eq(request)
            request = self._two.acc_start
        mod.d.comb += [
            live.start.eq(request),
            live.sample.eq(sample),
            live.out_of_band.eq(oob),
            self._sw["test_offset"].eq(Mux(live.offset, one, 0)),
            self.experiment_phase.eq(live.phase),
            self.guard_timed_out.eq(live.timed_out),
            self.measure_start.eq(live.acc_start),
        ]
        # comparator_stuck[n]: set by a stuck verdict (the rise of `stuck`) in an experiment
        # on channel n; cleared by a later experiment on n whose test step trips the
        # comparator (proof that it works again); else held until reset. A late trip in the
        # very experiment that was judged stuck clears it too.
        if self._confirm is not None:
            mod.d.comb += live.long.eq(self._confirm.active)
        if live.small_shift:
            mod.d.comb += live.small.eq(self._two.small)
        if live.channel_shifts is not None:
            mod.d.comb += live.channel.eq(chan)
        stuck_q = Signal(name="live_stuck_q")
        mod.d.sync += stuck_q.eq(live.stuck)
        set_ = Mux(live.stuck & ~stuck_q, one, 0)
        clear = Mux(live.offset & sample & oob, one, 0)
        mod.d.sync += self.comparator_stuck.eq((self.comparator_stuck | set_) & ~clear)
        return live

    def _fitness_wiring(self, mod, pso, live):
        """The fitness path: the accumulator counts the tuned block's sensor bits on its
        channel's ticks (started by ``eval_start``, or by the live experiment's ``acc_start``)
        and answers the tuner (through the live experiment); or the fitness from the pins."""
        if self._acc is None:
            mod.d.comb += [pso.fitness_valid.eq(self.fitness_valid),
                           pso.fitness.eq(self.fitness)]
            return
        mod.submodules.fitness = acc = self._acc
        block = pso.eval_block
        start = pso.eval_start if live is None else live.acc_start
        two = self._two
        if two is not None:
            mod.d.comb += self._sw["small_step"].eq(two.small)
            if two.has_stress:
                mod.d.comb += self._sw["stress_step"].eq(two.stress)
        if two is not None and live is None:
            mod.submodules.two_step = two
            mod.d.comb += [two.start.eq(pso.eval_start), two.acc_valid.eq(acc.valid),
                           two.acc_fitness.eq(acc.fitness)]
            start = two.acc_start
        sample = self.tick.bit_select(pso.eval_channel, 1)
        # The synchronisers delay the sensor bits by input_sync clocks, the switch registers
        # the codes by one: the window's start and sample strobes take the same delay, so it
        # counts the experiment's own samples.
        for k in range(self.input_sync + self.switch_regs):
            s_d, t_d = Signal(name=f"acc_start_d{k}"), Signal(name=f"acc_sample_d{k}")
            mod.d.sync += [s_d.eq(start), t_d.eq(sample)]
            start, sample = s_d, t_d
        mod.d.comb += [
            acc.start.eq(start),
            acc.sample.eq(sample),
            acc.err_bit.eq(self._err.bit_select(block, 1)),
            acc.ovs_bit.eq(self._ovs.bit_select(block, 1)),
        ]
        self._answer = None
        if two is not None and live is None:
            mod.d.comb += [pso.fitness_valid.eq(two.valid), pso.fitness.eq(two.fitness)]
        elif live is None:
            mod.d.comb += [pso.fitness_valid.eq(acc.valid), pso.fitness.eq(acc.fitness)]
        else:
            valid, fitness, timed_out = live.valid, live.fitness, live.timed_out
            if self._invalidate_timeouts:
                # a guard that timed out did not start the window from rest: no measurement
                fitness = Mux(live.timed_out, (1 << self._live.fitness_bits) - 1, live.fitness)
            mod.d.comb += [live.acc_valid.eq(acc.valid), live.acc_fitness.eq(acc.fitness)]
            if two is not None:
                # the evaluation's answer: the experiments' sum (a timed-out one counted as
                # the worst when invalidated: the sum saturates); timed out if any was
                mod.d.comb += [two.acc_valid.eq(live.valid), two.acc_fitness.eq(fitness)]
                first_timed_out = Signal(name="two_step_first_timed_out")
                with mod.If(two.acc_start & ~two.small):
                    mod.d.sync += first_timed_out.eq(0)
                with mod.Elif(live.valid & ~two.valid):
                    mod.d.sync += first_timed_out.eq(first_timed_out | live.timed_out)
                valid, fitness = two.valid, two.fitness
                timed_out = first_timed_out | live.timed_out
            #: (valid, fitness, timed_out) of each evaluation: the guard register's input
            self._answer = (valid, fitness, timed_out)
            # a confirmation's answers are the confirmation's, not the tuner's
            answer = valid if self._confirm is None else valid & ~self._confirm.active
            mod.d.comb += [pso.fitness_valid.eq(answer), pso.fitness.eq(fitness)]
            if self._confirm is not None:
                conf = self._confirm
                mod.d.comb += [conf.valid.eq(valid), conf.fitness.eq(fitness),
                               conf.timed_out.eq(timed_out)]

    def _guard_register(self, mod, pso, live):
        """``guard_codes="best"``: the codes that hold the loop during a guard, or None.

        A register (codes, answer, valid) loaded on an answer of the live experiment that
        did not time out, whose candidate integrates (Ki code > 0: a P/PD guard never restores
        the integrator's charge, so it cannot bring the loop to rest) and beats the held
        answer; a time-out empties it. ``first`` is set while the tuner is idle, so the tune's
        first experiment (the baseline) is guarded by the stored codes. Returns the
        ``(use_register, use_candidate, kp, ki, kd)`` signals the switch mux needs."""
        if live is None or self._guard_codes == "incumbent":
            return None
        b, f = self.gain_bits, self._live.fitness_bits
        gkp, gki, gkd = (Signal(b, name=f"guard_{k}") for k in ("kp", "ki", "kd"))
        gfit = Signal(f, name="guard_fitness")
        gvalid = Signal(name="guard_valid")
        first = Signal(init=1, name="guard_first")
        conf = self._confirm
        # kept through a confirmation (its guards too are the register's), not loaded by it
        busy = pso.port.busy if conf is None else conf.busy
        valid, fitness, timed_out = self._answer
        answer = valid if conf is None else valid & ~conf.active
        with mod.If(~busy):
            mod.d.sync += [gvalid.eq(0), first.eq(1)]
        with mod.Elif(answer):
            mod.d.sync += first.eq(0)
            with mod.If(timed_out):
                mod.d.sync += gvalid.eq(0)
            with mod.Elif((pso.cand_ki != 0) & (~gvalid | (fitness < gfit))):
                mod.d.sync += [gvalid.eq(1), gfit.eq(fitness), gkp.eq(pso.cand_kp),
                               gki.eq(pso.cand_ki), gkd.eq(pso.cand_kd)]
        return gvalid, ~gvalid & ~first, gkp, gki, gkd

    def _switch_mux(self, mod, regs, pso, live):
        """What each block's switches show: its registers, or the candidate codes.

        Online evaluation: the block under tuning shows the candidate codes on its switches,
        so every candidate is tried in the live loop (paper Fig. 10). With the live
        experiment only in its MEASURE phase (``show_candidate``): between experiments the
        block shows its registers, the incumbent codes, and so it does during the guard,
        unless ``guard_codes="best"`` puts the guard register (or, while that is empty after
        the first experiment, the candidate itself) there (:meth:`_guard_register`).
        """
        ctrl = self._control
        guard = self._guard_register(mod, pso, live)
        cand = (pso.cand_kp, pso.cand_ki, pso.cand_kd)
        if self._confirm is not None:
            conf = self._confirm
            cand = tuple(Mux(conf.active, c, t) for c, t in zip(
                (conf.codes_kp, conf.codes_ki, conf.codes_kd), cand))
        for j in range(self.pid_blocks):
            show = ctrl.tuning[j] if live is None else ctrl.tuning[j] & live.show_candidate
            own = self._shown_codes(regs[j])
            outs = (self._sw["kp"][j], self._sw["ki"][j], self._sw["kd"][j])
            with mod.If(show):
                mod.d.comb += [o.eq(c) for o, c in zip(outs, cand)]
            if guard is not None:
                use_reg, use_cand, *gcodes = guard
                in_guard = ctrl.tuning[j] & (live.phase == Phase.GUARD)
                with mod.Elif(in_guard & use_reg):
                    mod.d.comb += [o.eq(c) for o, c in zip(outs, gcodes)]
                with mod.Elif(in_guard & use_cand):
                    mod.d.comb += [o.eq(c) for o, c in zip(outs, cand)]
            with mod.Else():
                mod.d.comb += [o.eq(c) for o, c in zip(outs, own)]


class SwarmPidCoreModel:
    """Cycle-exact reference model of :class:`SwarmPidCore` with ``tuner="external"``.

    Built from the blocks' own models (:class:`~hdl.allocator.AllocatorModel`,
    :class:`~hdl.control_box.ControlBoxModel`) and the same glue as the RTL. Each cycle,
    :meth:`outputs` gives what the RTL shows (it depends only on registers and on
    ``out_of_band`` through ``tick``-free paths: none), and :meth:`step` applies the inputs of the
    cycle and advances one clock edge.

    Parameters
    ----------
    As :class:`SwarmPidCore`, with the same defaults. ``input_sync``: the logic sees
    ``out_of_band`` that many clocks late. ``switch_regs``: ``select`` is the allocator's one
    clock late (reset: no channel); the codes are unchanged, since with ``tuner="external"``
    the registered codes are the gain registers' next value, which is what the registers
    show one clock later (``SwarmPidCore._shown_codes``).
    """

    def __init__(self, channels=3, pid_blocks=1, gain_bits=4, t_o=64, settle=8, max_retunes=3,
                 sample_div=1, initial_gains=None, fault_retry=None,
                 input_sync=DEFAULT_INPUT_SYNC, switch_regs=DEFAULT_SWITCH_REGS, tuners=1):
        from .allocator import AllocatorModel
        from .control_box import ControlBoxModel
        self.sample_div, self.initial_gains = check_core_params(
            channels, pid_blocks, gain_bits, sample_div, initial_gains,
            owner="SwarmPidCoreModel")
        self.fault_retry = resolve_fault_retry("SwarmPidCoreModel", fault_retry, t_o)
        self.input_sync = check_input_sync("SwarmPidCoreModel", input_sync)
        self.switch_regs = check_switch_regs("SwarmPidCoreModel", switch_regs)
        self.channels, self.pid_blocks, self.gain_bits = channels, pid_blocks, gain_bits
        self.alloc = AllocatorModel(channels, pid_blocks)
        # the synchroniser's flops are not reset (as in the RTL): a reset keeps what they hold
        self.sync_flops = [0] * self.input_sync     # [-1]: what the logic sees
        self.ctrl = ControlBoxModel(channels, pid_blocks, gain_bits, t_o=t_o, settle=settle,
                                    max_retunes=max_retunes, tuners=tuners)
        self.tuners = tuners
        self.reset()

    def reset(self, out_of_band=None):
        """Reset (a cycle with ``rst`` high). The synchroniser's flops are not reset: given the
        cycle's ``out_of_band``, they clock it in as on every edge."""
        if self.input_sync and out_of_band is not None:
            self.sync_flops = [out_of_band] + self.sync_flops[:-1]
        self.alloc.reset()
        self.ctrl.reset()
        self.presc = [0] * self.channels
        self.store = [list(g) for g in self.initial_gains]
        self.regs = [[0, 0, 0] for _ in range(self.pid_blocks)]
        # switch_regs: the select flip-flops (reset: no channel on any block)
        self.select_reg = [0] * self.pid_blocks
        self.faulted = 0
        self.fault_age = [0] * self.channels
        self.cycle = 0

    @property
    def tick(self):
        return sum(1 << i for i, d in enumerate(self.sample_div)
                   if d == 1 or self.presc[i] == d - 1)

    def outputs(self):
        """Outputs of the current cycle, keyed by port name (per-block values as lists)."""
        a, c = self.alloc.outputs(), self.ctrl.outputs()
        return {
            "select": list(self.select_reg) if self.switch_regs else a["select"],
            "busy": a["busy"],
            "kp": [r[0] for r in self.regs], "ki": [r[1] for r in self.regs],
            "kd": [r[2] for r in self.regs],
            "state": c["state"], "tuning": c["tuning"], "tick": self.tick,
            "faulted": self.faulted,
            "store_kp": [s[0] for s in self.store], "store_ki": [s[1] for s in self.store],
            "store_kd": [s[2] for s in self.store],
            "tuner_start": c["tuner_start"], "tuner_channel": c["tuner_channel"],
            "tuner_block": c["tuner_block"], "tuner_init_kp": c["tuner_init_kp"],
            "tuner_init_ki": c["tuner_init_ki"], "tuner_init_kd": c["tuner_init_kd"],
        }

    def step(self, out_of_band, busy=0, done=0, kp=0, ki=0, kd=0, improved=0):
        """Apply ``out_of_band`` (N-bit mask) and the tuner's side of the port; advance a clock
        (with ``input_sync``, the logic sees the mask that entered the synchroniser
        ``input_sync`` clocks earlier). With T > 1 tuners the port values are as
        :meth:`ControlBoxModel.step` takes them (T-bit ``busy``/``done``/``improved``, lists of
        T codes) and the ``tuner_*`` outputs as it gives them."""
        if self.input_sync:
            self.sync_flops, out_of_band = [out_of_band] + self.sync_flops[:-1], \
                self.sync_flops[-1]
        a, c = self.alloc.outputs(), self.ctrl.outputs()
        tick = self.tick
        served = 0
        for s in a["select"]:
            served |= s
        request = out_of_band & ~served & ~self.faulted & ((1 << self.channels) - 1)
        chans = a["channel"]
        oob_b = sum(((out_of_band >> ch) & 1) << j for j, ch in enumerate(chans))
        tick_b = sum(((tick >> ch) & 1) << j for j, ch in enumerate(chans))

        fault_set = 0
        new_regs = [list(r) for r in self.regs]
        for j, ch in enumerate(chans):
            if (c["load"] >> j) & 1:
                codes = ([c["load_kp"], c["load_ki"], c["load_kd"]] if self.tuners == 1 else
                         [c["load_kp"][j], c["load_ki"][j], c["load_kd"][j]])
                new_regs[j] = codes
                self.store[ch] = list(codes)
            elif (a["assign"] >> j) & 1:
                new_regs[j] = list(self.store[ch])
            if (c["fault"] >> j) & 1:
                fault_set |= 1 << ch
        if self.switch_regs:
            self.select_reg = list(a["select"])
        self.alloc.step(request, c["release"])
        self.ctrl.step(assign=a["assign"], channel=chans, out_of_band=oob_b, tick=tick_b,
                       cur_kp=[r[0] for r in self.regs], cur_ki=[r[1] for r in self.regs],
                       cur_kd=[r[2] for r in self.regs],
                       busy=busy, done=done, kp=kp, ki=ki, kd=kd, improved=improved)
        self.regs = new_regs
        retry_due = 0
        if self.fault_retry:
            for i in range(self.channels):
                flagged = (self.faulted >> i) & 1
                last = self.fault_age[i] == self.fault_retry - 1
                if flagged and (tick >> i) & 1 and last:
                    retry_due |= 1 << i
                if (fault_set >> i) & 1 or not flagged:
                    self.fault_age[i] = 0
                elif (tick >> i) & 1:
                    self.fault_age[i] = 0 if last else self.fault_age[i] + 1
        self.faulted = (self.faulted & ~(tick & (~out_of_band | retry_due))) | fault_set
        for i, d in enumerate(self.sample_div):
            self.presc[i] = 0 if d == 1 or self.presc[i] == d - 1 else self.presc[i] + 1
        self.cycle += 1
        return self.outputs()
