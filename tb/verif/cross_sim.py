"""Cross-simulation: the testbenches of :mod:`tb.verif.testbenches` on the generated Verilog.

A :class:`Job` names a registered testbench and its parameter overrides. :class:`CrossSim`
takes a list of jobs and a simulator (``"icarus"`` or ``"verilator"``):

1. it makes one toplevel, :class:`Bundle`, holding one instance of every distinct design the
   jobs need (a core, a control box, an allocator, each with its parameters); each instance's
   ports come out as ``d<k>__<port>``. One Verilog file and one build then serve every job: a
   Verilator build costs 15-30 s on two cores, most of it compiling Verilator's runtime, so one
   build instead of one per design is what keeps the cross-simulation within the test budget.
   Each design's modules are the output of :func:`hdl.verilog.to_verilog` for that design, as
   a user gets it, with only the top module's name made unique (``tests/test_cross_sim.py``
   checks this); the bundle adds a module of wires around them;
2. it builds that Verilog once per simulator, cached (:func:`tb.verif.simulators.build`);
3. it runs all jobs in one simulator process (:mod:`tb.verif.cocotb_entry`, started by
   :func:`tb.verif.simulators.run_cocotb`) and returns one :class:`Result` per job: the
   transactions, or the exception the testbench raised in the simulator.

Also here: :func:`probe_startup` (does a design come out of the start-up with every output
defined?). ``python -m tb.verif.cross_sim run|lint`` runs the cross-simulation or Verilator's
lint (:mod:`tb.verif.verilator_lint`) from the shell.

This module is the entry point of the cross-simulation: it also exports the simulator helpers of
:mod:`tb.verif.simulators` and the lint of :mod:`tb.verif.verilator_lint` that its users need.

Example::

    jobs = [Job("core_momentary"), Job("allocator_random", seed=3)]
    results = CrossSim("icarus", jobs).run()
    results[jobs[0]].transactions        # == run_amaranth("core_momentary")
"""

import argparse
import json
import re
import sys
import time
from dataclasses import dataclass, field

from hdl.core import SwarmPidCore
from hdl.verilog import to_verilog

from tb.verif.backend import port_map
from tb.verif.simulators import (BUILD_ROOT, SIMULATORS, TOP, CrossSimError, build, log_tail,
                                 run_cocotb, simulator_missing, verilator_bin_dir)
from tb.verif.testbenches import TESTBENCHES, make_dut, run_amaranth
from tb.verif.transactions import Transaction, assert_same_stream
from tb.verif.verilator_lint import GENERATOR_LINT, LintMessage, lint, lint_report

__all__ = ["SIMULATORS", "Job", "Result", "CrossSimError", "Bundle", "CrossSim", "build",
           "run_cocotb", "probe_startup", "simulator_missing", "verilator_bin_dir", "run_jobs",
           "compare", "lint", "lint_report", "LintMessage", "GENERATOR_LINT", "BUILD_ROOT",
           "TOP", "PERIOD_NS", "log_tail", "main"]

#: Clock period of the cross-simulation's runs (ns, in the builds' ``timescale``).
PERIOD_NS = 10


@dataclass(frozen=True, init=False, repr=False)
class Job:
    """A testbench with parameter overrides (JSON values), hashable.

    >>> Job("core_stuck", max_retunes=1)
    Job('core_stuck', max_retunes=1)
    """

    testbench: str
    overrides: tuple = ()

    def __init__(self, testbench, **overrides):
        if testbench not in TESTBENCHES:
            raise KeyError(f"no testbench {testbench!r}; there are {sorted(TESTBENCHES)}")
        TESTBENCHES[testbench].params(**overrides)      # rejects unknown parameters now
        object.__setattr__(self, "testbench", testbench)
        object.__setattr__(self, "overrides", tuple(sorted(
            (k, json.dumps(v)) for k, v in overrides.items())))

    @property
    def kwargs(self):
        return {k: json.loads(v) for k, v in self.overrides}

    @property
    def params(self):
        return TESTBENCHES[self.testbench].params(**self.kwargs)

    @property
    def design(self):
        """``(kind, dut_params)``; jobs with equal designs share one instance."""
        tb = TESTBENCHES[self.testbench]
        return tb.dut, tb.dut_params(**self.kwargs)

    def __repr__(self):
        args = "".join(f", {k}={v}" for k, v in self.overrides)
        return f"Job({self.testbench!r}{args})"

    def __str__(self):
        if not self.overrides:
            return self.testbench
        return f"{self.testbench}({', '.join(f'{k}={v}' for k, v in self.overrides)})"


def _design_key(design):
    return json.dumps(design, sort_keys=True)


