"""Continuation strategies, registered by their YAML ``type`` (offline, stepped, swept, uncorrected)."""

from . import offline, stepped, swept  # noqa: F401  (registration)
from .base import REGISTRY, ContinuationStrategy, Interrupted, Rig

__all__ = ["REGISTRY", "ContinuationStrategy", "Interrupted", "Rig", "get"]


def get(name: str) -> ContinuationStrategy:
    return REGISTRY[name]()
