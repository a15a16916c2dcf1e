"""Nonlinearity terms, registered by their YAML ``type``: config model, numpy formula, packing.

Each term is a pydantic model (validated once, at the config edge) with
- ``evaluate(x, v)``: the formula in numpy [N], the readable specification used by the harmonic
  balance reference and by the tests;
- ``derivatives(x, v)``: (df/dx, df/dv), for the harmonic-balance Jacobian (a jump's Dirac
  part is left out: harmonic balance then iterates on the smooth part);
- ``pack(poly, rows)``: its contribution to the plain arrays the numba plant evaluates.
The numpy formula and the jitted one are two implementations, cross-checked by the tests.
"""

from typing import Annotated, ClassVar, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from .kernels.codes import TERM_COULOMB, TERM_PIECEWISE, TERM_POWER, TERM_QUADRATIC_DAMPING

MAX_EXPONENT = 15.0


class Term(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)
    smooth: ClassVar[bool] = True

    def evaluate(self, x, v):  # pragma: no cover - interface
        raise NotImplementedError

    def derivatives(self, x, v):  # pragma: no cover - interface
        raise NotImplementedError

    def pack(self, poly: dict, rows: list) -> None:  # pragma: no cover - interface
        raise NotImplementedError


class PolynomialStiffness(Term):
    """sum_n k_n |x|^n sgn(x) [N]; exponents n >= 1 (integers or not), k_n in N/m^n."""

    type: Literal["polynomial_stiffness"] = Field(description="the term: sum_n k_n |x|^n sgn(x) [N] (eq. 25)")
    coefficients: dict[float, float] = Field(min_length=1, description="{n: k_n}: exponent n >= 1 (integer or not) to k_n [N/m^n]")

    @field_validator("coefficients", mode="before")
    @classmethod
    def _keys(cls, value):
        if isinstance(value, dict):
            out = {}
            for key, coef in value.items():
                if isinstance(key, bool) or not isinstance(key, (int, float)):
                    raise ValueError(f"exponent {key!r} is not a number")
                if not (1.0 <= float(key) <= MAX_EXPONENT):
                    raise ValueError(f"exponent {key!r} must be between 1 and {MAX_EXPONENT:g}")
                out[float(key)] = coef
            return out
        return value

    def evaluate(self, x, v):
        ax = np.abs(x)
        return np.sign(x) * sum(k * ax**n for n, k in self.coefficients.items())

    def derivatives(self, x, v):
        ax = np.abs(x)
        d = sum(n * k * ax ** (n - 1.0) for n, k in self.coefficients.items())
        return d, np.zeros_like(np.asarray(v, dtype=float))

    def pack(self, poly, rows):
        for n, k in self.coefficients.items():
            if float(n).is_integer():
                poly[int(n)] = poly.get(int(n), 0.0) + k
            else:
                rows.append((TERM_POWER, n, k))


class PiecewiseLinear(Term):
    """Dead-zone spring (eq. 27): k (|x| - clearance) sgn(x) outside the clearance, else 0 [N]."""

    type: Literal["piecewise_linear"] = Field(description="the term: k (|x| - x_lim) sgn(x) outside the clearance, 0 inside (eq. 27)")
    smooth: ClassVar[bool] = False  # continuous, but its kink needs more harmonic-balance samples
    stiffness: float = Field(description="k, the spring engaged beyond the clearance [N/m]")
    clearance: float = Field(ge=0.0, description="x_lim, half the dead zone [m]")

    def evaluate(self, x, v):
        ax = np.abs(x)
        return np.where(ax > self.clearance, self.stiffness * (ax - self.clearance) * np.sign(x), 0.0)

    def derivatives(self, x, v):
        d = np.where(np.abs(x) > self.clearance, self.stiffness, 0.0)
        return d, np.zeros_like(np.asarray(v, dtype=float))

    def pack(self, poly, rows):
        rows.append((TERM_PIECEWISE, self.stiffness, self.clearance))


class QuadraticDamping(Term):
    """c |x'| x' [N] (eq. 28), c in N s^2/m^2."""

    type: Literal["quadratic_damping"] = Field(description="the term: c |v| v (eq. 28)")
    coefficient: float = Field(description="c [N s^2/m^2]")

    def evaluate(self, x, v):
        return self.coefficient * np.abs(v) * v

    def derivatives(self, x, v):
        return np.zeros_like(np.asarray(x, dtype=float)), 2.0 * self.coefficient * np.abs(v)

    def pack(self, poly, rows):
        rows.append((TERM_QUADRATIC_DAMPING, self.coefficient, 0.0))


class CoulombFriction(Term):
    """F sgn(x') [N] (eq. 29), zero at x' = 0."""

    type: Literal["coulomb_friction"] = Field(description="the term: F sgn(v), 0 at v = 0 (eq. 29)")
    force: float = Field(ge=0.0, description="F, the friction force [N]")
    smooth: ClassVar[bool] = False

    def evaluate(self, x, v):
        return self.force * np.sign(v)

    def derivatives(self, x, v):
        z = np.zeros_like(np.asarray(x, dtype=float))
        return z, np.zeros_like(np.asarray(v, dtype=float))

    def pack(self, poly, rows):
        rows.append((TERM_COULOMB, self.force, 0.0))


REGISTRY: dict[str, type[Term]] = {
    "polynomial_stiffness": PolynomialStiffness,
    "piecewise_linear": PiecewiseLinear,
    "quadratic_damping": QuadraticDamping,
    "coulomb_friction": CoulombFriction,
}

AnyTerm = Annotated[
    Union[PolynomialStiffness, PiecewiseLinear, QuadraticDamping, CoulombFriction],
    Field(discriminator="type"),
]


def pack(terms) -> tuple[np.ndarray, np.ndarray]:
    """Plain float64 arrays (poly, rows) for :func:`cbc_cli.kernels.plant.nonlinear_force`."""
    poly: dict[int, float] = {}
    rows: list[tuple[float, float, float]] = []
    for term in terms:
        term.pack(poly, rows)
    degree = max(poly) if poly else 0
    dense = np.zeros(degree + 1)
    for n, k in poly.items():
        dense[n] = k
    table = np.array(rows, dtype=np.float64).reshape(-1, 3)
    return dense, np.ascontiguousarray(table)


def total_force(terms, x, v):
    """Sum of the terms' numpy formulas [N]."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    out = np.zeros(np.broadcast(x, v).shape)
    for term in terms:
        out = out + term.evaluate(x, v)
    return out


def total_derivatives(terms, x, v):
    """(df/dx, df/dv) summed over the terms."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    shape = np.broadcast(x, v).shape
    dx = np.zeros(shape)
    dv = np.zeros(shape)
    for term in terms:
        a, b = term.derivatives(x, v)
        dx = dx + a
        dv = dv + b
    return dx, dv


def is_smooth(terms) -> bool:
    return all(term.smooth for term in terms)
