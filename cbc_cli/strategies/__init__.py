"""Continuation strategies, registered by their YAML ``type``: the S-curve strategies (offline,
stepped, swept, uncorrected) in REGISTRY, the curve strategies (arclength, pll, backbone) in CURVES."""

from . import arclength, offline, pll, stepped, swept  # noqa: F401  (registration)
from .base import REGISTRY, ContinuationStrategy, Interrupted
from .curves import CURVES, CurveStrategy

__all__ = ["CURVES", "REGISTRY", "ContinuationStrategy", "CurveStrategy", "Interrupted", "get", "get_curve"]


def get(name: str) -> ContinuationStrategy:
    return REGISTRY[name]()


def get_curve(name: str) -> CurveStrategy:
    return CURVES[name]()
