"""tb.io.vcd_write, vcd_read, vcd_time: analog nets as VCD reals, joining them with Amaranth's
VCD, GTKWave save files, the reader (also on VCDs in other tools' styles) and its errors, and
the reader on random and mutated files (issue 16: only VcdError, in bounded memory)."""

import gzip
import json
import os
import random

import numpy as np
import pytest
import vcdvcd
from amaranth import Elaboratable, Module, Signal
from amaranth.lib import enum
from amaranth.sim import Simulator

from tb.io.vcd_read import VcdError, VcdVar, format_value, read_vcd, read_vcd_header
from tb.io.vcd_time import MAX_TIME_DIGITS, Timescale, format_time, parse_time, to_vcd_units
from tb.io.vcd_write import (AnalogVcdWriter, merge_vcd, merge_vcd_files, write_analog_vcd,
                             write_gtkw)
from tests import vcd_samples
from tests.capped_run import cli_in_fork, run_forked

CLOCK_S = 1e-6
CYCLES = 30


class Mode(enum.Enum, shape=2):
    IDLE = 0
    RUN = 1
    DONE = 2


class _Sub(Elaboratable):
    def __init__(self):
        self.x = Signal(3)

    def elaborate(self, platform):
        m = Module()
        m.d.sync += self.x.eq(self.x + 1)
        return m


class _Top(Elaboratable):
    """A counter, an enum-typed register, an FSM and a submodule (whose clk is an alias)."""

    def __init__(self):
        self.cnt = Signal(8)
        self.mode = Signal(Mode)
        self.flag = Signal()

    def elaborate(self, platform):
        m = Module()
        m.submodules.sub = _Sub()
        m.d.sync += self.cnt.eq(self.cnt + 1)
        m.d.comb += self.flag.eq(self.cnt[2])
        with m.FSM():
            with m.State("WAIT"):
                with m.If(self.cnt == 3):
                    m.d.sync += self.mode.eq(Mode.RUN)
                    m.next = "WORK"
            with m.State("WORK"):
                with m.If(self.cnt == 9):
                    m.d.sync += self.mode.eq(Mode.DONE)
                    m.next = "WAIT"
        return m


def _digital_vcd(path):
    dut = _Top()
    sim = Simulator(dut)
    sim.add_clock(CLOCK_S)

    async def bench(ctx):
        await ctx.tick().repeat(CYCLES)

    sim.add_testbench(bench)
    with sim.write_vcd(str(path)):
        sim.run()


T = np.linspace(0.0, CYCLES * CLOCK_S, 301)                   # every 100 ns
SINE = 2.5 + 1.2 * np.sin(2 * np.pi * 50e3 * T)
STEP = np.where(T >= 7.05e-6, 3.3, 0.0)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("vcd")
    digital, analog, merged = d / "digital.vcd", d / "analog.vcd", d / "merged.vcd"
    _digital_vcd(digital)
    write_analog_vcd(analog, {"analog.motor.v_meas": (T, SINE), "analog.motor.u": (T, STEP)},
                     timescale="1 ns")
    merge_vcd(digital, analog, merged)
    return {"dir": d, "digital": digital, "analog": analog, "merged": merged}


# ---------------------------------------------------------------------------- analog writer

def test_analog_vcd_has_real_vars_in_scopes_and_the_stated_timescale(files):
    h = read_vcd_header(files["analog"])
    assert h.timescale == Timescale(1, "ns")
    assert {(v.full_name, v.var_type, v.scope) for v in h.vars} == {
        ("analog.motor.v_meas", "real", ("analog", "motor")),
        ("analog.motor.u", "real", ("analog", "motor"))}
    v = vcdvcd.VCDVCD(str(files["analog"]))
    assert v.timescale["unit"] == "ns" and v.timescale["magnitude"] == 1


def test_analog_vcd_values_read_back_within_float_formatting(files):
    v = vcdvcd.VCDVCD(str(files["analog"]))
    tv = v["analog.motor.v_meas"].tv
    assert [t for t, _ in tv] == [round(t * 1e9) for t in T]
    np.testing.assert_allclose([float(x) for _, x in tv], SINE, rtol=1e-15, atol=0)


def test_analog_vcd_emits_only_changes(files):
    tv = vcdvcd.VCDVCD(str(files["analog"]))["analog.motor.u"].tv
    assert [(t, float(x)) for t, x in tv] == [(0, 0.0), (7100, 3.3)]
    assert read_vcd(files["analog"]).end_time == 30000


def test_analog_writer_quantises_to_the_timescale_and_keeps_the_last_sample_of_a_tick(tmp_path):
    w = AnalogVcdWriter(timescale="1 us")
    w.add("a.x", [0.0, 0.2e-6, 0.4e-6, 1.0e-6, 1.6e-6], [1.0, 2.0, 3.0, 3.0, 4.0])
    w.add("a.x", [3e-6], [4.0])                                   # a second chunk, no change
    w.add("a.x", [4.5e-6], [5.0])                                 # halves round up
    assert w.write(tmp_path / "q.vcd") == 3
    vcd = read_vcd(tmp_path / "q.vcd")
    assert vcd.changes(vcd.var("a.x")) == [(0, "r3"), (2, "r4"), (5, "r5")]
    assert vcd.end_time == 5


