"""The coupling loop of the mixed-signal bridge: one wake-up of the analog side, phase by phase.

:class:`CouplingLoop` runs one :class:`~tb.bridge.mixed_signal.MixedSignalBridge` run on a
:class:`~tb.bridge.backends.BridgeBackend`. Every wake-up goes through the same phases, one
method each:

1. :meth:`~CouplingLoop.catch_up`: bring every channel up to now with the configuration it had
   (a channel inside a computed evaluation window is already there), then apply the scenario
   events due now;
2. :meth:`~CouplingLoop.read_outputs` and :meth:`~CouplingLoop.configure_channels`: the
   digital outputs that drive the analog side, and the switch codes they put on each channel;
3. :meth:`~CouplingLoop.record_candidate`, :meth:`~CouplingLoop.load_window`,
   :meth:`~CouplingLoop.track_tune`: the tuner's candidates, the sensor bits of an evaluation
   window into the harness's bit player (when the window opens:
   :func:`tb.bridge.harness.window_start_name`), the start and end of a tune, and with the
   live experiment its guards;
4. :meth:`~CouplingLoop.drive_comparators` and :meth:`~CouplingLoop.record_digital`: the
   comparator bits to the core, and the digital record where something changed;
5. :meth:`~CouplingLoop.finished` or :meth:`~CouplingLoop.sleep`: the end of the run, or
   sleep until something needs the analog side (the next tick while a comparator bit matters:
   a served channel in ACTIVE, an unserved one, a channel in a live experiment's guard; else
   the next scheduled time or a change of the watched outputs).

The order of the backend calls within a wake is part of the behaviour (a ``get`` after a
``set`` sees the core's combinational response on Amaranth), so the phases keep it.
"""

import sys
import time
from dataclasses import dataclass

from hdl.control_box import BlockState
from tb.bridge.evaluation import Evaluator
from tb.bridge.harness import window_start_name
from tb.io.progress import Progress

__all__ = ["CouplingLoop", "CoreOutputs"]


@dataclass
class CoreOutputs:
    """The core outputs that drive the analog side, as read at one wake-up.

    Attributes
    ----------
    select : list of int
        Per block, the channel-select bits of its multiplexer.
    states : list of BlockState
        Per block, its control box's state.
    codes : list of (int, int, int)
        Per block, the (kp, ki, kd) codes on its switches.
    store : list of (int, int, int)
        Per channel, its codes in the gain store.
    busy : int
        The tuner is busy.
    test_offset : int
        Per channel (bit ``n``), the live experiment's test offset (0 without it).
    small_step : int
        The two-step core's current experiment is the small step (0 without it).
    stress_step : int
        The stressed core's current experiment is the stressed small step (0 without it).
    """

    select: list
    states: list
    codes: list
    store: list
    busy: int
    test_offset: int = 0
    small_step: int = 0
    stress_step: int = 0

    def block_of(self, channel):
        """The block serving ``channel``, or ``None``."""
        return next((j for j, sel in enumerate(self.select) if (sel >> channel) & 1), None)


