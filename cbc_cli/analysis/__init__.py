"""Harmonic bookkeeping, steady-state and invasiveness indicators (numpy)."""
