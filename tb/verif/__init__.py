"""The cocotb-style verification framework: one simulation interface (Amaranth, cocotb on
Icarus/Verilator), transactions, drivers, monitors, scoreboards, invariant monitors, the
registered testbenches and their cross-simulation on the generated Verilog."""
