"""cocotb test module of the cross-simulation: runs testbenches inside the simulator.

Loaded by cocotb in the simulator process (``test_module="tb.verif.cocotb_entry"``, the default
of :func:`tb.verif.simulators.run_cocotb`), started by :mod:`tb.verif.cross_sim`, which passes
the path of a JSON spec in ``SWARMPID_XSIM_SPEC``::

    {"period_ns": 10,
     "instances": {"d0": {"prefix": "d0__", "ports": {"select": [3, false], ...}}, ...},
     "jobs": [{"id": 0, "testbench": "core_momentary", "params": {...},
               "module": "tb.verif.testbenches", "instance": "d0"}],
     "out": "/path/results.json"}

``run_jobs`` runs every job in order on the one toplevel: reset, run the testbench on the
:class:`~tb.verif.cocotb_backend.CocotbBackend` of its design instance, record the transactions
(or the exception) and the time it took. The results go to ``out`` as JSON, written atomically,
also when a job fails, so that pytest reports the failing job by name instead of a simulator
exit status.

``probe_startup`` runs only the start-up. Other layers keep their own entry (the mixed-signal
bridge's is ``tb.bridge.cocotb_entry``) and pass it as ``run_cocotb(..., test_module=...)``.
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


def _read_spec():
    with open(os.environ["SWARMPID_XSIM_SPEC"]) as f:
        return json.load(f)


def _toplevel_ports(spec):
    """``(inputs, outputs)``: the toplevel's port names over every instance of the spec."""
    inputs, outputs = [], []
    for inst in spec["instances"].values():
        for name, (_, is_input) in inst["ports"].items():
            (inputs if is_input else outputs).append(inst["prefix"] + name)
    return inputs, outputs


@cocotb.test()
async def run_jobs(dut):
    """Every job of the spec in order, results to its ``out`` (module docstring)."""
    spec = _read_spec()
    out = {"simulator": cocotb.SIM_NAME, "simulator_version": cocotb.SIM_VERSION,
           "results": [], "startup_error": None}
    session = CocotbSession(dut, period_ns=spec["period_ns"])
    try:
        await session.start(*_toplevel_ports(spec))
    except Exception as e:
        out["startup_error"] = f"{type(e).__name__}: {e}"
        _write(spec["out"], out)
        raise
    out["comb_triggers_kicked"] = session.triggers_kicked
    for job in spec["jobs"]:
        if job is not spec["jobs"][0]:
            await session.reset()
        out["results"].append(await _run_job(session, spec["instances"][job["instance"]], job))
    _write(spec["out"], out)


async def _run_job(session, inst, job):
    """One job on the backend of its design instance: its result record."""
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
    return record


@cocotb.test()
async def probe_startup(dut):
    """Start-up alone (``tb.verif.cross_sim.probe_startup``): report whether the outputs are
    defined after it, and what every output reads, without running a testbench."""
    spec = _read_spec()
    inputs, outputs = _toplevel_ports(spec)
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