class Bundle:
    """One Verilog toplevel holding one instance of every design, for one simulator build.

    Each design is converted on its own by :func:`hdl.verilog.to_verilog`, exactly as a user
    gets it, only with a unique top module name (``xsim_d<k>_<kind>``, its submodules follow
    the name); a plain top module of wires, :data:`TOP`, instantiates them and brings port ``p``
    of instance ``k`` out as ``d<k>__p`` (same direction and width), with one shared ``clk``
    and ``rst``. (Wrapping the designs in an Amaranth component instead would let the
    converter rename and reorder the submodules' ports, so the simulated modules would no
    longer be the standalone Verilog.)

    Parameters
    ----------
    parts : list of (str, wiring.Component)
        A label (the design's kind) and the component, per instance.

    Raises
    ------
    CrossSimError
        If a generated module's port declarations differ from the component's signature.
    """

    def __init__(self, parts):
        self.prefixes, self.modules, self.texts, self.part_ports = [], [], [], []
        for k, (kind, part) in enumerate(parts):
            module = f"xsim_d{k}_{kind}"
            text = to_verilog(part, name=module)
            ports = {name: (len(v), is_in) for name, (v, is_in) in port_map(part).items()}
            declared = _top_ports(text, module)
            want = {**ports, "clk": (1, True), "rst": (1, True)}
            if declared != want:
                raise CrossSimError(f"{module}: Verilog ports {declared} differ from the "
                                    f"signature {want}")
            self.prefixes.append(f"d{k}__")
            self.modules.append(module)
            self.texts.append(text)
            self.part_ports.append(ports)

    @classmethod
    def of_designs(cls, designs):
        """A bundle of ``(kind, params)`` designs (:attr:`Job.design`)."""
        return cls([(kind, make_dut(kind, params)) for kind, params in designs])

    def top(self):
        """The wrapper module's text."""
        decl, inst = ["  input clk;", "  input rst;"], []
        for k, (prefix, module, ports) in enumerate(zip(self.prefixes, self.modules,
                                                        self.part_ports)):
            # Escaped identifiers throughout: some ports are Verilog keywords (``assign``,
            # ``release``) and appear as ``\assign`` in the module.
            conns = [".\\clk (clk)", ".\\rst (rst)"]
            for name, (width, is_in) in ports.items():
                rng = f" [{width - 1}:0]" if width > 1 else ""
                decl.append(f"  {'input' if is_in else 'output'}{rng} {prefix}{name};")
                conns.append(f".\\{name} ({prefix}{name})")
            inst.append(f"  {module} d{k} (\n    " + ",\n    ".join(conns) + "\n  );")
        names = ["clk", "rst"] + [p + n for p, ports in zip(self.prefixes, self.part_ports)
                                  for n in ports]
        return ("// cross-simulation bundle written by tb.verif.cross_sim: a module of wires "
                "around the designs below\n"
                f"module {TOP}({', '.join(names)});\n" + "\n".join(decl) + "\n"
                + "\n".join(inst) + "\nendmodule\n")

    def verilog(self):
        """The whole file: the wrapper, then every design's own Verilog."""
        return "\n".join([self.top(), *self.texts])

    def spec(self):
        """The ``instances`` part of the cocotb entry's spec."""
        return {f"d{k}": {"prefix": p, "ports": {n: [w, i] for n, (w, i) in ports.items()}}
                for k, (p, ports) in enumerate(zip(self.prefixes, self.part_ports))}


_PORT_RE = re.compile(r"^\s*(input|output)\s*(?:\[(\d+):0\])?\s*(\\?\S+)\s*;", re.M)


def _top_ports(text, module):
    """``{name: (width, is_input)}`` declared by ``module`` in Verilog ``text``."""
    m = re.search(rf"^module {re.escape(module)}\b.*?^endmodule", text, re.S | re.M)
    if m is None:
        raise CrossSimError(f"no module {module} in the generated Verilog")
    return {name.lstrip("\\"): (int(msb) + 1 if msb else 1, kind == "input")
            for kind, msb, name in _PORT_RE.findall(m.group(0))}


@dataclass
class Result:
    """The outcome of one job on one simulator."""

    job: Job
    simulator: str
    ok: bool
    transactions: list = field(default_factory=list)
    error: str = ""
    traceback: str = ""
    cycles: int = 0
    seconds: float = 0.0

    def unwrap(self):
        """The transactions, or :class:`CrossSimError` with the simulator-side traceback."""
        if not self.ok:
            raise CrossSimError(f"{self.job} on {self.simulator} raised in the simulator: "
                                f"{self.error}\n{self.traceback}")
        return self.transactions


