"""VCD texts shared by the VCD reader tests and the ``swarmpid waves`` tests."""

#: A VCD in Icarus Verilog's style: header blocks on several lines, a nested scope, an alias
#: (``"`` is both ``tb.data`` and ``tb.dut.bus``), x/z values, a real and an integer.
ICARUS = """$date
	Sat Dec 13 06:00:00 2026
$end
$version
	Icarus Verilog
$end
$timescale
	1ps
$end
$scope module tb $end
$var reg 1 ! clk $end
$var wire 8 " data [7:0] $end
$var real 1 # vin $end
$var integer 32 $ count [31:0] $end
$scope module dut $end
$var wire 4 % state [3:0] $end
$var reg 1 & en $end
$var wire 8 " bus [7:0] $end
$upscope $end
$upscope $end
$enddefinitions $end
#0
$dumpvars
0!
bx "
r0 #
b0 $
bz %
x&
$end
#5000
1!
b1010 "
r1.5 #
b1 $
b1x %
1&
#10000
0!
b11111111 "
r-2.25e-3 #
b10 $
b0101 %
#15000
1!
bz "
z&
#20000
"""