def test_analog_writer_atol_drops_small_changes(tmp_path):
    t = np.arange(6) * 1e-9
    n = write_analog_vcd(tmp_path / "a.vcd", {"a.y": (t, [0, 0.001, 0.002, 0.5, 0.5005, 0.0])},
                         atol=0.01)
    vcd = read_vcd(tmp_path / "a.vcd")
    assert n == 3
    assert vcd.changes(vcd.var("a.y")) == [(0, "r0"), (3, "r0.5"), (5, "r0")]


def test_analog_writer_end_time_extends_the_file(tmp_path):
    write_analog_vcd(tmp_path / "a.vcd", {"a.y": ([0.0], [1.0])}, end_time=5e-6)
    assert read_vcd(tmp_path / "a.vcd").end_time == 5000


@pytest.mark.parametrize("name, times, values, message", [
    ("v_meas", [0.0], [1.0],
     "AnalogVcdWriter name must be a dotted name with a scope and no spaces, such as "
     "'analog.motor.v_meas', not 'v_meas'"),
    ("a..b", [0.0], [1.0],
     "AnalogVcdWriter name must be a dotted name with a scope and no spaces, such as "
     "'analog.motor.v_meas', not 'a..b'"),
    ("a.b", [0.0, 1.0], [1.0],
     "AnalogVcdWriter times and values of 'a.b' must be 1-D arrays of the same non-zero "
     "length, not shapes (2,) and (1,)"),
    ("a.b", [], [],
     "AnalogVcdWriter times and values of 'a.b' must be 1-D arrays of the same non-zero "
     "length, not shapes (0,) and (0,)"),
    ("a.b", [0.0, 2e-6, 1e-6], [1, 2, 3],
     "AnalogVcdWriter times of 'a.b' must be non-decreasing, not 1e-06 s after 2e-06 s"),
    ("a.b", [-1e-9], [1.0], "AnalogVcdWriter times of 'a.b' must be finite and >= 0"),
    ("a.b", [0.0, 1e-6], [1.0, np.nan],
     "AnalogVcdWriter values of 'a.b' must be finite, not nan (at t=1e-06 s)"),
    ("a.b", [0.0], ["x"], "AnalogVcdWriter times and values of 'a.b' must be arrays of numbers"),
])
def test_analog_writer_rejects_bad_series(name, times, values, message):
    with pytest.raises(ValueError) as info:
        AnalogVcdWriter().add(name, times, values)
    assert str(info.value) == message


def test_analog_writer_rejects_out_of_order_chunks_and_net_scope_clashes():
    w = AnalogVcdWriter()
    w.add("a.b", [0.0, 2e-6], [1.0, 2.0])
    with pytest.raises(ValueError, match=r"^AnalogVcdWriter times of 'a.b' must continue in "
                                         r"order, not 1e-06 s after 2e-06 s$"):
        w.add("a.b", [1e-6], [0.0])
    with pytest.raises(ValueError, match=r"^AnalogVcdWriter name 'a.b.c' cannot be both a net "
                                         r"and a scope \(see 'a.b'\)$"):
        w.add("a.b.c", [0.0], [0.0])
    with pytest.raises(ValueError, match=r"^AnalogVcdWriter timescale must be a power of ten "
                                         r"and a unit such as '1 ns', not '3 ns'$"):
        AnalogVcdWriter(timescale="3 ns")
    with pytest.raises(ValueError, match=r"^AnalogVcdWriter atol must be a finite number >= 0, "
                                         r"not -1$"):
        AnalogVcdWriter(atol=-1)


# ---------------------------------------------------------------------------- merge

def test_merged_vcd_has_every_digital_change_unchanged(files):
    orig = vcdvcd.VCDVCD(str(files["digital"]))
    merged = vcdvcd.VCDVCD(str(files["merged"]))
    assert orig.signals                                           # the design was traced
    for name in orig.signals:
        assert merged[name].tv == orig[name].tv, name
        assert (merged[name].var_type, merged[name].size) == (orig[name].var_type,
                                                              orig[name].size)
    assert merged.endtime == orig.endtime == round(CYCLES * CLOCK_S * 1e15)


def test_merged_vcd_has_the_finest_timescale_and_the_reals_on_it(files):
    merged = vcdvcd.VCDVCD(str(files["merged"]))
    assert merged.timescale["unit"] == "fs" and merged.timescale["magnitude"] == 1
    analog = vcdvcd.VCDVCD(str(files["analog"]))
    for name in analog.signals:
        assert merged[name].var_type == "real"
        got, want = merged[name].tv, analog[name].tv
        assert [t for t, _ in got] == [t * 1_000_000 for t, _ in want]   # ns -> fs
        np.testing.assert_allclose([float(x) for _, x in got], [float(x) for _, x in want],
                                   rtol=1e-15, atol=0)
    tv = merged["analog.motor.v_meas"].tv
    np.testing.assert_allclose([float(x) for _, x in tv], SINE, rtol=1e-15)


