"""The op-amp PID block as an ngspice netlist, and its cross-check against the behavioural model.

:func:`pid_netlist` writes one PID block of :class:`analog_models.pid_circuit.PidCircuit` at
given codes element by element, from the circuit's own values:

* every unit element of the three banks (``unit_values``, so a mismatch draw is kept), each
  switch that is on as a resistor of the bank's ``r_switch`` (an off switch is left out: the
  behavioural banks neglect off-leakage too);
  - P feedback bank (series): the segment of bit ``k`` is ``2**k`` unit resistors in series,
    bypassed by a switch when the bit is 0;
  - I input bank (parallel): one unit resistor + its own switch per unit cell switched in;
  - D input bank (parallel): one unit capacitor + its own switch per unit switched in;
* the fixed parts: ``R1``, the integrator's attenuator (``(1 - alpha) R_att`` over
  ``alpha R_att``) when ``alpha < 1``, ``Ci``, ``Rs``, ``Rd``, the summer's ``R_sum`` and
  ``R_sum / G_d``;
* four op-amp macromodels (:func:`opamp_subcircuit`) with the model's ``A0``, GBW, slew rate,
  rails, each stage's offset and the current into its inverting input
  (:attr:`~analog_models.pid_circuit.PidCircuit.bias_currents`; 0 A by default, the OPA333's
  datasheet gives +-70 pA typical, +-200 pA maximum). The non-inverting inputs sit at
  ``V_MID``, where a bias current changes nothing; the macromodel writes 0 A there.

Voltages are relative to ``V_MID``: ``V_MID`` is the SPICE ground (node 0). With the signal
ground at 2.5 V absolute, ngspice's ``gmin`` (a conductance from every node to node 0) leaks
picoamps out of the GOhm nodes of the motor's and thermal channel's banks -- an error the chip
would not have.

:func:`open_loop_check` drives the netlist with a test input (a small step, then a step that
puts every stage on a rail, then back to 0), runs ``ngspice -b`` and compares ``u`` with
:class:`analog_models.pid_circuit.PidSimulator` on the same input.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tb.bridge.evaluation import channel_preset, circuit_for

__all__ = ["opamp_subcircuit", "pid_block_lines", "pid_netlist", "ngspice_missing",
           "ngspice_version", "run_ngspice", "open_loop_stimulus", "open_loop_netlist",
           "open_loop_check", "OpenLoopCheck", "EDGE_SETTLE", "OPTIONS"]

#: time after each input edge left out of the comparison (s): the behavioural op-amps are
#: quasi-static (infinite GBW), the macromodel's are not; a full-swing slew (4.9 V at
#: 0.16 V/us) takes 31 us, and the summer's settling a few time constants of GBW / noise gain
EDGE_SETTLE = 50e-6

#: rate (1/s) at which the macromodel's state is pulled back when it passes a rail: the output
#: can pass a rail by at most slew_rate / RAIL_STIFFNESS (16 uV with the default op-amp)
RAIL_STIFFNESS = 1e10


#: capacitance of the macromodel's state node (F); the behavioural current is scaled with it.
#: ngspice's truncation-error test works on charge (``reltol |q| + chgtol``): a 1 F node would
#: make ``chgtol`` a 1e-18 V tolerance, and the run crawl in nanosecond steps (it hung on the
#: gyro's codes 3,2,1) chasing the convergence noise of a virtual ground multiplied by A0;
#: 1 nF makes it 1 nV.
STATE_CAPACITANCE = 1e-9


#: analysis options of every netlist here: gear because the rail clamp is stiff and
#: trapezoidal integration rings on it; tight tolerances because the compared figures are in
#: millivolts
OPTIONS = ".options method=gear reltol=1e-6 abstol=1e-15 vntol=1e-9 chgtol=1e-18"


def _f(x):
    """A number as ngspice reads it (full precision, no unit suffix)."""
    return f"{float(x):.10g}"


def opamp_subcircuit(name, opamp, offset, bias_current=0.0):
    """An ngspice subcircuit ``name inp inn out`` of :class:`analog_models.opamp.OpAmp`.

    The model's ``dv_o/dt = omega_p (A0 (v_plus - v_minus + v_os) - v_o)``, slew-limited to
    ``+-slew_rate`` and held inside ``rails``, is a behavioural current into a 1 F state node
    ``x``: the current is that derivative, clipped to the slew rate; a stiff one-sided
    conductance (:data:`RAIL_STIFFNESS`) stops ``x`` at the rails without winding up, so the
    output leaves a rail as soon as the input asks it to (as the behavioural stage does). The
    output is ``x`` through a voltage source (zero output impedance, as in the model); the
    inverting input draws ``bias_current`` (A, into the pin), the non-inverting none.

    Parameters
    ----------
    name : str
    opamp : analog_models.opamp.OpAmp
    offset : float
        Input offset (V), added to the non-inverting input.
    bias_current : float
        Current into the inverting input (A).

    Returns
    -------
    str
    """
    lo, hi = opamp.rails
    lin = (f"{_f(opamp.omega_p)}*({_f(opamp.a0)}*(v(inp)-v(inn)+{_f(offset)})-v(x))")
    slewed = f"max(min({lin},{_f(opamp.slew_rate)}),{_f(-opamp.slew_rate)})"
    clamp = (f"{_f(RAIL_STIFFNESS)}*(max(v(x)-{_f(hi)},0)+min(v(x)+{_f(-lo)},0))")
    return "\n".join([
        f".subckt {name} inp inn out",
        f"* A0 {opamp.a0:g}, GBW {opamp.gbw:g} Hz, slew {opamp.slew_rate:g} V/s, "
        f"rails {lo:g}..{hi:g} V (from V_MID), offset {offset:g} V",
        f"Bx 0 x I = {_f(STATE_CAPACITANCE)}*({slewed} - {clamp})",
        f"Cx x 0 {_f(STATE_CAPACITANCE)}",
        "Eo out 0 x 0 1",
        f"* input bias current into the inverting input {bias_current:g} A (the non-inverting "
        f"input sits at V_MID)",
        "Ibp inp 0 0",
        f"Ibn inn 0 {_f(bias_current)}",
        f".ends {name}",
    ])


def _bank_p(circuit, code, a, b):
    """Series bank R2 between nodes ``a`` and ``b``: segment per bit, bypass switch if 0."""
    bank = circuit.r2_bank
    lines = [f"* R2 bank (series), code {code}: segment k = 2^k unit resistors, "
             f"bypassed by a switch ({_f(bank.r_switch)} ohm) when bit k is 0"]
    node = a
    for k in range(bank.bits):
        end = b if k == bank.bits - 1 else f"p2s{k + 1}"
        units = bank.unit_values[(1 << k) - 1:(1 << (k + 1)) - 1]
        inner = node
        for j, r in enumerate(units):
            nxt = end if j == len(units) - 1 else f"p2s{k}u{j + 1}"
            lines.append(f"R2_{k}_{j} {inner} {nxt} {_f(r)}")
            inner = nxt
        if not (code >> k) & 1:
            lines.append(f"RSW2_{k} {node} {end} {_f(bank.r_switch)}")
        node = end
    return lines


def _bank_i(circuit, code, a, b):
    """Parallel bank Ri between ``a`` and ``b``: a unit resistor + switch per cell switched in."""
    bank = circuit.ri_bank
    lines = [f"* Ri bank (parallel), code {code}: unit resistor + own switch per cell"]
    for k in range(bank.bits):
        if not (code >> k) & 1:
            continue
        for j, r in enumerate(bank.unit_values[(1 << k) - 1:(1 << (k + 1)) - 1]):
            lines.append(f"RI_{k}_{j} {a} ri{k}_{j} {_f(r)}")
            lines.append(f"RSWI_{k}_{j} ri{k}_{j} {b} {_f(bank.r_switch)}")
    return lines


def _bank_d(circuit, code, a, b):
    """Parallel bank Cd between ``a`` and ``b``: a unit capacitor + switch per unit in."""
    bank = circuit.cd_bank
    lines = [f"* Cd bank (parallel), code {code}: unit capacitor + own switch per unit"]
    for k in range(bank.bits):
        if not (code >> k) & 1:
            continue
        for j, c in enumerate(bank.unit_values[(1 << k) - 1:(1 << (k + 1)) - 1]):
            lines.append(f"RSWD_{k}_{j} {a} cd{k}_{j} {_f(bank.r_switch)}")
            lines.append(f"CD_{k}_{j} cd{k}_{j} {b} {_f(c)} ic=0")
    return lines


def pid_block_lines(circuit, codes, *, v_ci=0.0):
    """The netlist lines of one PID block at ``codes``: input node ``e``, stage outputs ``vp``,
    ``vi``, ``vd``, output ``u`` (all from ``V_MID`` = node 0); ``v_ci`` is the integrator
    capacitor's initial voltage (``v(im) - v(vi)``, used with ``uic``; the op-amps' state nodes
    ``x<stage>.x`` are the caller's to set with ``.ic``)."""
    kp, ki, kd = (int(c) for c in codes)
    circuit.code_parameters([kp, ki, kd])          # validates the codes against the banks
    c = circuit
    lines = ["* " + ", ".join(f"{k} {val:g}" for k, val in c.components().items())]
    names = ("oa_p", "oa_i", "oa_d", "oa_s")
    for name, off, ib in zip(names, c.offsets, c.node_currents):
        lines.append(opamp_subcircuit(name, c.opamp, off, ib))
    lines += ["* P stage: R1 in, R2 bank feedback", f"R1 e pm {_f(c.r1)}"]
    lines += _bank_p(c, kp, "pm", "vp")
    lines.append("XP 0 pm vp oa_p")
    lines.append("* I stage: attenuator, Ri bank, Ci feedback")
    a = c.integrator_attenuation
    if a < 1.0:
        r_att = c.attenuator_resistance
        lines += [f"RATT1 e ea {_f((1.0 - a) * r_att)}", f"RATT2 ea 0 {_f(a * r_att)}"]
        src = "ea"
    else:
        src = "e"
    lines += _bank_i(c, ki, src, "im")
    lines += [f"CI im vi {_f(c.ci)} ic={_f(v_ci)}", "XI 0 im vi oa_i",
              "* D stage: Rs, Cd bank, Rd feedback", f"RS e dn {_f(c.rs)}"]
    lines += _bank_d(c, kd, "dn", "dm")
    lines += [f"RD dm vd {_f(c.rd)}", "XD 0 dm vd oa_d",
              "* summer: R_sum for P and I, R_sum / G_d for D, R_sum feedback",
              f"RSP vp sm {_f(c.r_sum)}", f"RSI vi sm {_f(c.r_sum)}",
              f"RSD vd sm {_f(c.r_sum / c.derivative_summer_gain)}",
              f"RSF sm u {_f(c.r_sum)}", "XS 0 sm u oa_s"]
    return lines


