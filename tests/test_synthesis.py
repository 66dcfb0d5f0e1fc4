"""The synthesis and place-and-route wrappers (tb/studies/synthesis.py), run on stand-in tools
(shell scripts that record their command lines), so that the flow's decisions are checked
without minutes of Yosys and nextpnr: the ABC9 fallback, and which netlist ``--fmax`` places."""

import pytest


def _fake_yosys(tmp_path, body):
    script = tmp_path / "fake-yosys"
    script.write_text("#!/bin/sh\n" + body)
    script.chmod(0o755)
    return [str(script)]


def test_synthesis_retries_a_silent_abc9_crash_with_dff(tmp_path):
    """The WebAssembly ABC9 dies without a word on the registered-switch core: the report
    retries once with ``-dff`` and says so; a failure with a message is not retried."""
    from tb.studies import synthesis
    calls = tmp_path / "calls"
    # fails silently unless -dff is on its command line
    yosys = _fake_yosys(tmp_path, f'echo "$@" >> {calls}\n'
                                  'case "$*" in *-dff*) exit 0;; *) exit 1;; esac\n')
    assert synthesis.run_synth(yosys, tmp_path, "synth_ice40 {fallback} -top x", 10) == "-dff"
    lines = calls.read_text().splitlines()
    assert len(lines) == 2 and "-dff" not in lines[0] and "-dff" in lines[1]
    loud = _fake_yosys(tmp_path, 'echo "ERROR: no such module" >&2\nexit 1\n')
    with pytest.raises(RuntimeError) as info:
        synthesis.run_synth(loud, tmp_path, "synth_ice40 {fallback} -top x", 10)
    assert str(info.value) == "yosys synth_ice40 failed: ERROR: no such module"
    # a silent failure with -dff too is tried once more (the WebAssembly Yosys, once, under
    # load); the third call succeeds here
    flaky = tmp_path / "flaky"
    once = _fake_yosys(tmp_path, f'echo x >> {flaky}\n'
                                 f'[ "$(wc -l < {flaky})" -ge 3 ] && exit 0\nexit 1\n')
    assert synthesis.run_synth(once, tmp_path, "synth_ice40 {fallback} -top x", 10) == "-dff"
    assert len(flaky.read_text().splitlines()) == 3
    silent = _fake_yosys(tmp_path, "exit 1\n")
    with pytest.raises(RuntimeError) as info:
        synthesis.run_synth(silent, tmp_path, "synth_ice40 {fallback} -top x", 10)
    assert str(info.value) == "yosys synth_ice40 failed: (no output, also with -dff)"


def test_fmax_with_dsp_places_the_dsp_netlist_on_the_up5k_only(tmp_path, monkeypatch):
    """``verilog --dsp --report --fmax`` used to place a netlist synthesized without ``-dsp``
    (its Fmax was the LUT multiplier's); the HX8K has no MAC16, so only the UP5K is placed."""
    from tb.studies import synthesis
    calls = tmp_path / "calls"
    yosys = _fake_yosys(tmp_path, f'echo "yosys $*" >> {calls}\n')
    pnr = tmp_path / "fake-nextpnr"
    pnr.write_text("#!/bin/sh\n"
                   f'echo "nextpnr $*" >> {calls}\n'
                   'while [ $# -gt 0 ]; do [ "$1" = --report ] && out=$2; shift; done\n'
                   'echo \'{"fmax": {"clk": {"achieved": 24.5}}}\' > "$out"\n')
    pnr.chmod(0o755)
    monkeypatch.setattr(synthesis, "find_yosys", lambda: yosys)
    monkeypatch.setattr(synthesis, "find_nextpnr", lambda: [str(pnr)])
    ports = [("clk", 1, True), ("rst", 1, True), ("a", 2, True), ("y", 3, False)]
    assert synthesis.ice40_fmax("module swarmpid_core; endmodule\n", ports, dsp=True) == \
        {"up5k": 24.5}
    lines = calls.read_text().splitlines()
    assert "-dsp" in lines[0] and len(lines) == 2 and "--up5k" in lines[1]
    calls.unlink()
    assert synthesis.ice40_fmax("module swarmpid_core; endmodule\n", ports) == \
        {"up5k": 24.5, "hx8k": 24.5}
    lines = calls.read_text().splitlines()
    assert "-dsp" not in lines[0] and len(lines) == 3