def test_merged_vcd_keeps_fsm_and_enum_string_vars(files):
    orig, merged = read_vcd(files["digital"]), read_vcd(files["merged"])
    strings = [v for v in orig.vars if v.is_string]
    assert {v.name for v in strings} >= {"fsm_state", "mode"}
    for var in strings:
        mvar = merged.var(var.full_name)
        assert mvar.var_type == "string"
        assert merged.changes(mvar) == orig.changes(var)
    mode = merged.changes(merged.var("bench.top.mode"))
    assert [v for _, v in mode] == ["sIDLE", "sRUN", "sDONE"]
    fsm = [v for _, v in merged.changes(merged.var("bench.top.fsm_state"))]
    assert fsm[:3] == ["sWAIT/0", "sWORK/1", "sWAIT/0"]
    # vcdvcd lists the string vars too (it does not parse their values)
    assert "bench.top.fsm_state" in vcdvcd.VCDVCD(str(files["merged"])).signals


def test_merged_vcd_identifiers_do_not_collide_and_aliases_stay_aliases(files):
    digital, analog = read_vcd_header(files["digital"]), read_vcd_header(files["analog"])
    # both inputs start numbering at "!": they would collide if copied
    assert {v.ident for v in digital.vars} & {v.ident for v in analog.vars}
    merged = read_vcd_header(files["merged"])
    by_name = {v.full_name: v.ident for v in merged.vars}
    assert len(merged.vars) == len(digital.vars) + len(analog.vars)
    assert len(set(by_name.values())) == len({v.ident for v in digital.vars}) + len(analog.vars)
    assert by_name["bench.top.clk"] == by_name["bench.top.sub.clk"]   # Amaranth's alias
    assert by_name["analog.motor.u"] != by_name["bench.top.clk"]


def test_merge_combines_scopes_of_the_same_path(tmp_path):
    a = tmp_path / "a.vcd"
    b = tmp_path / "b.vcd"
    a.write_text("$timescale 1ns $end\n$scope module bench $end\n$var wire 1 ! x $end\n"
                 "$upscope $end\n$enddefinitions $end\n#0\n0!\n#10\n1!\n")
    b.write_text("$timescale 1ns $end\n$scope module bench $end\n$scope module ch0 $end\n"
                 "$var real 64 ! u $end\n$upscope $end\n$upscope $end\n$enddefinitions $end\n"
                 "#0\nr0.5 !\n#5\nr1 !\n")
    out = merge_vcd(a, b, tmp_path / "m.vcd")
    text = (tmp_path / "m.vcd").read_text()
    assert text.count("$scope module bench $end") == 1
    assert [v.full_name for v in out.vars] == ["bench.x", "bench.ch0.u"]
    body = text.split("$enddefinitions $end\n")[1]
    assert body == "#0\n$dumpvars\n0!\nr0.5 \"\n$end\n#5\nr1 \"\n#10\n1!\n"


def test_merge_reconciles_unequal_timescales_and_keeps_the_latest_end(tmp_path):
    a = tmp_path / "a.vcd"
    b = tmp_path / "b.vcd"
    a.write_text("$timescale 10 ns $end\n$scope module d $end\n$var wire 2 ! q $end\n"
                 "$upscope $end\n$enddefinitions $end\n#0\nb0 !\n#3\nbx1 !\n#7\n")
    b.write_text("$timescale 1ps $end\n$scope module a $end\n$var real 64 ! v $end\n"
                 "$upscope $end\n$enddefinitions $end\n#0\nr0 !\n#45000\nr2 !\n#90000\n")
    out = merge_vcd(a, b, tmp_path / "m.vcd")
    assert out.timescale == Timescale(1, "ps") and out.end_time == 90000
    m = read_vcd(tmp_path / "m.vcd")
    assert m.changes(m.var("d.q")) == [(0, "b0"), (30000, "bx1")]
    assert m.changes(m.var("a.v")) == [(0, "r0"), (45000, "r2")]
    assert m.end_time == 90000
    # a coarser target timescale would lose resolution
    with pytest.raises(VcdError, match=r"^timescale 1 ns is coarser than 1 ps of "):
        merge_vcd(a, b, tmp_path / "m2.vcd", timescale="1 ns")
    # a finer one is fine
    assert merge_vcd(a, b, tmp_path / "m3.vcd", timescale="100 fs").end_time == 900000


def test_merge_of_three_inputs(files, tmp_path):
    extra = tmp_path / "gyro.vcd"
    write_analog_vcd(extra, {"analog.gyro.rate": ([0.0, 1e-5], [0.0, 1.0])})
    out = merge_vcd_files([files["digital"], files["analog"], extra], tmp_path / "m.vcd")
    assert "analog.gyro.rate" in [v.full_name for v in out.vars]
    m = vcdvcd.VCDVCD(str(tmp_path / "m.vcd"))
    assert m["analog.gyro.rate"].tv == [(0, "0"), (10_000_000_000, "1")]