def pid_netlist(circuit, codes, *, stimulus, t_stop, t_step, output=None, title=None):
    """The ngspice netlist of one PID block at ``codes``, driven by a PWL error input.

    Nodes: ``e`` (error input, V from ``V_MID``), ``vp``, ``vi``, ``vd`` (stage outputs), ``u``
    (summer output). The transient starts from discharged capacitors (``uic``).

    Parameters
    ----------
    circuit : analog_models.pid_circuit.PidCircuit
    codes : sequence of 3 int
        ``(kp, ki, kd)`` codes.
    stimulus : (array_like, array_like)
        Times (s) and values (V) of the piecewise-linear error input ``e``.
    t_stop, t_step : float
        Transient length and output grid (s); the time step is bounded by ``t_step``.
    output : str, optional
        File the ``.control`` block writes ``time u vp vi vd`` to (``wrdata``, on the
        ``t_step`` grid); None: no ``.control`` block, a ``.print`` card instead (for a
        netlist to read, or to run by hand with ``ngspice -b``).
    title : str, optional

    Returns
    -------
    str
    """
    kp, ki, kd = (int(c) for c in codes)
    t, v = (np.asarray(x, dtype=float) for x in stimulus)
    lines = [title or f"* swarmpid PID block, codes {kp},{ki},{kd}",
             "* node 0 is V_MID (2.5 V absolute); every voltage is relative to it",
             "Ve e 0 PWL(" + " ".join(f"{_f(a)} {_f(b)}" for a, b in zip(t, v)) + ")"]
    lines += pid_block_lines(circuit, codes)
    lines += analysis_lines(t_step, t_stop, output, "v(u) v(vp) v(vi) v(vd)",
                            "v(e) v(u) v(vp) v(vi) v(vd)")
    return "\n".join(lines) + "\n"