class CouplingLoop:
    """One bridge run's coupling loop on a backend (module docstring).

    Parameters
    ----------
    bridge : tb.bridge.mixed_signal.MixedSignalBridge
        Its ``analog`` channels are fresh for this run; ``evaluators``, ``names``, ``window``,
        ``mode``, ``progress`` and ``core_params`` are read.
    backend : tb.bridge.backends.BridgeBackend
    run : tb.bridge.records.BridgeRun
        Filled in place.
    events : sequence of Event
    duration : int
        Ticks to run at most.
    idle_stop : int or None
        End once every event has happened and the chip has been idle that many ticks.
    """

    #: Seconds between progress lines in a log (with ``bridge.progress``), besides one per 10 %.
    REPORT_EVERY = 5.0

    def __init__(self, bridge, backend, run, events, duration, idle_stop):
        self.channels = bridge.analog
        self.evaluators = bridge.evaluators
        self.names = bridge.names
        self.entries = bridge.channel_entries
        self.window = bridge.window
        self.mode = bridge.mode
        self.progress = Progress(sys.stderr if bridge.progress else None, label="  ... tick ",
                                 unit="ticks", interval=self.REPORT_EVERY)
        params = bridge.core_params
        self.blocks = params["pid_blocks"]
        self.n_channels = params["channels"]
        self.live = params.get("live_experiment") is not None
        self.confirm = self.live and bool(params["live_experiment"].get("confirm"))
        self.two_step = bool(params.get("two_step"))
        self.small_step = bridge.small_step
        self.stress_gain = bridge.stress_gain
        self.controller = bridge.controller
        self.parts = bridge.parts
        self.stressed = self.two_step and bool(params.get("stress_step"))
        #: two-step core: windows opened so far, mod 2 (each evaluation is a large step's
        #: window, then a small step's; mod 3 with the stressed small step's third); with
        #: registered switches the core's small_step output rises a clock after the second
        #: window's strobe, so the order tells which
        self.window_parity = 0
        self.switch_regs = bool(params.get("switch_regs"))
        #: online with registered switches: a window strobe seen, its window to run at the
        #: next clock (:meth:`run_loop`)
        self.window_due = False
        #: the core output whose strobe opens an evaluation window (one definition, shared
        #: with the harnesses' bit player)
        self.window_start = window_start_name(bridge.core)
        self.be = backend
        self.run = run
        self.duration = duration
        self.idle_stop = idle_stop
        self.pending = sorted(events, key=lambda e: e.tick)
        self.now = 0
        #: per channel, the tick up to which its evaluation window is computed (or None)
        self.window_end = [None] * self.n_channels
        self.replica_tables = {}
        self.tune = None
        self.guard_from = None
        self.last_digital = None
        self.idle_since = None
        self.analog_wall = 0.0
        self.wall0 = time.perf_counter()

    async def run_loop(self):
        """Wake, work and sleep until the run ends; fill ``run``'s counts and times."""
        clock = time.perf_counter
        while True:
            self.run.wakes += 1
            t_a = clock()
            self.catch_up()
            self.analog_wall += clock() - t_a
            out = self.read_outputs()
            t_a = clock()
            self.configure_channels(out)
            self.analog_wall += clock() - t_a
            self.record_candidate()
            if self.window_due:
                self.window_due = False
                self.load_window()
            elif self.be.get(self.window_start):
                if self.mode == "online" and self.switch_regs:
                    # the banks (and the test offset) take the window's configuration a
                    # clock after its strobe: the live loop's window is run from then, at
                    # the next wake-up, where the player's delayed start also is
                    self.window_due = True
                else:
                    self.load_window()
            self.track_tune(out)
            oob = self.drive_comparators()
            self.record_digital(out, oob)
            self.report_progress()
            if self.finished(out):
                break
            await self.sleep(out)
            self.now = self.be.cycle
        self.progress.close()
        self.run.ticks = self.now
        self.run.wall = clock() - self.wall0
        self.run.analog_wall = self.analog_wall

    # -- 1. the analog side up to now ----------------------------------------------------------

    def catch_up(self):
        """Step every channel up to now with the configuration it had; apply due events."""
        now = self.now
        for i, ch in enumerate(self.channels):
            if self.window_end[i] is not None and self.window_end[i] > now:
                continue
            self.window_end[i] = None
            if ch.tick < now:
                if ch.at_rest:
                    ch.tick = now          # frozen: nothing moved
                else:
                    ch.advance(now - ch.tick, self.run.analog[i])
        while self.pending and self.pending[0].tick <= now:
            ev = self.pending.pop(0)
            self.channels[ev.channel].set_scenario(ev.scenario)

    # -- 2. the digital outputs and the switches -----------------------------------------------

    def read_outputs(self):
        """The core outputs that drive the analog side (:class:`CoreOutputs`)."""
        be, m, n = self.be, self.blocks, self.n_channels
        return CoreOutputs(
            select=[be.get("select", j) for j in range(m)],
            states=[be.get("state", j) for j in range(m)],
            codes=[(be.get("kp", j), be.get("ki", j), be.get("kd", j)) for j in range(m)],
            store=[(be.get("store_kp", i), be.get("store_ki", i), be.get("store_kd", i))
                   for i in range(n)],
            busy=be.get("tuner_busy"),
            test_offset=be.get("test_offset") if self.live else 0,
            small_step=be.get("small_step") if self.two_step else 0,
            stress_step=be.get("stress_step") if self.stressed else 0)

    def configure_channels(self, out):
        """Put each channel's codes on it: its block's, none when unserved, and in replica mode
        the stored ones while its block is tuning (the replica gets the candidates); with the
        live experiment, lower or restore each channel's reference as ``test_offset`` says
        (while the two-step core's ``small_step`` is high, the evaluated channel's released
        reference is the small step above the guard's; every change in ``run.references``)."""
        # the two-step core's small experiment: released, the reference rises by the small step
        # (and in the stressed one the input gain is the stressed gain)
        small = self.small_step if out.small_step else None
        stress = self.stress_gain if out.stress_step else None
        for i, ch in enumerate(self.channels):
            mine = i == self._eval_channel()
            if self.live and ch.set_offset(out.test_offset >> i & 1, small if mine else None,
                                           stress if mine else None):
                self.run.references.append((self.now, i, ch.v_ref))
            block = out.block_of(i)
            if block is None:
                ch.set_codes(None)
            elif self.mode == "replica" and out.states[block] is BlockState.TUNING:
                ch.set_codes(out.store[i])
            else:
                ch.set_codes(out.codes[block])

    # -- 3. candidates, evaluation windows, tunes ----------------------------------------------

    def _eval_channel(self):
        return self.be.get("eval_channel") if self.two_step else None

    def _candidate(self):
        be = self.be
        return (be.get("cand_kp"), be.get("cand_ki"), be.get("cand_kd"))

    def record_candidate(self):
        """Record the candidate the tuner presents now, if any."""
        be = self.be
        if be.get("cand_strobe"):
            chan = be.get("eval_channel")
            cand = self._candidate()
            self.run.candidates.append((self.now, chan, be.get("iteration"), be.get("particle"),
                                        cand, bool(be.get("eval_start"))))

    def load_window(self):
        """When a window opens (``eval_start``; with the live experiment ``measure_start``,
        after the guard): the candidate's sensor bits of the whole window into the player.

        Online, the evaluated channel's live loop runs the window now (the channel is then
        ahead of the clock until the window ends; with the live experiment the overshoot's
        direction is the released test step's); in replica mode the bits come from the
        channel's step experiment table under its current scenario.
        """
        chan = self.be.get("eval_channel")
        cand = self._candidate()
        t_a = time.perf_counter()
        if self.mode == "online":
            ch = self.channels[chan]
            err, ovs = ch.window_bits(self.window, self.run.analog[chan],
                                      direction=ch.test_direction if self.live else None)
            self.window_end[chan] = ch.tick
        else:
            phase = self.window_parity
            small, stress = self.two_step and phase >= 1, phase == 2
            if self.two_step:
                self.window_parity = (phase + 1) % (3 if self.stressed else 2)
                if not self.switch_regs and (
                        bool(self.be.get("small_step")) != small
                        or self.stressed and bool(self.be.get("stress_step")) != stress):
                    raise RuntimeError(f"tick {self.now}: the core's small_step/stress_step "
                                       f"do not follow the order of its windows")
            err, ovs = self._replica_bits(chan, cand, small, stress)
        words = (err.astype(int) | (ovs.astype(int) << 1)).tolist()
        self.analog_wall += time.perf_counter() - t_a
        self.be.load_player(words)
        self.run.stimulus.append((self.now, None, words))

    def _replica_bits(self, chan, cand, small=False, stress=False):
        """The replica window bits of ``cand`` on channel ``chan`` (tables cached per scenario);
        ``small``: of the two-step core's small-step experiment; ``stress``: of the stressed
        core's third (the small step at the stressed gain)."""
        scenario = self.channels[chan].scenario
        key = (chan, repr(scenario), small, stress)
        if key not in self.replica_tables:
            ev = Evaluator(self.entries[chan], window_ticks=self.window, scenario=scenario,
                           small_step=self.small_step if small else None,
                           stress_gain=self.stress_gain if stress else None,
                           controller=self.controller, parts=self.parts)
            part = ev.stress if stress else ev.small if small else ev
            self.replica_tables[key] = part.bit_table()
        eb, ob = self.replica_tables[key]
        row = self.evaluators[chan].index(cand)
        return eb[row], ob[row]

    def track_tune(self, out):
        """Open a tune record when the tuner becomes busy; close it with the results when it
        becomes idle. With the live experiment, add up its guards (from the first cycle of
        ``test_offset`` to ``measure_start``) and count those that timed out."""
        be = self.be
        if out.busy and self.tune is None:
            chan = be.get("eval_channel")
            self.tune = {"channel": chan, "start": self.now, "init_codes": out.store[chan],
                         "guard_ticks": 0, "guard_timeouts": 0, "experiments": 0,
                         "experiment_timed_out": []}
        if self.tune is not None and self.live:
            chan = self.tune["channel"]
            if out.test_offset >> chan & 1 and self.guard_from is None:
                self.guard_from = self.now
            if be.get("measure_start") and self.guard_from is not None:
                # the registered test_offset (switch_regs) rises a clock after the guard
                # begins and falls a clock after measure_start: the plant's guard, from the
                # dip to the release, is one tick past measure_start
                self.tune["guard_ticks"] += self.now - self.guard_from + int(self.switch_regs)
                timed_out = be.get("guard_timed_out")
                self.tune["guard_timeouts"] += timed_out
                self.tune["experiment_timed_out"].append(bool(timed_out))
                self.tune["experiments"] += 1
                self.guard_from = None
        if not out.busy and self.tune is not None:
            chan = self.tune["channel"]
            self.tune.update(end=self.now,
                             result_codes=(be.get("result_kp"), be.get("result_ki"),
                                           be.get("result_kd")),
                             improved=bool(be.get("improved")),
                             evals_actual=be.get("evals_actual"),
                             evals_nominal=be.get("evals_nominal"),
                             best_fitness=be.get("best_fitness"),
                             init_fitness=be.get("init_fitness"),
                             max_deviation=self._max_deviation(chan, self.tune["start"],
                                                               self.now))
            if self.live:
                self.tune["comparator_stuck"] = bool(be.get("comparator_stuck") >> chan & 1)
                self.tune["confirmation"] = self._confirmation()
            self.run.tunes.append(self.tune)
            self.tune = None

    def _confirmation(self):
        """The tune's confirmation (the core's ``TuneConfirmation``): ``{start_fitness,
        result_fitness}`` re-measured, or None when the core has none or the tuner claimed no
        improvement (nothing was re-measured)."""
        be = self.be
        if not self.confirm or \
                not be.get("best_fitness") < be.get("init_fitness"):
            return None
        return {"start_fitness": be.get("confirm_start_fitness"),
                "result_fitness": be.get("confirm_result_fitness")}

    def _max_deviation(self, chan, start, end):
        """Largest ``|v_meas - set point|`` (V) of channel ``chan``'s samples in ticks
        ``start < tick <= end``: what the plant went through during a tune."""
        set_point = self.channels[chan].set_point
        worst = 0.0
        for tick, v_meas, _, _ in reversed(self.run.analog[chan]):
            if tick <= start:
                break
            if tick <= end:
                worst = max(worst, abs(v_meas - set_point))
        return worst

    # -- 4. comparator bits and the digital record ---------------------------------------------

    def drive_comparators(self):
        """Give the core every channel's comparator bit; return them as one word."""
        oob = sum(ch.out_of_band << i for i, ch in enumerate(self.channels))
        stimulus = self.run.stimulus
        if not stimulus or stimulus[-1][1] != oob:
            stimulus.append((self.now, oob, None))
        self.be.set("out_of_band", oob)
        return oob

    def record_digital(self, out, oob):
        """Append the digital outputs to the record if they changed since the last wake."""
        be = self.be
        state_names = [s.name for s in out.states]
        digital = (out.select, state_names, out.codes, out.store, out.busy, be.get("faulted"),
                   oob, out.test_offset)
        if digital != self.last_digital:
            record = {"tick": self.now, "select": out.select, "state": state_names,
                      "codes": out.codes, "store": out.store, "tuner_busy": out.busy,
                      "evals_actual": be.get("evals_actual"), "out_of_band": oob,
                      "faulted": be.get("faulted")}
            if self.live:
                record["test_offset"] = out.test_offset
            self.run.digital.append(record)
            self.last_digital = digital

    def report_progress(self):
        """Ticks done so far to the progress reporter (silent unless ``bridge.progress``)."""
        self.progress.update(self.now, self.duration)

    # -- 5. the end, or sleep -------------------------------------------------------------------

    def finished(self, out):
        """Whether the run ends now: ``duration`` reached, or idle for ``idle_stop`` ticks."""
        idle = (not self.pending and not out.busy
                and all(st is BlockState.IDLE for st in out.states)
                and all(ch.at_rest for ch in self.channels))
        if not idle:
            self.idle_since = None
        elif self.idle_since is None:
            self.idle_since = self.now
        return self.now >= self.duration or (self.idle_stop is not None
                                             and self.idle_since is not None
                                             and self.now - self.idle_since >= self.idle_stop)

    async def sleep(self, out):
        """Until something needs the analog side: the next tick while a moving channel's
        comparator bit matters, else the next scheduled time (end, idle stop, event, end of a
        window) or a change of the watched outputs."""
        watched = any(not ch.at_rest and self.window_end[i] is None
                      and self._comparator_matters(i, out)
                      for i, ch in enumerate(self.channels))
        if watched or self.window_due:
            await self.be.tick()
            return
        wake = self.duration
        if self.idle_stop is not None and self.idle_since is not None:
            wake = min(wake, self.idle_since + self.idle_stop)
        if self.pending:
            wake = min(wake, self.pending[0].tick)
        for w in self.window_end:
            if w is not None:
                wake = min(wake, w)
        # mid-cycle wake-ups: inputs set there apply to that cycle's edge
        await self.be.sleep(max(wake - self.now, 1))

    @staticmethod
    def _comparator_matters(i, out):
        """Whether channel ``i``'s comparator bit can change what the core does now."""
        if out.test_offset >> i & 1:
            return True   # a live experiment's guard: the comparator ends it
        for j, sel in enumerate(out.select):
            if (sel >> i) & 1:
                return out.states[j] is BlockState.ACTIVE
        return True   # unserved: a change is a request to the allocator