def test_merge_rejects_a_signal_present_in_both_inputs(files, tmp_path):
    with pytest.raises(VcdError) as info:
        merge_vcd(files["analog"], files["analog"], tmp_path / "m.vcd")
    assert str(info.value) == (f"signal 'analog.motor.v_meas' is in both {files['analog']} "
                               f"and {files['analog']}")
    assert not (tmp_path / "m.vcd").exists()


def test_merge_with_a_malformed_input_keeps_the_old_output_whole(files, tmp_path):
    out = tmp_path / "m.vcd"
    out.write_text("previous good file\n")
    bad = tmp_path / "bad.vcd"
    bad.write_text("$timescale 1ns $end\n$scope module a $end\n$var real 64 ! v $end\n"
                   "$upscope $end\n$enddefinitions $end\n#0\nr0 !\n#10\nr1.5 ?\n")
    with pytest.raises(VcdError) as info:
        merge_vcd(files["digital"], bad, out)
    assert str(info.value) == f"{bad}:9: value change for undeclared identifier '?'"
    assert out.read_text() == "previous good file\n"
    assert sorted(os.listdir(tmp_path)) == ["bad.vcd", "m.vcd"]       # no temporary left


def test_merge_needs_timescales(tmp_path, files):
    bad = tmp_path / "nots.vcd"
    bad.write_text("$scope module a $end\n$var wire 1 ! v $end\n$upscope $end\n"
                   "$enddefinitions $end\n#0\n0!\n")
    with pytest.raises(VcdError) as info:
        merge_vcd(files["digital"], bad, tmp_path / "m.vcd")
    assert str(info.value) == f"{bad}: no $timescale, cannot align its times with the other inputs"


# ---------------------------------------------------------------------------- reader

from tests.vcd_samples import ICARUS as _ICARUS  # noqa: E402

# the same file with a $comment and a $dumpall section, which the reader skips
ICARUS = _ICARUS.replace("$enddefinitions $end\n", "$enddefinitions $end\n"
                         "$comment Show the parameter values. $end\n$dumpall\n$end\n")


def test_reader_reads_icarus_style_vcd(tmp_path):
    p = tmp_path / "icarus.vcd"
    p.write_text(ICARUS)
    vcd = read_vcd(p)
    assert vcd.timescale == Timescale(1, "ps") and vcd.version == "Icarus Verilog"
    assert [(v.full_name, v.var_type, v.size) for v in vcd.vars] == [
        ("tb.clk", "reg", 1), ("tb.data[7:0]", "wire", 8), ("tb.vin", "real", 1),
        ("tb.count[31:0]", "integer", 32), ("tb.dut.state[3:0]", "wire", 4),
        ("tb.dut.en", "reg", 1), ("tb.dut.bus[7:0]", "wire", 8)]
    data = vcd.var("tb.data")                      # without the bit-select works too
    assert vcd.changes(data) == [(0, "bx"), (5000, "b1010"), (10000, "b11111111"),
                                 (15000, "bz")]
    assert vcd.changes(vcd.var("tb.dut.bus[7:0]")) == vcd.changes(data)     # alias
    assert vcd.value_at(vcd.var("tb.vin"), 12000) == "r-2.25e-3"
    assert vcd.value_at(vcd.var("tb.vin"), 9999) == "r1.5"
    assert vcd.end_time == 20000
    assert vcd.change_counts == {"!": 4, '"': 4, "#": 3, "$": 3, "%": 3, "&": 3}
    # vcdvcd agrees on the vectors
    ref = vcdvcd.VCDVCD(str(p))
    assert ref["tb.data[7:0]"].tv == [(0, "x"), (5000, "1010"), (10000, "11111111"),
                                      (15000, "z")]


def test_reader_selects_by_glob_and_reads_gzip(tmp_path):
    p = tmp_path / "icarus.vcd.gz"
    with gzip.open(p, "wt") as f:
        f.write(ICARUS)
    vcd = read_vcd(p, ["tb.dut.*"])
    assert [v.full_name for v in vcd.select(["tb.dut.*"])] == [
        "tb.dut.state[3:0]", "tb.dut.en", "tb.dut.bus[7:0]"]
    assert vcd.changes(vcd.var("tb.dut.en")) == [(0, "x"), (5000, "1"), (15000, "z")]
    with pytest.raises(KeyError):
        vcd.changes(vcd.var("tb.clk"))             # not loaded
    with pytest.raises(KeyError):
        vcd.value_at(vcd.var("tb.clk"), 0)
    with pytest.raises(ValueError) as info:
        vcd.select(["tb.nothing*"])
    assert str(info.value) == f"no signal in {p} matches 'tb.nothing*'"


_HDR = "$timescale 1ns $end\n$scope module a $end\n$var wire 4 ! v $end\n$upscope $end\n"