def analysis_lines(t_step, t_stop, output, nodes, printed=None):
    """The options, the transient and its output, and ``.end``: with ``output`` the
    ``nodes`` written (``wrdata``, one time column) to that file, without it a ``.print`` of
    ``printed`` (default ``nodes``), so that ``ngspice -b FILE`` prints the table."""
    lines = [OPTIONS, f".tran {_f(t_step)} {_f(t_stop)} 0 {_f(t_step)} uic"]
    if output is None:
        lines.append(f".print tran {printed or nodes}")
    else:
        lines += [".control", "set wr_singlescale", "run", f"linearize {nodes}",
                  f"wrdata {output} {nodes}", "quit", ".endc"]
    return lines + [".end"]


def ngspice_missing():
    """Why ngspice cannot be used here (a sentence), or None when it can."""
    if shutil.which("ngspice") is None:
        return "ngspice is not installed (Debian: apt-get install ngspice)"
    return None


def ngspice_version():
    """The first version line of ``ngspice --version`` (e.g. ``ngspice-39 : ...``)."""
    proc = subprocess.run(["ngspice", "--version"], capture_output=True, text=True, timeout=30)
    for line in proc.stdout.splitlines():
        if "ngspice-" in line:
            return line.strip("* ").strip()
    return proc.stdout.strip().splitlines()[0] if proc.stdout.strip() else "ngspice"


