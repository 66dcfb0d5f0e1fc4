# amaranth: UnusedElaboratable=no
"""docs/ports.md is the table of the core's actual ports (issue 17): regenerated from the
signature of SwarmPidCore and compared, so a port added, removed or resized fails here until
``python -m hdl.port_table > docs/ports.md`` is run."""

from pathlib import Path

from hdl.core import SwarmPidCore
from hdl.port_table import port_rows, ports_markdown

ROOT = Path(__file__).resolve().parents[1]


def test_docs_ports_md_is_the_generated_table():
    assert (ROOT / "docs" / "ports.md").read_text() == ports_markdown()


def test_every_port_of_the_default_core_is_in_the_table_with_its_width():
    rows = {port: (flow, width, when) for port, flow, width, when, _ in port_rows()}
    core = SwarmPidCore(channels=3, pid_blocks=1, gain_bits=4)
    for name in core.signature.members:
        assert name in rows, name
    assert rows["select"] == ("output", "N x M", "default")
    assert rows["kp"] == ("output", "B x M", "default")
    assert rows["store_kd"] == ("output", "B x N", "default")
    assert rows["out_of_band"] == ("input", "N", "default")
    assert rows["err_bit"] == ("input", "M", "default")
    assert rows["eval_channel"] == ("output", "clog2(N)", "default")
    assert rows["state"] == ("output", "2 (BlockState) x M", "default")
    assert rows["tuner__busy"] == ("input", "1", '`tuner="external"`')
    assert rows["tuner__channel"] == ("output", "clog2(N)", '`tuner="external"`')
    assert rows["clk"][:2] == ("input", "1") and rows["rst"][:2] == ("input", "1")


def test_the_readme_links_the_port_table():
    assert "(docs/ports.md)" in (ROOT / "README.md").read_text()
