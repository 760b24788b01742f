"""Simulation: continuous, sampled-data and batched closed loops, the hold analysis,
initial sets, Section 7's scenarios, metrics and the result format.
"""
