"""Lowest layer: atomic output files, VCD reading and writing, progress of long commands."""
