"""The mixed-signal bridge: the digital core (Amaranth, or its Verilog under cocotb) coupled to
the analog channels, and the chip's fitness experiment on a channel (``evaluation``)."""