def run_ngspice(netlist_text, output_name, *, timeout=300):
    """Run ``ngspice -b`` on a netlist whose ``.control`` block writes ``output_name``.

    Returns
    -------
    numpy.ndarray, shape (T, n)
        The columns of the ``wrdata`` file (time first).

    Raises
    ------
    RuntimeError
        ngspice failed or wrote no data (the message carries its last error line).
    """
    with tempfile.TemporaryDirectory(prefix="swarmpid-spice-") as tmp:
        path = Path(tmp) / "pid.cir"
        path.write_text(netlist_text)
        proc = subprocess.run(["ngspice", "-b", str(path)], cwd=tmp, capture_output=True,
                              text=True, timeout=timeout)
        out = Path(tmp) / output_name
        if proc.returncode != 0 or not out.exists():
            text = (proc.stderr + proc.stdout).strip().splitlines()
            errors = [ln for ln in text if "rror" in ln] or text[-1:] or ["no output"]
            raise RuntimeError(f"ngspice failed (status {proc.returncode}): {errors[0]}")
        return np.loadtxt(out, ndmin=2)


#: per channel: (segment length, behavioural step) of the open-loop test (s); the segment is a
#: few derivative-filter time constants at the low codes and lets the integrator move
#: (thermal: its top-code Kd/N is 9 s, longer than any useful test, so the D stage is seen
#: in its first 0.3 s)
OPEN_LOOP_TIMING = {"motor": (10e-3, 10e-6), "gyro": (5e-3, 10e-6), "thermal": (0.3, 1e-3)}


def open_loop_stimulus(segment, small=0.05, large=-1.0):
    """The open-loop test input: ``e`` = 0, ``small`` from ``segment``, ``large`` from
    ``2 segment``, 0 from ``3 segment`` to ``4 segment``.

    ``large`` = -1 V puts the P and D stages and the summer on a rail at every non-zero code of
    the three channels (Kp >= 1.5, N = 10) and winds the integrator up; the return to 0 checks
    how each stage leaves its rail. Edges are 1 ns ramps.

    Returns
    -------
    (numpy.ndarray, numpy.ndarray, numpy.ndarray)
        PWL times, PWL values, and the edge times.
    """
    edges = np.array([1.0, 2.0, 3.0]) * segment
    levels = [0.0, small, large, 0.0]
    t, v = [0.0], [0.0]
    for edge, before, after in zip(edges, levels[:-1], levels[1:]):
        t += [edge, edge + 1e-9]
        v += [before, after]
    t.append(4.0 * segment)
    v.append(0.0)
    return np.array(t), np.array(v), edges


