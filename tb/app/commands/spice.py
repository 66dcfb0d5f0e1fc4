"""Write an ngspice netlist of one PID block at given codes; with --run, check it against the model.

The netlist (:func:`tb.studies.spice.pid_netlist`) is the channel's PID circuit
(:func:`tb.bridge.evaluation.circuit_for`) element by element -- every unit resistor and
capacitor of the three banks, each closed switch's on-resistance, four op-amp macromodels with
the behavioural model's A0, GBW, slew rate, rails and offsets -- driven by the open-loop test
input (:func:`tb.studies.spice.open_loop_stimulus`: a small step, a step that puts the stages
on their rails, back to 0). ``V_MID`` is the SPICE ground.

Examples::

    swarmpid spice --channel motor --codes 6,5,9 -o motor.cir   # write the netlist
    swarmpid spice --channel gyro --codes 15,15,15 --run         # run ngspice, compare

``--run`` needs ``ngspice`` on the PATH (Debian's ``ngspice`` package) and prints the largest
``|u_spice - u_model|`` outside the first 50 us after each input edge, and where it is.
With ``--plant`` the netlist is the channel's step experiment instead
(:func:`tb.studies.spice_loop.loop_netlist`): the PID block closed around the plant as an
equivalent circuit (motor: R, L, back-EMF, torque, inertia, friction, tachometer charge pump;
thermal: heater, heat capacity, thermal resistance, AD22100 lag; gyro: geared motor, axis,
rate-gyro filter) and the averaged PWM driver; ``--run`` then prints overshoot, 2 % settling
time and final value of SPICE, of the fitness loop's ``ClosedLoop`` and of ``PidSimulator`` in
a loop.

``--parts chip`` writes the design a chip could be built from
(:func:`tb.studies.static_error.chip_design`: poly resistors up to 10 MOhm for the motor and
gyro; switched-capacitor resistors, shown as their averaged resistance with their leakage and
charge injection as node currents, and a 1 nF integrator for the thermal channel) instead of
the fitness model's (resistors up to 10 GOhm). ``--bias-current`` puts a current into every
op-amp's inverting input (OPA333: 70 pA typical, 200 pA maximum).
"""

import math
import sys

from tb.app.errors import UsageError
from tb.bridge.evaluation import CHANNEL_NAMES, channel_preset, circuit_for
from tb.io.atomic import atomic_write
from tb.io.stdout import write_stdout
from tb.studies.spice import ngspice_missing, ngspice_version, open_loop_check, \
    open_loop_netlist
from tb.studies.spice_loop import loop_check, loop_netlist, loop_summary
from tb.studies.static_error import chip_design


def add_arguments(parser):
    parser.add_argument("--channel", choices=CHANNEL_NAMES, default="motor",
                        help="the channel whose PID circuit design is written")
    parser.add_argument("--codes", default="6,5,9", metavar="KP,KI,KD",
                        help="the three gain codes")
    parser.add_argument("--plant", action="store_true",
                        help="close the loop around the channel's plant (equivalent circuit) "
                             "and the averaged PWM driver: the step experiment")
    parser.add_argument("-o", "--output", metavar="FILE", default="-",
                        help="netlist file ('-': standard output)")
    parser.add_argument("--parts", choices=("model", "chip"), default="model",
                        help="the fitness model's design (resistors to 10 GOhm) or the "
                             "buildable one (poly to 10 MOhm, switched capacitors)")
    parser.add_argument("--bias-current", type=float, default=0.0, metavar="AMPS",
                        help="current into each op-amp's inverting input")
    parser.add_argument("--run", action="store_true",
                        help="run ngspice -b and print the difference to the behavioural model")


def _codes(text):
    parts = [p.strip() for p in text.split(",")]
    try:
        codes = tuple(int(p) for p in parts)
    except ValueError:
        codes = ()
    if len(codes) != 3:
        raise UsageError(f"--codes needs three comma-separated integers KP,KI,KD, not {text!r}")
    return codes


def _circuit(args):
    ib = args.bias_current
    if not (math.isfinite(ib) and abs(ib) <= 1e-6):
        raise UsageError(f"--bias-current must be a finite current within +-1e-06 A, not "
                         f"{ib:g}")
    kwargs = {"bias_currents": [ib] * 4}
    if args.parts == "chip":
        return chip_design(args.channel, **kwargs)
    return circuit_for(channel_preset(args.channel), **kwargs)


def run(args):
    codes = _codes(args.codes)
    circuit = _circuit(args)
    text = (loop_netlist if args.plant else open_loop_netlist)(args.channel, codes,
                                                               circuit=circuit)
    if args.output == "-":
        if not args.run:
            write_stdout(text)
    else:
        with atomic_write(args.output) as f:
            f.write(text)
    if args.run:
        missing = ngspice_missing()
        if missing:
            raise UsageError(f"--run: {missing}")
        print(f"{ngspice_version()}")
        if args.plant:
            print("\n".join(loop_summary(args.channel, codes,
                                         loop_check(args.channel, codes, circuit=circuit))))
        else:
            print(open_loop_check(args.channel, codes, circuit=circuit).summary())
    return 0
