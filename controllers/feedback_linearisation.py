"""Input-output feedback linearisation of the cylinder, eqs (16), (17)-(18), (19), (20)-(21).

Notation (x-coordinates, as the code computes; the paper's z are z1 = x1, z2 = x2,
z3 = (-Kf x2 + Aa x3 - Ab x4)/M (the frictionless acceleration), z4 = x4):

    La = l/2 + x1 + Delta,  Lb = l/2 - x1 + Delta,  c = k R Ts Cd C0
    x3' = -k x3 x2 / La + ga u1,   ga = c wa f^a / (Aa La)
    x4' =  k x4 x2 / Lb + gb u2,   gb = c wb f^b / (Ab Lb)

f^a = f^(x3, Ps, Pe) and f^b = f^(x4, Ps, Pe) of (3a)-(3b) are
`pneumatics.flow.chamber_flux` on the branch of the spool's sign (supply when the
spool is >= 0, exhaust when < 0); with the pressures inside (Pe, Ps) both are
> 0, so every "gain" below is > 0 and the sign of a spool command equals the
sign of its numerator. The laws therefore pick the branch from the sign of the
numerator, which is exactly the branch the plant then uses (consistent, no
fixed point to solve). Errata 1-4 of READING.md are applied throughout; the
tracking error is e = (z1, z2, z3) - theta (measured minus desired) and
V = omega - K e, which makes e' = (A1 - B1 K) e.

Case I, one 5-port valve (u1 = u, u2 = -u), eq (16):

    z3' = -(Kf/M) z3 - D + psi u,   D = k x2 (Aa x3 / La + Ab x4 / Lb) / M
    psi = c (wa f^a Lb + wb f^b La) / (M La Lb)
    u = (D + V) / psi                     =>  z3' = -(Kf/M) z3 + V

In z-coordinates D = k (z2 z3 + Kf z2^2/M)/La + Ab k (l + 2 Delta) z2 z4 / (M La Lb),
i.e. (16) with the 1/M of erratum 2 (Aa x3 = M z3 + Kf z2 + Ab z4, erratum 3).

Case II, two 3-port valves, eqs (17)-(18) re-derived (erratum 5):

    z3' = (-Kf x2' + Aa x3' - Ab x4')/M
        = -(Kf/M) z3 - D + (Aa/M) ga u1 - (Ab/M) gb u2
    z4' = k z2 z4 / Lb + gb u2

    (18)  u2 = [-k z2 z4 / Lb - q z4 + V2] / gb          =>  z4' = -q z4 + V2
    then  (Ab/M) gb u2 = (Ab/M)(-k z2 z4/Lb - q z4 + V2), the k z2 z4/Lb part cancels
          the B-chamber half of D, and with
    (17)  u1 = M / (Aa ga) [k x2 x3 Aa/(M La) - (Ab/M) q z4 + V1]
          z3' = -(Kf/M) z3 + V1 - (Ab/M) V2.

So the z4 terms carry Ab/M, (18) carries the factor Ab inside gb, and with
V2 = 0 and V1 = omega - K e the error dynamics are e' = (A1 - B1 K) e while
z4 = Pb decays as -q z4 (q > 0, `TwoValveParams.q`). We take the design's
freedom V2 = q pb_set (z4' = -q (z4 - pb_set)); pb_set = 0 is the paper's V2 = 0.
Pb cannot fall below Pe, so with V2 = 0 valve B exhausts fully, both chambers end
near Pe at rest and valve A loses its authority (measured: 98 mm peak error on the
paper's cosine, vs 1.4 mm with pb_set = 3.5e5 Pa = (Ps + Pe)/2, the default).

Implementation choice: u1 is computed as
    u1 = M / (Aa ga) [D + (Ab/M) gb u2_sent + V1]
with the u2 actually sent (after saturation). When u2 is within its limits this
is the (17) above term by term (and V1 absorbs +(Ab/M) V2, i.e. it equals (17)
with V1 = omega - K e + (Ab/M) V2); when valve B saturates, as it does with the
paper's V2 = 0, the z3 loop still stays exactly linear.

Simplified laws (19), (20)-(21): the same expressions with f^ replaced by the
constant f_mean Ps / sqrt(Ts) (f_mean = 0.75). With wa = wb this is (19) term
by term, and (20)-(21) with errata 5 (k Aa x2 x3, q z4 times Ab, (21) times Ab):
    u1 = C~1 [k Aa x2 x3 - Ab La q x4 + M La V1],  u2 = C~2 Ab [-k x2 x4 - q Lb x4 + Lb V2].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pneumatics import flow
from pneumatics.cylinder import chamber_lengths

from ._common import check_gains, check_layout, saturate
from .params import check_params, param
from .types import Command, CylinderParams, Reference, State, ValveLayout

_FLOOR_RATIO = 1e-9  # gains below this fraction of the nominal are treated as "no authority"


@dataclass(frozen=True, slots=True)
class LinearisingParams:
    """Gains of V = omega - K e; f_mean is the constant f~ of the simplified laws (19)-(21)."""

    gains: tuple[float, float, float] = (3375.0, 675.0, 43.5)
    f_mean: float = 0.75

    def __post_init__(self) -> None:
        check_gains(self.gains)
        if not 0.0 < self.f_mean <= 1.0:
            raise ValueError(f"f_mean must be in (0, 1], got {self.f_mean}")


@dataclass(frozen=True, slots=True)
class TwoValveParams(LinearisingParams):
    """q > 0: decay rate of z4 = Pb [1/s]; pb_set_pa: the level it decays to (0 = paper's V2 = 0)."""

    q: float = param(10.0, gt=0.0, le=1e6, doc="decay rate of z4 = Pb [1/s]")
    pb_set_pa: float = param(3.5e5, ge=0.0, le=5e6, doc="chamber B pressure to hold (0 = the paper's V2 = 0)")

    def __post_init__(self) -> None:
        LinearisingParams.__post_init__(self)
        check_params(self)


class _Linearising:
    """Constants and the tracking error shared by the four linearising laws."""

    layout: ValveLayout

    def __init__(self, cylinder: CylinderParams, params: LinearisingParams, layout: ValveLayout, law: str) -> None:
        check_layout(cylinder, layout, law)
        self.layout = layout
        self.cylinder = cylinder
        self.params = params
        self._k1, self._k2, self._k3 = check_gains(params.gains)
        self._mass = cylinder.mass_kg
        self._inv_mass = 1.0 / cylinder.mass_kg
        self._kf = cylinder.viscous_nspm
        self._aa = cylinder.area_a_m2
        self._ab = cylinder.area_b_m2
        self._wa = cylinder.port_width_a_m
        self._wb = cylinder.port_width_b_m
        self._k = cylinder.heat_ratio
        self._half = cylinder.half_stroke_m
        self._dead = cylinder.dead_length_m
        self._umax = cylinder.max_spool_m
        self._ps = cylinder.supply_pa
        self._pe = cylinder.exhaust_pa
        self._sqrt_t = math.sqrt(cylinder.temperature_k)
        self._cr = cylinder.critical_ratio
        self._ck = cylinder.subsonic_coefficient
        # c = k R Ts Cd C0 (the factor of every valve gain)
        self._c = (cylinder.heat_ratio * cylinder.gas_constant * cylinder.temperature_k
                   * cylinder.discharge_coefficient * cylinder.sonic_coefficient)
        self._f_const = params.f_mean * cylinder.supply_pa / self._sqrt_t

    def reset(self) -> None:
        """The law keeps no state between cycles."""

    def _virtual_input(self, x1: float, x2: float, x3: float, x4: float, ref: Reference,
                       friction: float = 0.0) -> float:
        """V = omega - K e with e = measured - desired (erratum 4).

        A known friction force d enters only the acceleration x2' = z3 - d/M fed back in e3:
        the law's cancellation of z3' stays exact (z3 holds x2' only through -Kf x2'/M, and
        with e3 from the true acceleration the error obeys e' = (A1 - B1 K) e - B1 d'/M).
        """
        accel = (-self._kf * x2 + self._aa * x3 - self._ab * x4 - friction) * self._inv_mass
        return (ref.omega - self._k1 * (x1 - ref.theta1) - self._k2 * (x2 - ref.theta2)
                - self._k3 * (accel - ref.theta3))

    def _flux(self, pressure: float, branch: float) -> float:
        return flow.chamber_flux(pressure, branch, self._ps, self._pe, self._sqrt_t,
                                       self._cr, self._ck, self._k)


class FeedbackLinearisation5Port(_Linearising):
    """Eq (16): exact input-output linearisation, one 5-port valve."""

    def __init__(self, cylinder: CylinderParams, params: LinearisingParams = LinearisingParams(),
                 law: str = "eq16 (feedback linearisation, 5-port)") -> None:
        super().__init__(cylinder, params, ValveLayout.FIVE_PORT, law)
        la = lb = self._half + self._dead
        self._psi_floor = _FLOOR_RATIO * self._c * (self._wa + self._wb) * self._f_const / (self._mass * la * lb)

    def _psi(self, x3: float, x4: float, la: float, lb: float, branch: float) -> float:
        fa = self._flux(x3, branch)
        fb = self._flux(x4, -branch)
        return self._c * (self._wa * fa * lb + self._wb * fb * la) * self._inv_mass / (la * lb)

    def update(self, t: float, state: State, reference: Reference) -> Command:
        x1, x2, x3, x4 = state.x1, state.x2, state.x3, state.x4
        la, lb = chamber_lengths(x1, self._half, self._dead)
        drift = self._k * x2 * (self._aa * x3 / la + self._ab * x4 / lb) * self._inv_mass
        numerator = drift + self._virtual_input(x1, x2, x3, x4, reference, state.friction_n)
        branch = 1.0 if numerator >= 0.0 else -1.0
        psi = self._psi(x3, x4, la, lb, branch)
        u = numerator / (psi if psi > self._psi_floor else self._psi_floor)
        return Command((saturate(u, self._umax),), requested_m=(u,))


class Simplified5Port(FeedbackLinearisation5Port):
    """Eq (19): (16) with f^ -> f_mean Ps / sqrt(Ts) (still uses the measured pressures)."""

    def __init__(self, cylinder: CylinderParams, params: LinearisingParams = LinearisingParams()) -> None:
        super().__init__(cylinder, params, law="eq19 (simplified, 5-port)")

    def _psi(self, x3: float, x4: float, la: float, lb: float, branch: float) -> float:
        return self._c * self._f_const * (self._wa * lb + self._wb * la) * self._inv_mass / (la * lb)


class FeedbackLinearisationTwoValve(_Linearising):
    """Eqs (17)-(18), re-derived (see the module docstring): two 3-port valves."""

    def __init__(self, cylinder: CylinderParams, params: TwoValveParams = TwoValveParams(),
                 law: str = "eq17 (feedback linearisation, two 3-port valves)") -> None:
        if not isinstance(params, TwoValveParams):
            raise ValueError("the two-valve laws need TwoValveParams (with q)")
        super().__init__(cylinder, params, ValveLayout.TWO_THREE_PORT, law)
        self._q = params.q
        self._v2 = params.q * params.pb_set_pa
        la = self._half + self._dead
        self._ga_floor = _FLOOR_RATIO * self._c * self._wa * self._f_const / (self._aa * la)
        self._gb_floor = _FLOOR_RATIO * self._c * self._wb * self._f_const / (self._ab * la)

    def _gain_a(self, x3: float, la: float, branch: float) -> float:
        return self._c * self._wa * self._flux(x3, branch) / (self._aa * la)

    def _gain_b(self, x4: float, lb: float, branch: float) -> float:
        return self._c * self._wb * self._flux(x4, branch) / (self._ab * lb)

    def update(self, t: float, state: State, reference: Reference) -> Command:
        x1, x2, x3, x4 = state.x1, state.x2, state.x3, state.x4
        la, lb = chamber_lengths(x1, self._half, self._dead)
        k, umax = self._k, self._umax
        # (18): valve B shapes z4 = Pb.
        numerator_b = -k * x2 * x4 / lb - self._q * x4 + self._v2
        gb = self._gain_b(x4, lb, 1.0 if numerator_b >= 0.0 else -1.0)
        u2 = numerator_b / (gb if gb > self._gb_floor else self._gb_floor)
        u2_sent = saturate(u2, umax)
        # (17): valve A linearises z3, cancelling the B-chamber flow actually commanded.
        drift = k * x2 * (self._aa * x3 / la + self._ab * x4 / lb) * self._inv_mass
        numerator_a = (drift + self._ab * self._inv_mass * gb * u2_sent
                       + self._virtual_input(x1, x2, x3, x4, reference, state.friction_n))
        ga = self._gain_a(x3, la, 1.0 if numerator_a >= 0.0 else -1.0)
        u1 = self._mass * numerator_a / (self._aa * (ga if ga > self._ga_floor else self._ga_floor))
        return Command((saturate(u1, umax), u2_sent), requested_m=(u1, u2))


class SimplifiedTwoValve(FeedbackLinearisationTwoValve):
    """Eqs (20)-(21) with errata 5: (17)-(18) with f^ -> f_mean Ps / sqrt(Ts)."""

    def __init__(self, cylinder: CylinderParams, params: TwoValveParams = TwoValveParams()) -> None:
        super().__init__(cylinder, params, law="eq20 (simplified, two 3-port valves)")

    def _gain_a(self, x3: float, la: float, branch: float) -> float:
        return self._c * self._wa * self._f_const / (self._aa * la)

    def _gain_b(self, x4: float, lb: float, branch: float) -> float:
        return self._c * self._wb * self._f_const / (self._ab * lb)
