"""The demo's printed table (tb/app/demo.py): the fitness column and its legend, the warnings
``swarmpid tune`` gives, on rows built by hand (no scenario runs)."""

from tb.app.demo import result_warnings, table_lines
from tb.bridge.evaluation import Evaluator


def _row(**kw):
    row = {"scenario": "sustained", "channel": "motor", "event": "load", "tier": "PSO (tier 2)",
           "codes_before": [2, 0, 0], "codes_after": [15, 3, 0], "gains_before": [1, 0, 0],
           "gains_after": [2.0, 30.0, 0.0], "window_ticks": 250, "fitness_before": 480,
           "fitness_after": 37, "iae_before": 0.5, "iae_after": 0.01, "overshoot_before": 0.0,
           "overshoot_after": 3.25, "tuning_te": 12.0, "evaluations": 99, "guard_share": 0.5,
           "fitness_optimum": 25, "warnings": []}
    row.update(kw)
    return row


def test_table_has_the_fitness_and_a_legend_under_it():
    lines = table_lines([_row()], 2500)
    head = lines[0]
    assert head.index("F before->after") < head.index("IAE before->after")
    row = lines[2]
    assert row[head.index("F before->after"):].startswith("480->37 ")
    assert row[head.index("IAE before->after"):].startswith("0.5->0.01 ")
    assert head.index("IAE before->after") < head.index("F/F_opt") < head.index("OS% b->a")
    assert row[head.index("F/F_opt"):].startswith("1.48 ")         # 37 / 25
    # a row without a tune has no optimum to compare with
    untuned = table_lines([_row(tier="PID (tier 1)", fitness_optimum=None)], 2500)[2]
    assert untuned[head.index("F/F_opt"):].startswith("- ")
    assert lines[3:] == [
        "F: the chip's fitness of the codes in a step experiment under the event (the replica), "
        "a count of pulses over the 250-tick window, no unit, lower is better, at most 500 (one "
        "|e| and one overshoot pulse per tick)",
        "IAE: the integral of |error| over the same step experiment, in V s; F/F_opt: F after "
        "against the best F of all the codes under the event (1.00: the tune found the optimum; "
        "rows without a tune: -); OS%: the step experiment's overshoot in % of the step; tune "
        "t.e.: tuning time in time equivalents (1 t.e. = 2500 ticks); evals: plant experiments"]


def test_table_lists_each_rows_warnings_under_the_legend():
    lines = table_lines([_row(warnings=["w1", "w2"]), _row(channel="gyro", warnings=[])], 2500)
    assert lines[-2:] == ["warning: sustained motor (15, 3, 0): w1",
                          "warning: sustained motor (15, 3, 0): w2"]


def test_result_warnings_are_tunes_own_never_settles_and_top_code():
    ev = Evaluator("motor", window_ticks=250, scenario="load")
    codes = (15, 0, 0)
    assert result_warnings(ev, codes, ev.metrics(codes)) == [
        "the chip's step experiment never settles to 2 % inside the window (the fitness counts "
        "error to its last tick)",
        "kp at the top code (15, the largest 4-bit code): the useful gains may lie outside the "
        "range"]
    # a settling step on no top code: no warning
    m = dict(ev.metrics(codes), settling_time=0.01, overshoot=1.0)
    assert result_warnings(ev, (5, 7, 5), m) == []
