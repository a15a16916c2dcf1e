"""cbc_cli: control-based continuation experiment runner."""

__version__ = "0.1.0"
