# amaranth: UnusedElaboratable=no
"""SwarmPidCore with T > 1 external tuner ports: the RTL equals SwarmPidCoreModel cycle by
cycle, blocks are tuned in parallel, and each result reaches its own block and channel."""

import random

import pytest
from amaranth.sim import Simulator

from hdl.control_box import BlockState
from hdl.core import SwarmPidCore, SwarmPidCoreModel
from tb.verif.core_runs import CoreProbe
from tests.test_control_box import set_tuner_ports


def _drive(tuners, rng):
    """The T tuners' side of the port this cycle (each a dict with ``remaining``/``job``)."""
    busy = done = improved = 0
    kp, ki, kd = [0] * len(tuners), [0] * len(tuners), [0] * len(tuners)
    for t, tu in enumerate(tuners):
        if tu["remaining"]:
            busy |= 1 << t
            if tu["remaining"] == 1:
                done |= 1 << t
                kp[t], ki[t], kd[t], imp = tu["result"]
                improved |= imp << t
    return dict(busy=busy, done=done, kp=kp, ki=ki, kd=kd, improved=improved)


def _observe(tuners, outs, rng, log, cycle):
    for t, tu in enumerate(tuners):
        if tu["remaining"]:
            tu["remaining"] -= 1
        if (outs["tuner_start"] >> t) & 1:
            assert not tu["remaining"]
            tu["result"] = (rng.randrange(16), rng.randrange(16), rng.randrange(16),
                            int(rng.random() < 0.7))
            tu["remaining"] = rng.randint(3, 40)
            log.append((cycle, t, outs["tuner_block"][t], outs["tuner_channel"][t],
                        tu["result"]))


@pytest.mark.parametrize("n, m, t, seed", [(4, 2, 2, 1), (8, 4, 2, 2), (6, 3, 3, 3)])
def test_rtl_equals_model_with_t_tuners(n, m, t, seed):
    params = dict(channels=n, pid_blocks=m, t_o=6, settle=2, max_retunes=2, tuners=t)
    probe = CoreProbe(SwarmPidCore(tuner="external", **params))
    model = SwarmPidCoreModel(**params)
    rng = random.Random(seed)
    tuners_rtl = [{"remaining": 0} for _ in range(t)]
    log = []
    due = {}
    parallel = loads = 0
    oob = [0] * n
    core = probe.core
    ports = [core.tuner[k] for k in range(t)]

    async def bench(ctx):
        nonlocal parallel, loads
        for c in range(4000):
            outs = probe.decode(ctx.get(probe.digest))
            exp = model.outputs()
            for key, val in exp.items():
                assert outs[key] == val, f"cycle {c}: {key} RTL {outs[key]} != model {val}"
            parallel += sum(s is BlockState.TUNING for s in outs["state"]) >= 2
            for i in range(n):
                if oob[i]:
                    oob[i] = int(rng.random() > 0.01)
                else:
                    oob[i] = int(rng.random() < 0.02)
            mask = sum(b << i for i, b in enumerate(oob))
            inp = _drive(tuners_rtl, rng)
            ctx.set(core.out_of_band, mask)
            set_tuner_ports(ctx, ports, inp)
            _observe(tuners_rtl, outs, rng, log, c)
            new = model.step(mask, **inp)
            for ch, codes in due.pop(c, []):
                # one cycle after the done: the block loads, the channel's store takes them
                assert (new["store_kp"][ch], new["store_ki"][ch], new["store_kd"][ch]) == codes
                loads += 1
            for k in range(t):
                if (inp["done"] >> k) & 1 and (inp["improved"] >> k) & 1:
                    ch = [e for e in log if e[1] == k][-1][3]
                    due.setdefault(c + 1, []).append(
                        (ch, (inp["kp"][k], inp["ki"][k], inp["kd"][k])))
            await ctx.tick()

    sim = Simulator(probe)
    sim.add_clock(1e-6)
    sim.add_testbench(bench)
    sim.run()
    assert parallel > 0 and loads > 0
    assert {e[1] for e in log} == set(range(t)), "every tuner port served a block"


def test_pso_core_takes_one_tuner_only():
    with pytest.raises(ValueError) as info:
        SwarmPidCore(pid_blocks=2, tuners=2)
    assert str(info.value) == ("SwarmPidCore tuners=2 needs tuner='external' (the on-chip "
                               "PSO tuner is built once)")


def test_verilog_command_writes_t_tuner_ports(tmp_path):
    import subprocess
    import sys
    out = tmp_path / "core.v"
    proc = subprocess.run([sys.executable, "-m", "tb.app.cli", "verilog", "--tuner", "external",
                           "--channels", "6", "--pid-blocks", "3", "--tuners", "2", "-o",
                           str(out)], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    text = out.read_text()
    assert "//   tuners" in text and "tuner__1__start" in text and "tuner__2__start" not in text
    bad = subprocess.run([sys.executable, "-m", "tb.app.cli", "verilog", "--pid-blocks", "2",
                          "--tuners", "2", "-o", str(tmp_path / "bad.v")],
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and not (tmp_path / "bad.v").exists()
    assert bad.stderr.strip() == ("swarmpid verilog: error: SwarmPidCore tuners=2 needs "
                                  "tuner='external' (the on-chip PSO tuner is built once)")
