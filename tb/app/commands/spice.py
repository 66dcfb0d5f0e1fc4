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
``--plant`` (the loop closed around the channel's plant as an equivalent circuit) is not built
yet.
"""

import sys

from tb.app.errors import UsageError
from tb.bridge.evaluation import CHANNEL_NAMES
from tb.io.atomic import atomic_write
from tb.studies.spice import ngspice_missing, ngspice_version, open_loop_check, \
    open_loop_netlist


def add_arguments(parser):
    parser.add_argument("--channel", choices=CHANNEL_NAMES, default="motor",
                        help="the channel whose PID circuit design is written")
    parser.add_argument("--codes", default="6,5,9", metavar="KP,KI,KD",
                        help="the three gain codes")
    parser.add_argument("--plant", action="store_true",
                        help="close the loop around the channel's plant (not built yet)")
    parser.add_argument("-o", "--output", metavar="FILE", default="-",
                        help="netlist file ('-': standard output)")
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


def run(args):
    codes = _codes(args.codes)
    if args.plant:
        raise UsageError("--plant is not built yet: only the open-loop netlist is written")
    text = open_loop_netlist(args.channel, codes)
    if args.output == "-":
        if not args.run:
            sys.stdout.write(text)
    else:
        with atomic_write(args.output) as f:
            f.write(text)
    if args.run:
        missing = ngspice_missing()
        if missing:
            raise UsageError(f"--run: {missing}")
        print(f"{ngspice_version()}")
        print(open_loop_check(args.channel, codes).summary())
    return 0
