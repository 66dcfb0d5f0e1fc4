# amaranth: UnusedElaboratable=no
"""A tune on the board wrapper, pin to pin (issue 19): the comparator pins of a
:class:`hdl.board_top.BoardTop` say that channel 1 is out of band and feed the 1-bit error
stream, the core's own PSO tuner runs its experiments on the block, and the UART pin sends the
tune's report line. Checked against independent expectations: the line decoded from the pin is
:func:`hdl.tune_reporter.tune_report_line` of what the core reports, the reported codes are what
the channel then holds, and the start codes' fitness is the whole window (the error stream is
high on every tick while the block shows a code with Kp != 5)."""

from amaranth.hdl import Value
from amaranth.sim import Simulator

from hdl.board_top import BoardTop
from hdl.core import SwarmPidCore
from hdl.tune_reporter import tune_report_line
from hdl.uart_transmitter import uart_decode

WINDOW, DIVISOR, GOOD_KP = 16, 4, 5


def test_a_tune_on_the_board_pins_ends_in_its_uart_line():
    core = SwarmPidCore(channels=2, input_sync=2, switch_regs=True, t_o=16, window=WINDOW,
                        pso=dict(particles=2, iterations=2, seed=3))
    top = BoardTop(core, uart_divisor=DIVISOR)
    n, b = core.channels, core.gain_bits
    # comparator pins in COMPARATOR_PORTS order: out_of_band[0..N-1], err_bit[0], ovs_bit[0]
    oob = [top.comparators[i] for i in range(n)]
    err = top.comparators[n]
    kp0 = Value.cast(core.kp)[:b]                    # block 0's Kp switch code
    tx, tunes = [], []

    store_kp1 = Value.cast(core.store_kp)[b:2 * b]   # the Kp code channel 1 holds

    async def bench(ctx):
        was_busy = 0
        for cycle in range(60000):
            # channel 1 is out of band while it holds a code with Kp != 5, and so is the
            # error stream while the block shows one
            ctx.set(oob[1], int(ctx.get(store_kp1) != GOOD_KP))
            ctx.set(err, int(ctx.get(kp0) != GOOD_KP))
            busy = ctx.get(core.tuner_busy)
            if was_busy and not busy:
                tunes.append({k: ctx.get(getattr(core, k)) for k in (
                    "eval_channel", "init_fitness", "best_fitness", "result_kp", "result_ki",
                    "result_kd", "improved")})
                end = cycle
            was_busy = busy
            tx.append(ctx.get(top.uart_tx))
            await ctx.tick()
            if tunes and cycle > end + 40 * 10 * DIVISOR:
                break
        tunes[-1]["held"] = tuple(ctx.get(getattr(core, f"store_{k}"))[1]
                                  for k in ("kp", "ki", "kd"))

    sim = Simulator(top)
    sim.add_clock(1 / 12e6)
    sim.add_testbench(bench)
    sim.run()

    assert len(tunes) == 1, tunes
    t = tunes[0]
    codes = (t["result_kp"], t["result_ki"], t["result_kd"])
    assert t["eval_channel"] == 1
    assert t["init_fitness"] == WINDOW           # the start codes: an error bit on every tick
    # the error stream is silent exactly for Kp = 5: the tuner found such a code (seed 3), so
    # its best fitness is 0, it improved, and the channel holds the reported codes
    assert codes[0] == GOOD_KP and t["best_fitness"] == 0 and t["improved"] == 1
    assert t["held"] == codes
    line = tune_report_line(1, t["init_fitness"], t["best_fitness"], codes, t["improved"])
    assert uart_decode(tx, DIVISOR) == line
    assert line.startswith(b"T1 F0010>")
