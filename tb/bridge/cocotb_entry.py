"""cocotb test module of the mixed-signal bridge: loaded by cocotb in the simulator process.

:func:`tb.bridge.backends.run_on_simulator` starts ``run_bridge`` of this module
(``test_module="tb.bridge.cocotb_entry"``) through :func:`tb.verif.cross_sim.run_cocotb`, with
the path of a JSON spec in ``SWARMPID_XSIM_SPEC``; the run itself is
:func:`tb.bridge.simulator_side.cocotb_bridge_test`. The cross-simulation's own tests are in
:mod:`tb.verif.cocotb_entry`.
"""

import cocotb

from tb.bridge.simulator_side import cocotb_bridge_test


@cocotb.test()
async def run_bridge(dut):
    """The mixed-signal bridge on the Verilog (``MixedSignalBridge.run(backend=...)``)."""
    await cocotb_bridge_test(dut)
