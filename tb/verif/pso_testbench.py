"""A cross-simulation testbench of the PSO tuner on its own: one tune on a fitness landscape.

The core's testbenches (:mod:`tb.verif.testbenches`) run the core with its tuner port external,
so the tuner's own logic, its particle RAM and its fitness memo (block RAMs on an iCE40) are in
none of their streams. This one drives a :class:`~hdl.pso_tuner.PsoTuner` alone: a ``start``
with the init codes, each plant experiment (``eval_start``) answered ``latency`` clocks later
with the fitness of the codes on a quadratic bowl (:class:`~hdl.landscapes.Bowl`), and the
result when ``done`` rises. The stream holds a transaction per request (the codes, the
iteration and the particle) and one for the result, so two simulations of the same design (the
RTL on Amaranth, its netlist on Icarus: :mod:`tb.studies.gate_level`) must agree request for
request. Importing this module registers the design kind ``pso_tuner`` and the testbench
``pso_tune``.
"""

from hdl.landscapes import Bowl
from hdl.pso_tuner import PsoTuner
from tb.verif.testbenches import DUT_PARAMS, register_dut, testbench
from tb.verif.transactions import Transaction, TransactionLog

__all__ = ["pso_tune"]

#: The tuner parameters the testbench sets (the rest are :class:`PsoTuner`'s defaults, the
#: paper's swarm coefficients); 4-bit codes, 3 channels.
PSO_PARAMS = ("particles", "iterations", "seed", "memo_bits", "eval_budget")

if "pso_tuner" not in DUT_PARAMS:
    register_dut("pso_tuner", PSO_PARAMS,
                 lambda **p: PsoTuner(gain_bits=4, channels=3, skip_unmoved=True, **p))


@testbench("pso_tuner")
async def pso_tune(be, particles=4, iterations=3, seed=7, memo_bits=0, eval_budget=0,
                   init=(2, 3, 4), latency=3, center=(9, 5, 12), cycles=20000):
    """One tune: every request answered ``latency`` clocks after its ``eval_start`` with the
    bowl's fitness, until ``done`` (or ``cycles``)."""
    bowl = Bowl(4, center=tuple(center))
    log = TransactionLog()
    for name, value in zip(("port__init_kp", "port__init_ki", "port__init_kd"), init):
        be.set(name, value)
    be.set("port__channel", 1)
    be.set("port__start", 1)
    await be.tick()
    be.set("port__start", 0)
    due = None
    requests = 0
    for _ in range(cycles):
        if be.get("port__done"):
            codes = [be.get("port__kp"), be.get("port__ki"), be.get("port__kd")]
            log.emit(Transaction(be.cycle, "tuner", "done", {
                "codes": codes, "improved": be.get("port__improved"),
                "best": be.get("best_fitness"), "init": be.get("init_fitness"),
                "evals_actual": be.get("evals_actual")}))
            break
        if be.get("eval_start"):
            codes = (be.get("cand_kp"), be.get("cand_ki"), be.get("cand_kd"))
            log.emit(Transaction(be.cycle, "tuner", "request", {
                "codes": list(codes), "iteration": be.get("iteration"),
                "particle": be.get("particle")}))
            due = (be.cycle + latency, int(bowl(codes)))
            requests += 1
        answer = due is not None and be.cycle >= due[0]
        be.set("fitness", due[1] if answer else 0)
        be.set("fitness_valid", int(answer))
        if answer:
            due = None
        await be.tick()
    log.emit(Transaction(be.cycle, "bench", "end", {"requests": requests}))
    return list(log)