class CrossSim:
    """Build once, run many jobs on one simulator.

    Parameters
    ----------
    simulator : {"icarus", "verilator"}
    jobs : list of Job
        Every job that :meth:`run` may be asked for (they decide the bundle's designs).
    build_root : path, optional
        Default :data:`BUILD_ROOT`.

    Attributes
    ----------
    build_seconds : float or None
        Time of the last :meth:`build` (0.0: taken from the cache).
    run_seconds : float or None
        Wall time of the last :meth:`run`, simulator start-up included.
    """

    def __init__(self, simulator, jobs, build_root=None):
        if simulator not in SIMULATORS:
            raise ValueError(f"simulator must be one of {SIMULATORS}, not {simulator!r}")
        self.simulator = simulator
        self.jobs = list(dict.fromkeys(jobs))
        designs = list(dict.fromkeys(_design_key(j.design) for j in self.jobs))
        self.bundle = Bundle.of_designs([json.loads(d) for d in designs])
        self.instance = {j: f"d{designs.index(_design_key(j.design))}" for j in self.jobs}
        self.verilog = self.bundle.verilog()
        self.build_root = build_root
        self.build_dir = None
        self.build_seconds = self.run_seconds = None
        self.comb_triggers_kicked = None

    def build(self):
        """Build (or reuse) the simulator model; returns the build folder."""
        self.build_dir, self.build_seconds = build(self.simulator, self.verilog, self.build_root)
        return self.build_dir

    def run(self, jobs=None, keep=False):
        """Run ``jobs`` (default: all) in one simulator process; ``{job: Result}``.

        Raises
        ------
        CrossSimError
            If the simulator could not be started or did not report every job (a testbench
            that raises is not an error here: its :class:`Result` has ``ok=False``).
        """
        jobs = self.jobs if jobs is None else list(jobs)
        unknown = [j for j in jobs if j not in self.instance]
        if unknown:
            raise ValueError(f"jobs not in this CrossSim's bundle: {unknown}")
        if self.build_dir is None:
            self.build()
        spec = {"period_ns": PERIOD_NS, "instances": self.bundle.spec(),
                "jobs": [{"id": i, "testbench": j.testbench, "params": j.params,
                          "module": TESTBENCHES[j.testbench].module,
                          "instance": self.instance[j]} for i, j in enumerate(jobs)]}
        t0 = time.perf_counter()
        data = run_cocotb(self.simulator, self.build_dir, spec, keep=keep)
        self.run_seconds = time.perf_counter() - t0
        if data.get("startup_error"):
            raise CrossSimError(f"{self.simulator} start-up failed: {data['startup_error']}")
        self.comb_triggers_kicked = data.get("comb_triggers_kicked")
        results = {}
        for rec in data["results"]:
            job = jobs[rec["id"]]
            results[job] = Result(
                job, self.simulator, rec["ok"],
                [Transaction.from_json(t) for t in rec.get("transactions", [])],
                rec.get("error", ""), rec.get("traceback", ""), rec.get("cycles", 0),
                rec.get("seconds", 0.0))
        if len(results) != len(jobs):
            raise CrossSimError(f"{self.simulator} reported {len(results)} of {len(jobs)} "
                                f"jobs; end of {data['log']}:\n{log_tail(data['log'])}")
        return results


def probe_startup(simulator, component, kick_comb="auto", build_root=None):
    """Start ``component``'s Verilog as the cross-simulation does and report the outcome.

    Runs :meth:`~tb.verif.cocotb_backend.CocotbSession.start` (inputs to 0, optional comb trigger
    kick, one reset cycle) on the design alone and returns ``{"ok": bool, "error": str,
    "kicked": int, "values": {output: binstr}}``: whether every output is defined after the
    start-up, and what each output reads.
    """
    bundle = Bundle([("probe", component)])
    build_dir, _ = build(simulator, bundle.verilog(), build_root)
    return run_cocotb(simulator, build_dir, {"period_ns": PERIOD_NS,
                                             "instances": bundle.spec(),
                                             "kick_comb": kick_comb},
                      testcase="probe_startup")


def run_jobs(simulator, jobs, **kwargs):
    """``CrossSim(simulator, jobs, **kwargs).run()``."""
    return CrossSim(simulator, jobs, **kwargs).run()


def compare(job, result, reference=None):
    """Raise :class:`~tb.verif.transactions.StreamMismatch` unless ``result`` (a :class:`Result`)
    has the same transactions as the Amaranth run of ``job`` (``reference``, computed if not
    given); the message names the first differing transaction."""
    if reference is None:
        reference = run_amaranth(job.testbench, **job.kwargs)
    assert_same_stream(reference, result.unwrap(), "amaranth", result.simulator)


def main(argv=None):
    """``python -m tb.verif.cross_sim lint`` | ``run [--sim S] [TESTBENCH...]``."""
    ap = argparse.ArgumentParser(prog="python -m tb.verif.cross_sim",
                                 description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("lint", help="Verilator lint of the core (defaults, and tuner=external)")
    r = sub.add_parser("run", help="testbenches on a simulator, compared with Amaranth")
    r.add_argument("--sim", choices=SIMULATORS, default="icarus")
    r.add_argument("testbench", nargs="*", help="default: all")
    args = ap.parse_args(argv)
    if args.cmd == "lint":
        print(lint_report(SwarmPidCore()))
        print(lint_report(SwarmPidCore(tuner="external")))
        return 0
    jobs = [Job(n) for n in (args.testbench or TESTBENCHES)]
    x = CrossSim(args.sim, jobs)
    x.build()
    results = x.run()
    status = 0
    for job, res in results.items():
        try:
            compare(job, res)
            print(f"{job}: {len(res.transactions)} transactions, {res.cycles} cycles, "
                  f"same as Amaranth")
        except (AssertionError, CrossSimError) as e:
            status = 1
            print(f"{job}: {e}")
    return status


if __name__ == "__main__":
    sys.exit(main())
