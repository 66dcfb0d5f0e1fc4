"""cocotb test module of the cross-simulation: runs testbenches inside the simulator.

Loaded by cocotb in the simulator process (``test_module="tb.verif.cocotb_entry"``), started by
:mod:`tb.verif.cross_sim`, which passes the path of a JSON spec in ``SWARMPID_XSIM_SPEC``::

    {"period_ns": 10,
     "instances": {"d0": {"prefix": "d0__", "ports": {"select": [3, false], ...}}, ...},
     "jobs": [{"id": 0, "testbench": "core_momentary", "params": {...},
               "module": "tb.verif.testbenches", "instance": "d0"}],
     "out": "/path/results.json"}

``run_jobs`` runs every job in order on the one toplevel: reset, run the testbench on the
:class:`~tb.verif.cocotb_backend.CocotbBackend` of its design instance, record the transactions (or
the exception) and the time it took. The results go to ``out`` as JSON, written atomically,
also when a job fails, so that pytest reports the failing job by name instead of a simulator
exit status.

``run_bridge`` runs the mixed-signal bridge (:mod:`tb.bridge.backends`) instead; ``probe_startup``
only the start-up.
"""

import importlib
import json
import os
import time
import traceback

import cocotb

from tb.io.atomic import atomic_write
from tb.verif.cocotb_backend import CocotbSession, UnresolvedValueError
from tb.verif.testbenches import TESTBENCHES


def _write(path, obj):
    with atomic_write(path) as f:
        json.dump(obj, f)


@cocotb.test()
async def run_jobs(dut):
    spec_path = os.environ["SWARMPID_XSIM_SPEC"]
    with open(spec_path) as f:
        spec = json.load(f)
    out = {"simulator": cocotb.SIM_NAME, "simulator_version": cocotb.SIM_VERSION,
           "results": [], "startup_error": None}
    inputs, outputs = [], []
    for inst in spec["instances"].values():
        for name, (_, is_input) in inst["ports"].items():
            (inputs if is_input else outputs).append(inst["prefix"] + name)
    session = CocotbSession(dut, period_ns=spec["period_ns"])
    try:
        await session.start(inputs, outputs)
    except Exception as e:
        out["startup_error"] = f"{type(e).__name__}: {e}"
        _write(spec["out"], out)
        raise
    out["comb_triggers_kicked"] = session.triggers_kicked
    for job in spec["jobs"]:
        if job is not spec["jobs"][0]:
            await session.reset()
        inst = spec["instances"][job["instance"]]
        ports = {k: (w, i) for k, (w, i) in inst["ports"].items()}
        be = session.backend(ports, inst["prefix"])
        record = {"id": job["id"], "ok": True}
        t0 = time.perf_counter()
        try:
            # a testbench registered outside tb.verif.testbenches registers itself on import
            importlib.import_module(job.get("module", "tb.verif.testbenches"))
            txs = await TESTBENCHES[job["testbench"]](be, **job["params"])
            record["transactions"] = [t.to_json() for t in txs]
        except Exception as e:
            record.update(ok=False, error=f"{type(e).__name__}: {e}",
                          traceback=traceback.format_exc())
        record["seconds"] = time.perf_counter() - t0
        record["cycles"] = be.cycle
        out["results"].append(record)
    _write(spec["out"], out)


@cocotb.test()
async def probe_startup(dut):
    """Start-up alone (``tb.verif.cross_sim.probe_startup``): report whether the outputs are defined
    after it, and what every output reads, without running a testbench."""
    with open(os.environ["SWARMPID_XSIM_SPEC"]) as f:
        spec = json.load(f)
    inputs, outputs = [], []
    for inst in spec["instances"].values():
        for name, (_, is_input) in inst["ports"].items():
            (inputs if is_input else outputs).append(inst["prefix"] + name)
    session = CocotbSession(dut, period_ns=spec["period_ns"],
                            kick_comb=spec.get("kick_comb", "auto"))
    out = {"ok": True, "error": ""}
    try:
        await session.start(inputs, outputs)
    except UnresolvedValueError as e:
        out.update(ok=False, error=str(e))
    out["kicked"] = session.triggers_kicked
    out["values"] = {n: str(getattr(dut, n).value) for n in outputs}
    _write(spec["out"], out)


@cocotb.test()
async def run_bridge(dut):
    """The mixed-signal bridge on the Verilog (``MixedSignalBridge.run(backend=...)``; see
    :func:`tb.bridge.backends.cocotb_bridge_test`)."""
    from tb.bridge.backends import cocotb_bridge_test
    await cocotb_bridge_test(dut)
