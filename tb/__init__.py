"""Mixed-signal verification of the swarmpid chip, in five layers (lowest first).

``tb.io``       atomic files, VCD reading/writing, the progress reporter
``tb.verif``    the cocotb-style framework: backends, drivers, monitors, scoreboards, cross-sim
``tb.bridge``   the mixed-signal bridge: the core's simulation coupled to the analog channels
``tb.studies``  tune, baselines, sweep, synthesis, faults, mismatch
``tb.app``      the ``swarmpid`` command line, the demo and scenarios

A module imports its own layer or a lower one, never a higher one, and never another module's
``_private`` name (docs/architecture.md; checked by tests/test_layering.py).
"""
