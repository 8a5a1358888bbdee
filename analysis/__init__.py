"""Analysis: pure numpy/scipy over arrays and configs (no I/O, no argparse, no printing).

Friction identification, trajectory metrics, the dither map's computation, the coast-down, the
torque sensor's calibration arithmetic. It may run the plant (``sim.wheel``) but never a device,
a driver, the composition or the command line (tests/test_architecture.py).
"""
