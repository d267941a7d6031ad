"""Master and slave controllers (layer 3). No I/O, no clocks: time comes in as an argument."""