@pytest.mark.parametrize("content, message", [
    ("", "empty file, not a VCD"),
    ("hello world\n", "1: not a VCD file (it starts with 'hello')"),
    ("$timescale 1ns $end\n$scope module a $end\n", "2: no $enddefinitions (not a VCD file, "
                                                   "or its header is cut off)"),
    ("$timescale 3 ns $end\n$enddefinitions $end\n", "1: bad $timescale '3 ns'"),
    ("$timescale 1ns\n$enddefinitions\n", "2: $timescale without $end"),
    ("$scope module a $end\n$var wire 4 ! $end\n", "2: bad $var 'wire 4 !': needs type, "
                                                   "size, identifier and name"),
    ("$scope module a $end\n$var wire four ! v $end\n", "2: bad $var size 'four' for 'v'"),
    ("$scope module a $end\n$var wire 1 ! v\n$var wire 1 # w $end\n", "3: $var without $end"),
    ("$upscope $end\n", "1: $upscope without an open $scope"),
    ("$scope module a $end\n$enddefinitions $end\n", "2: $scope a is never closed"),
    ("$timescale 1ns $end\nwire\n", "2: unexpected 'wire' in the header"),
    (_HDR + "$enddefinitions $end\n#0\nb0 !\n#x5\n", "8: bad timestamp '#x5' (VCD times are "
                                                     "decimal digits 0-9)"),
    (_HDR + "$enddefinitions $end\n#10\nb0 !\n#5\n", "8: time goes backwards (#5 after #10)"),
    (_HDR + "$enddefinitions $end\n#0\nb012 !\n", "7: bad vector value 'b012'"),
    (_HDR + "$enddefinitions $end\n#0\nrabc !\n", "7: bad real value 'rabc'"),
    (_HDR + "$enddefinitions $end\n#0\nb0101\n", "7: value 'b0101' without an identifier"),
    (_HDR + "$enddefinitions $end\n#0\n7!\n", "7: bad value change '7!'"),
    (_HDR + "$enddefinitions $end\n#0\n1?\n", "7: value change for undeclared identifier '?'"),
    (_HDR + "$enddefinitions $end\n#0\n$var\n", "7: unexpected '$var' after $enddefinitions"),
    (_HDR + "$enddefinitions $end\n$comment never ends\n", "6: $comment without $end"),
])
def test_malformed_vcd_gives_one_line_with_file_and_line(tmp_path, content, message):
    p = tmp_path / "bad.vcd"
    p.write_text(content)
    with pytest.raises(VcdError) as info:
        read_vcd(p)
    expected = f"{p}:{message}" if message[0].isdigit() else f"{p}: {message}"
    assert str(info.value) == expected


def test_an_unknown_header_keyword_is_bounded_even_though_it_is_skipped(tmp_path):
    # before: "$foo" followed by an endless stream was read until the stream ended (never)
    from tb.io.vcd_read import MAX_BLOCK_CHARS
    p = tmp_path / "foo.vcd"
    p.write_text("$timescale 1ns $end\n$foo " + ("word " * 1000 + "\n") * 300)
    with pytest.raises(VcdError) as info:
        read_vcd(p)
    assert str(info.value) == (f"{p}:211: $foo longer than {MAX_BLOCK_CHARS} characters "
                               f"(the limit), or without $end")


def test_binary_file_is_not_a_vcd(tmp_path):
    p = tmp_path / "x.png"
    p.write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    with pytest.raises(VcdError, match=r"x\.png:1: not a VCD file \(it starts with '\ufffdPNG'\)"):
        read_vcd(p)


def test_missing_file_is_an_os_error(tmp_path):
    with pytest.raises(FileNotFoundError):
        read_vcd(tmp_path / "nope.vcd")


# ---------------------------------------------------------------------------- times, values

@pytest.mark.parametrize("text, parsed", [
    ("12us", (12, "us")), ("3.5ms", (3.5, "ms")), ("100ns", (100, "ns")), ("250", (250, None)),
    ("1.5 us", (1.5, "us")), ("2e3ps", (2000, "ps")), ("7µs", (7, "us")), ("1S", (1, "s")),
    (".5fs", (0.5, "fs")),
])
def test_parse_time(text, parsed):
    value, unit = parse_time(text)
    assert (float(value), unit) == parsed


@pytest.mark.parametrize("text", ["", "-5us", "12xs", "us", "1.2.3ns", "1e", "nan"])
def test_parse_time_rejects(text):
    with pytest.raises(ValueError) as info:
        parse_time(text)
    assert str(info.value) == (f"bad time {text!r}: use a non-negative number with an optional "
                               f"unit s, ms, us, ns, ps, fs, ticks or te (e.g. 12us, 3.5ms, "
                               f"2500ticks, 6te); a plain number is in VCD time units")


def test_time_conversion_and_formatting():
    fs, ns10 = Timescale(1, "fs"), Timescale(10, "ns")
    assert to_vcd_units("12us", fs) == 12_000_000_000
    assert to_vcd_units("3.5ms", ns10) == 350_000
    assert to_vcd_units("15ns", ns10) == 1.5
    assert to_vcd_units("42", ns10) == 42
    assert format_time(3_500_000_000, fs) == "3.5us"
    assert format_time(0, fs) == "0" and format_time(0, fs, "us") == "0us"
    assert format_time(350_000, ns10) == "3.5ms"
    assert format_time(1, ns10) == "10ns"
    assert format_time(5, ns10, "us") == "0.05us"
    assert format_time(17, None) == "17"
    assert Timescale.parse("100ps").exponent == -10
    with pytest.raises(ValueError, match="file has no"):
        to_vcd_units("1us", None)


