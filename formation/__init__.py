"""Shared math core for bearing formations in R3 x S1 (numpy only, pure functions).

Imports no sibling package: agent/, simulator/, groundstation/ and campaign/ build on it.
"""