@dataclass(frozen=True)
class OpenLoopCheck:
    """SPICE against :class:`~analog_models.pid_circuit.PidSimulator`, open loop.

    Attributes
    ----------
    channel : str
    codes : tuple of int
    max_du : float
        Largest ``|u_spice - u_model|`` (V) outside :data:`EDGE_SETTLE` after each edge.
    t_max : float
        Where it is (s).
    u_model_at, u_spice_at : float
        Both outputs there (V from ``V_MID``).
    max_stage : dict
        Largest difference of each stage output ``vp``, ``vi``, ``vd`` (V), same mask.
    t, u_model, u_spice : numpy.ndarray
        The compared waveforms.
    """

    channel: str
    codes: tuple
    max_du: float
    t_max: float
    u_model_at: float
    u_spice_at: float
    max_stage: dict
    t: np.ndarray
    u_model: np.ndarray
    u_spice: np.ndarray

    def summary(self):
        """One line: channel, codes, max |du| and where."""
        c = ",".join(str(x) for x in self.codes)
        stages = ", ".join(f"{k} {v * 1e3:.3g} mV" for k, v in self.max_stage.items())
        return (f"{self.channel} codes {c}: open loop max |du| = {self.max_du * 1e3:.3g} mV at "
                f"t = {self.t_max * 1e3:.4g} ms (model {self.u_model_at:+.4f} V, SPICE "
                f"{self.u_spice_at:+.4f} V); stages: {stages}")


def open_loop_netlist(channel_name, codes, *, circuit=None, output=None):
    """The open-loop test netlist of a channel's PID block (:func:`open_loop_stimulus`)."""
    circuit = circuit_for(channel_preset(channel_name)) if circuit is None else circuit
    segment, dt = OPEN_LOOP_TIMING[channel_name]
    t, v, _ = open_loop_stimulus(segment)
    return pid_netlist(circuit, codes, stimulus=(t, v), t_stop=t[-1], t_step=dt, output=output,
                       title=f"* swarmpid {channel_name} PID block, codes "
                             f"{','.join(str(int(x)) for x in codes)}, open-loop test")


def open_loop_check(channel_name, codes, *, circuit=None):
    """Run the open-loop test in ngspice and in the behavioural model; compare ``u``.

    The behavioural :class:`~analog_models.pid_circuit.PidSimulator` runs on the SPICE output
    grid (step ``dt`` of :data:`OPEN_LOOP_TIMING`; its slew limit acts per step, so the step is
    1 us where the slewing can be seen), with the input sampled there (ZOH, the edges fall on
    samples).

    Returns
    -------
    OpenLoopCheck
    """
    circuit = circuit_for(channel_preset(channel_name)) if circuit is None else circuit
    segment, dt = OPEN_LOOP_TIMING[channel_name]
    t_pwl, v_pwl, edges = open_loop_stimulus(segment)
    name = "pid_out.txt"
    data = run_ngspice(open_loop_netlist(channel_name, codes, circuit=circuit, output=name),
                       name)
    n = int(round(t_pwl[-1] / dt))
    t = np.arange(n) * dt
    # SPICE's grid is the same t_step grid (linearize); interpolate to be exact about it
    spice = {k: np.interp(t, data[:, 0], data[:, j + 1])
             for j, k in enumerate(("u", "vp", "vi", "vd"))}
    e = np.interp(t + 0.5 * dt, t_pwl, v_pwl)      # the level held over [t_k, t_k + dt)
    resp = circuit.simulate(e, dt, list(codes))
    model = {"u": resp.u[0], "vp": resp.v_p[0], "vi": resp.v_i[0], "vd": resp.v_d[0]}
    keep = np.ones(n, dtype=bool)
    for edge in np.concatenate([[0.0], edges]):
        keep &= ~((t >= edge - 0.5 * dt) & (t < edge + EDGE_SETTLE))
    du = np.where(keep, np.abs(spice["u"] - model["u"]), -1.0)
    k = int(np.argmax(du))
    stages = {s: float(np.max(np.abs(spice[s] - model[s])[keep])) for s in ("vp", "vi", "vd")}
    return OpenLoopCheck(channel_name, tuple(int(x) for x in codes), float(du[k]), float(t[k]),
                         float(model["u"][k]), float(spice["u"][k]), stages, t, model["u"],
                         spice["u"])
