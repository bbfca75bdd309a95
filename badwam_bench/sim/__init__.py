"""Simulation: Meta-World episodes from (task, seed), the scripted experts, and their cached demonstrations."""
