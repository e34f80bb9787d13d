"""Eq (24): the pressure-free simplification of (19), with K3 = 0 and erratum 6.

(19) with x3 -> mu Ps, x4 -> eta Ps, the x1 (mu - eta) term dropped (23 -> 24):

    u = K^1 x2 + (K^2 - K^3 x1^2) (omega - K1 e1 - K2 e2)
    K^1 = C~ Ps (l/2 + Delta) (Aa mu + Ab eta)   (= C~ A (mu + eta) Ps (l/2 + Delta) when Aa = Ab = A)
    K^2 = C~ M (l/2 + Delta)^2 / k,  K^3 = C~ M / k
    C~  = 1 / (f_mean Ps R sqrt(Ts) Cd C0 w (l + 2 Delta)),  w = (wa + wb)/2

Only position and velocity are fed back; K3 of the designed gains is ignored
(the acceleration error needs the pressures), as in the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ._common import check_gains, check_layout, saturate
from .params import check_params, param
from .types import Command, CylinderParams, Reference, State, ValveLayout


@dataclass(frozen=True, slots=True)
class PressureFreeParams:
    """K1, K2 of V (K3 is not used); mu, eta: the assumed Pa/Ps, Pb/Ps; f_mean of (19)."""

    gains: tuple[float, float, float] = (3375.0, 675.0, 43.5)
    # A chamber never holds less than the atmosphere's share of the supply (1 bar of 20 at most): 0.05.
    mu: float = param(0.75, ge=0.05, le=1.0, doc="assumed Pa / Ps (a pressure fraction of the supply)")
    eta: float = param(0.70, ge=0.05, le=1.0, doc="assumed Pb / Ps")
    f_mean: float = 0.75

    def __post_init__(self) -> None:
        check_gains(self.gains)
        check_params(self)
        if not 0.0 < self.f_mean <= 1.0:
            raise ValueError(f"f_mean must be in (0, 1], got {self.f_mean}")


@dataclass(frozen=True, slots=True)
class PressureFreeCoefficients:
    k_hat_1: float
    k_hat_2: float
    k_hat_3: float


def pressure_free_coefficients(cylinder: CylinderParams, params: PressureFreeParams) -> PressureFreeCoefficients:
    """K^1, K^2, K^3 of (24) per erratum 6."""
    half_plus_dead = cylinder.half_stroke_m + cylinder.dead_length_m
    width = 0.5 * (cylinder.port_width_a_m + cylinder.port_width_b_m)
    c_tilde = 1.0 / (params.f_mean * cylinder.supply_pa * cylinder.gas_constant * math.sqrt(cylinder.temperature_k)
                     * cylinder.discharge_coefficient * cylinder.sonic_coefficient * width * 2.0 * half_plus_dead)
    k_hat_1 = (c_tilde * cylinder.supply_pa * half_plus_dead
               * (cylinder.area_a_m2 * params.mu + cylinder.area_b_m2 * params.eta))
    k_hat_3 = c_tilde * cylinder.mass_kg / cylinder.heat_ratio
    return PressureFreeCoefficients(k_hat_1, k_hat_3 * half_plus_dead**2, k_hat_3)


class PressureFree5Port:
    """Eq (24) for one 5-port valve: needs only x1 and x2 (pressures are ignored)."""

    def __init__(self, cylinder: CylinderParams, params: PressureFreeParams = PressureFreeParams()) -> None:
        check_layout(cylinder, ValveLayout.FIVE_PORT, "eq24 (pressure-free, 5-port)")
        self.layout = ValveLayout.FIVE_PORT
        self.cylinder = cylinder
        self.params = params
        self.coefficients = pressure_free_coefficients(cylinder, params)
        self._k1, self._k2, _ = check_gains(params.gains)
        self._c1 = self.coefficients.k_hat_1
        self._c2 = self.coefficients.k_hat_2
        self._c3 = self.coefficients.k_hat_3
        self._umax = cylinder.max_spool_m

    def reset(self) -> None:
        """The law keeps no state between cycles."""

    def update(self, t: float, state: State, reference: Reference) -> Command:
        x1, x2 = state.x1, state.x2
        v = reference.omega - self._k1 * (x1 - reference.theta1) - self._k2 * (x2 - reference.theta2)
        u = self._c1 * x2 + (self._c2 - self._c3 * x1 * x1) * v
        return Command((saturate(u, self._umax),), requested_m=(u,))
