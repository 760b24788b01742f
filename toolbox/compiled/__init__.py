"""Compiled code: the law as a casadi graph, the generated C kernel and the C sources every
compiled FMU shares (``c/``).
"""
