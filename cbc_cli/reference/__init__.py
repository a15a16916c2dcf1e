"""The model's truth: harmonic balance and open-loop sweeps."""