@pytest.mark.parametrize("token, size, radix, shown", [
    ("b1010", 8, "dec", "10"), ("b1010", 8, "hex", "0xa"), ("b1010", 8, "bin", "00001010"),
    ("bx", 8, "dec", "x"), ("bz", 4, "hex", "z"), ("b1x", 4, "dec", "001x"),
    ("b1x0z0000", 8, "hex", "0xX0"), ("bzzzz0001", 8, "hex", "0xz1"),
    ("1", 1, "dec", "1"), ("x", 1, "hex", "x"), ("r-2.25e-3", 64, "dec", "-0.00225"),
    ("r2.562790519529313", 64, "dec", "2.56279"), ("sWAIT/0", 1, "dec", "WAIT/0"),
    ("s", 1, "dec", '""'), (None, 8, "dec", "-"), ("sa\\x20b\\\\c\\td", 1, "dec", "a b\\c\\td"),
])
def test_format_value(token, size, radix, shown):
    var = VcdVar(("a",), "v", "wire", size, "!")
    assert format_value(var, token, radix) == shown


# ---------------------------------------------------------------------------- GTKWave

def test_gtkw_groups_signals_per_channel_with_analog_traces(files, tmp_path):
    out = tmp_path / "run.gtkw"
    written = write_gtkw(files["merged"], out, {
        "motor": ["bench.top.cnt", "bench.top.fsm_state", "analog.motor.*"],
        "control": ["bench.top.flag", "bench.top.mode"]})
    assert written == {"motor": ["bench.top.cnt[7:0]", "bench.top.fsm_state",
                                 "analog.motor.v_meas", "analog.motor.u"],
                       "control": ["bench.top.flag", "bench.top.mode"]}
    lines = out.read_text().splitlines()
    assert f'[dumpfile] "{files["merged"]}"' in lines
    assert "-motor" in lines and "-control" in lines
    # group markers: begin (grp_begin|blank) and end (grp_end|blank) flags around the traces
    begin = lines.index("-motor")
    assert lines[begin - 1] == "@800200"
    assert lines.index("bench.top.cnt[7:0]") > begin
    # the real nets: real + analog step (+ rjustify), then 3 stretch blanks each
    i = lines.index("analog.motor.v_meas")
    assert lines[i - 1] == "@" + format((1 << 18) | (1 << 15) | (1 << 5), "x")
    assert lines[i + 1:i + 5] == ["@20200", "-", "-", "-"]
    assert lines.count("-") == 6
    assert sorted(os.listdir(tmp_path)) == ["run.gtkw"]


def test_gtkw_opens_on_the_whole_run_draws_steps_and_leaves_out_aliases(files, tmp_path):
    import math
    from tests.vcd_samples import ICARUS
    vcd = tmp_path / "icarus.vcd"
    vcd.write_text(ICARUS)              # tb.dut.bus is an alias of tb.data
    out = tmp_path / "x.gtkw"
    written = write_gtkw(vcd, out, {"bus": ["tb.data", "tb.dut.*"], "again": ["tb.dut.bus"],
                                    "analog": ["tb.vin"]}, end_time=20000, width=1000)
    assert written == {"bus": ["tb.data[7:0]", "tb.dut.state[3:0]", "tb.dut.en"],
                       "again": [], "analog": ["tb.vin"]}
    lines = out.read_text().splitlines()
    assert lines[3:6] == ["[size] 1000 900", "[timestart] 0",
                          # 20000 ps over the wave area: 1000 px less the signal tree (400)
                          # and the names (16 characters: 168 px)
                          f"*{-math.log2(20000 / 432):.6f} " + " ".join(["-1"] * 27)]
    assert lines[lines.index("tb.vin") - 1] == "@" + format((1 << 18) | (1 << 15) | (1 << 5),
                                                            "x")
    write_gtkw(vcd, out, {"analog": ["tb.vin"]}, analog="interpolated")
    lines = out.read_text().splitlines()
    assert lines[lines.index("tb.vin") - 1] == "@" + format((1 << 18) | (1 << 16) | (1 << 5),
                                                            "x")
    assert not any(line.startswith(("[timestart]", "*")) for line in lines)
    with pytest.raises(ValueError, match=r"^write_gtkw analog must be 'step' or "
                                         r"'interpolated', not 'linear'$"):
        write_gtkw(vcd, out, {}, analog="linear")


def test_merge_leaves_out_excluded_signals_and_their_changes(files, tmp_path):
    out = tmp_path / "m.vcd"
    merge_vcd(files["digital"], files["analog"], out, exclude=("analog.motor.u",))
    vcd = read_vcd(out)
    names = [v.full_name for v in vcd.vars]
    assert "analog.motor.u" not in names and "analog.motor.v_meas" in names
    full = read_vcd(files["merged"])
    assert vcd.changes(vcd.var("analog.motor.v_meas")) == \
        full.changes(full.var("analog.motor.v_meas"))
    assert len(names) == len(full.vars) - 1


