"""How the network runs fast: the linear scan as custom operators with an exact backward (`scan.py`) and the
inductor options for compiling it (`compiling.py`)."""
