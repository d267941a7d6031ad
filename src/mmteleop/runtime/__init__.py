"""Loops, clocks and the configuration of a run (layer 5): wires layers 1-4 together."""
