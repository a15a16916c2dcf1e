"""Design before the test (``cbc tune``): gains, the LMS step and the waits, from the model."""