def test_gtkw_rejects_unknown_globs_unless_told(files, tmp_path):
    with pytest.raises(ValueError) as info:
        write_gtkw(files["merged"], tmp_path / "x.gtkw", {"gyro": ["analog.gyro.*"]})
    assert str(info.value) == (f"write_gtkw: no signal in {files['merged']} matches "
                               f"'analog.gyro.*' (group 'gyro')")
    assert not (tmp_path / "x.gtkw").exists()
    written = write_gtkw(files["merged"], tmp_path / "x.gtkw",
                         {"gyro": ["analog.gyro.*"], "motor": "analog.motor.u"}, strict=False)
    assert written == {"gyro": [], "motor": ["analog.motor.u"]}


def test_names_match_with_or_without_bit_select_range_suffix_and_escape():
    vec = VcdVar(("top",), "cnt", "wire", 8, "!")
    sel = VcdVar(("tb",), "data", "wire", 8, '"', "[7:0]")
    esc = VcdVar(("bench", "top"), "\\s.a", "wire", 4, "#")
    assert vec.matches("top.cnt") and vec.matches("top.cnt[7:0]") and vec.matches("*.c?t")
    assert vec.gtkw_name == "top.cnt[7:0]" and not vec.matches("top.cn")
    assert sel.matches("tb.data") and sel.matches("tb.data[7:0]")
    assert sel.gtkw_name == "tb.data[7:0]"
    assert esc.matches("bench.top.s.a") and esc.matches("bench.top.\\s.a")
    assert not vec.matches("TOP.CNT")                 # case-sensitive, like VCD names


# ---------------------------------------------------------------------------- hostile input
# A property of the reader (issue 16): on random bytes and on random mutations of real VCDs
# (Amaranth's, the project's own analog writer and merge, Icarus's, Verilator's, GTKWave's
# fst2vcd) it either reads the file or raises VcdError with a one-line printable message
# naming the file, and stays within a memory cap. The cases run in a forked child under an
# address-space cap (tests.capped_run), so a regression fails instead of eating the machine.
# Seeded: the default run takes 300 cases, `-m slow` 5000.

_SPLICES = [b"9" * 25, b"9" * 45, b"9" * 5000, b"99999999999999999999", b"4000000000", b"-1",
            b"1e999999999", b"\xd9\xa1\xd9\xa2", b"1_000", b"\x1b[2J", b"\x00", b"\xff\xfe",
            b"$scope module x $end\n" * 50, b"$upscope $end\n", b"$end", b"$var wire 3 ",
            b"$comment ", b"#", b"b", b"r", b"s", b"\n", b" ", b"$enddefinitions $end\n",
            b"b" + b"1" * 70000 + b" !\n", b"1" * 20000, b"\n#" + b"9" * 5000 + b"\n",
            b"\n#1" + b"0" * 400 + b"7\n", b"x" * 300_000, b"\t\r\x0b\x0c"]


def _mutate(rng, data):
    """1 to 4 random edits: byte flips, truncation, duplicated/deleted/swapped lines, huge
    numbers and keywords spliced in; sometimes gzip-compressed (whole or cut)."""
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(8)
        lines = data.split(b"\n")
        if op == 0 and data:
            b = bytearray(data)
            for _ in range(rng.randint(1, 8)):
                b[rng.randrange(len(b))] = rng.randrange(256)
            data = bytes(b)
        elif op == 1:
            data = data[:rng.randrange(len(data) + 1)]
        elif op == 2:
            i = rng.randrange(len(lines))
            lines[i:i] = [lines[i]] * rng.choice([1, 2, 1000])
            data = b"\n".join(lines)
        elif op == 3 and len(lines) > 1:
            del lines[rng.randrange(len(lines))]
            data = b"\n".join(lines)
        elif op == 4 and len(lines) > 1:
            i, j = rng.randrange(len(lines)), rng.randrange(len(lines))
            lines[i], lines[j] = lines[j], lines[i]
            data = b"\n".join(lines)
        else:
            i = rng.randrange(len(data) + 1)
            data = data[:i] + rng.choice(_SPLICES) + data[i:]
    if rng.random() < 0.1:
        data = gzip.compress(data)
        if rng.random() < 0.5:
            data = data[:rng.randrange(len(data) + 1)]
    return data


def _hostile_cases(seed, count, sources):
    rng = random.Random(seed)
    names = sorted(sources)
    for k in range(count):
        if k % 10 == 0:
            n = rng.choice([0, 1, 2, 100, 5000])
            yield f"random{k}", bytes(rng.randrange(256) for _ in range(n))
        else:
            name = rng.choice(names)
            yield f"{name}{k}", _mutate(rng, sources[name])


