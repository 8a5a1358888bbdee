"""Composition: flight code + backends + sinks, assembled for each way the project flies.

The only package that may import both ``drivers`` and ``sim`` (docs/architecture.md): simulation
runs, emulated and real bench rigs, hardware in the loop, the bench experiments.
"""