def _exercise(path):
    """Everything a caller does with a file: read it, select, values at times, formatting."""
    vcd = read_vcd(path)
    end = vcd.end_time or 0
    for var in vcd.vars[:200]:
        tokens = [vcd.value_at(var, t) for t in (0, end // 2, end)]
        tokens += [value for _, value in vcd.changes(var)[:500]]
        for token in tokens:
            for radix in ("dec", "hex", "bin"):
                shown = format_value(var, token, radix)
                assert shown.isprintable() or shown == "", shown[:80]
        var.matches("*")
    format_time(end, vcd.timescale)
    read_vcd(path, signals=[v.full_name for v in vcd.vars[:3]], window=(end // 3, end // 2))
    read_vcd_header(path)


def _sources(files):
    s = {name: getattr(vcd_samples, name).encode() for name in
         ("ICARUS", "ICARUS_REAL", "VERILATOR", "GTKWAVE_FST2VCD")}
    for key in ("digital", "analog", "merged"):
        s[f"project_{key}" if key != "digital" else "amaranth"] = files[key].read_bytes()
    return s


def _property_child(cases, tmp_dir):
    """In the capped child: every case read; anything but VcdError (or a message that is not
    one printable line naming the file) is a failure, written as JSON on stdout."""
    failures, outcome = [], {"ok": 0, "error": 0}
    path = os.path.join(tmp_dir, "case.vcd")
    for name, data in cases:
        with open(path, "wb") as f:
            f.write(data)
        try:
            _exercise(path)
            outcome["ok"] += 1
        except VcdError as exc:
            text = str(exc)
            if not (text.startswith(path) and text.isprintable() and "\n" not in text):
                failures.append([name, "bad message", text[:300]])
            outcome["error"] += 1
        except Exception as exc:               # noqa: BLE001 - what the test looks for
            failures.append([name, type(exc).__name__, str(exc)[:300]])
    print(json.dumps({"failures": failures, "outcome": outcome}))
    return 0


def _run_property(files, tmp_path, count, seed=16):
    cases = list(_hostile_cases(seed, count, _sources(files)))
    r = run_forked(lambda: _property_child(cases, str(tmp_path)), mem_mb=400,
                   timeout=30 + count // 10)
    assert r.status == 0, (r.status, r.err[-3000:])
    report = json.loads(r.out)
    assert report["failures"] == []
    # the mutations are not all fatal: both outcomes occur
    assert report["outcome"]["ok"] > count // 20 and report["outcome"]["error"] > count // 4
    assert r.peak_mb < 250, r.peak_mb
    return cases


def test_reader_on_random_and_mutated_vcds_raises_only_vcd_error(files, tmp_path):
    cases = _run_property(files, tmp_path, 300)
    # a handful through the CLI: status 0, or 2 with the reader's own one-line message (not
    # the last-resort handler's "<ExceptionType>: ... (SWARMPID_DEBUG=1 ...)")
    import tb.app.cli
    tb.app.cli.build_parser()
    p = tmp_path / "cli.vcd"
    for name, data in cases[1:300:50]:
        p.write_bytes(data)
        for extra in ([], ["--at", "0,5ns"], ["--from", "0", "--radix", "hex"]):
            r = cli_in_fork(["waves", p, *extra])
            assert r.status in (0, 2), (name, r.status, r.err[-2000:])
            if r.status == 2:
                assert r.out == "" and r.err.count("\n") == 1, (name, r.err[-2000:])
                assert r.err.startswith("swarmpid waves: error: "), (name, r.err)
                assert "SWARMPID_DEBUG" not in r.err, (name, r.err)
            assert r.peak_mb < 190


@pytest.mark.slow
def test_reader_on_many_random_and_mutated_vcds(files, tmp_path):
    _run_property(files, tmp_path, 5000, seed=1616)


def test_mutations_reach_the_limits(files):
    # the property test above exercises the limits, not only the parser's plain errors
    seen = set()
    for name, data in _hostile_cases(16, 300, _sources(files)):
        for needle, what in ((b"9" * (MAX_TIME_DIGITS + 1), "digits"), (b"1" * 70000, "width"),
                             (b"x" * 300_000, "long"), (b"\x1f\x8b", "gzip"),
                             (b"\xd9\xa1", "arabic")):
            if needle in data:
                seen.add(what)
    assert seen == {"digits", "width", "long", "gzip", "arabic"}


def test_read_vcd_keeps_only_what_the_times_or_the_window_need(tmp_path):
    rng = random.Random(5)
    p = tmp_path / "long.vcd"
    with open(p, "w") as f:
        f.write("$timescale 1 ns $end\n$scope module t $end\n"
                + "".join(f"$var wire 4 {c} s{c} $end\n" for c in "abcde")
                + "$upscope $end\n$enddefinitions $end\n")
        for t in range(0, 5000, 5):
            f.write(f"#{t}\n" + "".join(f"b{rng.randrange(16):b} {c}\n" for c in "abcde"
                                        if rng.random() < 0.5))
    full = read_vcd(p)
    for _ in range(20):
        times = sorted(rng.randrange(-3, 5010) for _ in range(rng.randint(1, 5)))
        times = [max(0, t) for t in times]
        sampled = read_vcd(p, at=times)
        lo, hi = times[0], times[-1]
        windowed = read_vcd(p, window=lambda h: (lo, hi))
        for var in full.vars:
            assert len(sampled.changes(var)) <= len(times)
            assert all(lo <= t <= hi for t, _ in windowed.changes(var)[1:])
            for t in times + [lo, hi]:
                assert sampled.value_at(var, t) == full.value_at(var, t)
                assert windowed.value_at(var, t) == full.value_at(var, t)
        assert sampled.change_counts == full.change_counts
