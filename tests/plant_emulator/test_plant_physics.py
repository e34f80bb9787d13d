"""Physics checks of the plant: flow law, pressures, friction, end stops, valve, layouts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.types import CylinderParams, ValveLayout
from plant_emulator import (
    FrictionParams,
    Plant,
    PlantParams,
    PlantState,
    ValveParams,
    derivatives,
    integrator,
    pack_params,
    paper_initial_state,
)
from plant_emulator.valve import flow_opening
from pneumatics.flow import chamber_flux, flow_ratio

CYL = CylinderParams()
AREA = CYL.area_a_m2
SQRT_T = math.sqrt(CYL.temperature_k)


def flux(p_chamber: float, spool: float, compiled: bool = False) -> float:
    fn = integrator._compiled["chamber_flux"] if compiled else chamber_flux
    return fn(p_chamber, spool, CYL.supply_pa, CYL.exhaust_pa, SQRT_T, CYL.critical_ratio,
              CYL.subsonic_coefficient, CYL.heat_ratio)


def at_rest(x1: float, net_force_n: float, p_b: float = 3e5) -> PlantState:
    return PlantState(x1=x1, x2=0.0, x3=p_b + net_force_n / AREA, x4=p_b)


# --- flow law -------------------------------------------------------------------------

def test_choked_and_subsonic_branches_and_continuity_at_critical_ratio():
    k = CYL.heat_ratio
    assert CYL.critical_ratio == pytest.approx(0.528, abs=1e-3)
    assert CYL.subsonic_coefficient == pytest.approx(3.864, abs=1e-3)
    assert CYL.sonic_coefficient == pytest.approx(0.0404, abs=1e-4)
    # Choked: the flux does not depend on the downstream pressure.
    assert flux(1.5e5, 1e-3) == pytest.approx(CYL.supply_pa / SQRT_T)
    assert flux(2.5e5, 1e-3) == pytest.approx(CYL.supply_pa / SQRT_T)
    # Subsonic: the closed form.
    pr = 5e5 / 6e5
    expected = 6e5 * 3.864 * math.sqrt(pr ** (2 / k) - pr ** ((k + 1) / k)) / SQRT_T
    assert flux(5e5, 1e-3) == pytest.approx(expected, rel=1e-3)
    cr = CYL.critical_ratio
    below = flow_ratio(cr * (1 - 1e-9), cr, CYL.subsonic_coefficient, k)
    above = flow_ratio(cr * (1 + 1e-9), cr, CYL.subsonic_coefficient, k)
    assert above == pytest.approx(below, abs=1e-6)
    # The compiled copy is the same function.
    integrator.compiled()
    for p in (1.2e5, 3e5, 5e5, 5.99e5, 6.5e5, 0.8e5):
        for spool in (1e-3, -1e-3):
            assert flux(p, spool, compiled=True) == pytest.approx(flux(p, spool), rel=1e-12)


def test_reverse_flow_sign():
    p = pack_params(PlantParams())
    # Chamber A above supply while connected to supply: air flows out, Pa falls.
    _, _, dpa, _ = derivatives(0.0, 0.0, 7e5, 3e5, 1e-3, -1e-3, False, 1.0, p)
    assert dpa < 0.0
    # Chamber A below exhaust while connected to exhaust: air flows in, Pa rises.
    _, _, dpa, _ = derivatives(0.0, 0.0, 0.6e5, 3e5, -1e-3, 1e-3, False, 1.0, p)
    assert dpa > 0.0
    # Chamber B: filling raises it, exhausting lowers it.
    _, _, _, dpb = derivatives(0.0, 0.0, 3e5, 3e5, -1e-3, 1e-3, False, 1.0, p)
    assert dpb > 0.0
    _, _, _, dpb = derivatives(0.0, 0.0, 3e5, 3e5, 1e-3, -1e-3, False, 1.0, p)
    assert dpb < 0.0


def test_derivatives_follow_equations_1a_to_1d():
    """Hand-evaluated (1a)-(1d) in the choked regime at a moving state."""
    fr = FrictionParams(coulomb_n=20.0)
    p = pack_params(PlantParams(friction=fr))
    x1, x2, x3, x4, u = 0.1, 0.4, 2.0e5, 3.0e5, 0.7e-3
    k, r, t = 1.4, 287.0, 293.0
    c0 = math.sqrt(k / r * (2 / (k + 1)) ** ((k + 1) / (k - 1)))
    mdot_a = 0.8 * c0 * 8e-3 * u * 6e5 / math.sqrt(t)       # supply -> A, choked (2/6 < Cr)
    mdot_b = -0.8 * c0 * 8e-3 * u * 3e5 / math.sqrt(t)      # B -> exhaust, choked (1/3 < Cr)
    dx3 = k / (AREA * (0.5 + x1 + 0.1)) * (r * t * mdot_a - x3 * AREA * x2)
    dx4 = k / (AREA * (0.5 - x1 + 0.1)) * (r * t * mdot_b + x4 * AREA * x2)
    dx2 = (AREA * x3 - AREA * x4 - 15.0 * x2 - 20.0) / 10.0
    got = derivatives(x1, x2, x3, x4, u, -u, False, 1.0, p)
    assert got == pytest.approx((x2, dx2, dx3, dx4), rel=1e-9)


# --- pressures and end stops ---------------------------------------------------------------

def test_full_open_runs_into_both_stops_keep_pressures_physical_and_position_in_stroke():
    params = PlantParams(friction=FrictionParams(static_n=45.0, coulomb_n=20.0))
    plant = Plant(params, paper_initial_state())
    seen_stops = set()
    for k in range(4000):
        plant.advance(1e-3, (1e-3 if k < 2000 else -1e-3,))
        s = plant.state
        assert math.isfinite(s.x1) and math.isfinite(s.x2)
        assert s.x3 > 0.0 and s.x4 > 0.0 and math.isfinite(s.x3) and math.isfinite(s.x4)
        assert -0.5 <= s.x1 <= 0.5
        seen_stops.add(s.at_stop)
        if k == 1999:  # held at +l/2 for a while: A at supply, B at exhaust
            assert s.x1 == 0.5 and s.at_stop == 1 and s.stuck and s.x2 == 0.0
            assert s.x3 == pytest.approx(CYL.supply_pa, rel=0.01)
            assert s.x4 == pytest.approx(CYL.exhaust_pa, rel=0.01)
    assert plant.state.x1 == -0.5 and plant.state.at_stop == -1
    assert {-1, 1} <= seen_stops


def test_held_against_a_stop_while_pushed_outward_leaves_when_pushed_inward():
    params = PlantParams()  # no static friction: only the stop holds it
    plant = Plant(params, PlantState(x1=-0.5, x2=0.0, x3=3e5, x4=4e5))  # pushed outward (-x)
    assert plant.state.at_stop == -1 and plant.state.stuck
    plant.advance(0.05, (0.0,))  # valve closed: nothing changes
    assert plant.state.x1 == -0.5
    for _ in range(300):
        plant.advance(1e-3, (1e-3,))  # fill A: the force turns inward
    assert plant.state.x1 > -0.5 and plant.state.at_stop == 0 and plant.state.x2 > 0.0


# --- friction ---------------------------------------------------------------------------

@pytest.mark.parametrize("force_n", [40.0, -40.0, 0.0])
def test_static_friction_holds_below_breakaway(force_n):
    plant = Plant(PlantParams(friction=FrictionParams(static_n=45.0, coulomb_n=20.0)), at_rest(0.0, force_n))
    plant.advance(0.5, (0.0,))
    assert plant.state.stuck and plant.state.x1 == 0.0 and plant.state.x2 == 0.0
    assert plant.acceleration_mps2 == 0.0


@pytest.mark.parametrize("force_n", [50.0, -50.0])
def test_breakaway_above_static_with_coulomb_opposing_the_force(force_n):
    plant = Plant(PlantParams(friction=FrictionParams(static_n=45.0, coulomb_n=20.0)), at_rest(0.0, force_n))
    assert not plant.state.stuck
    plant.advance(1e-5, (0.0,))
    expected = (force_n - math.copysign(20.0, force_n)) / 10.0  # (F - Kc sign F) / M
    assert plant.acceleration_mps2 == pytest.approx(expected, rel=0.02)
    assert math.copysign(1.0, plant.state.x2) == math.copysign(1.0, force_n)


def test_moving_piston_sticks_when_force_is_below_static():
    # Sliding at 0.1 m/s with a closed valve and balanced pressures: Coulomb + viscous stop it, then it sticks.
    plant = Plant(PlantParams(friction=FrictionParams(static_n=45.0, coulomb_n=20.0)),
                  PlantState(x1=0.0, x2=0.1, x3=3e5, x4=3e5))
    for _ in range(200):
        plant.advance(1e-3, (0.0,))
    s = plant.state
    assert s.stuck and s.x2 == 0.0 and 0.0 < s.x1 < 0.01
    held_at = s.x1
    plant.advance(0.2, (0.0,))
    assert plant.state.x1 == held_at


def test_position_dependent_static_and_coulomb_profiles_are_used():
    friction = FrictionParams(static_profile=((-0.2, 100.0), (0.2, 10.0)),
                              coulomb_profile=((-0.2, 5.0), (0.2, 5.0), (0.3, 30.0)))
    params = PlantParams(friction=friction)
    assert Plant(params, at_rest(-0.3, 50.0)).state.stuck           # Ks = 100 N there (held beyond the end)
    assert Plant(params, at_rest(0.0, 50.0)).state.stuck            # Ks = 55 N at the middle
    assert not Plant(params, at_rest(0.1, 50.0)).state.stuck        # Ks = 32.5 N
    for x1, kc in ((0.1, 5.0), (0.25, 17.5), (0.4, 30.0)):
        plant = Plant(params, at_rest(x1, 50.0))
        plant.advance(1e-6, (0.0,))
        assert plant.acceleration_mps2 == pytest.approx((50.0 - kc) / 10.0, rel=0.01)


# --- valve -------------------------------------------------------------------------------

def test_flow_opening_dead_band():
    assert flow_opening(0.05e-3, 0.1e-3) == 0.0
    assert flow_opening(-0.05e-3, 0.1e-3) == 0.0
    assert flow_opening(0.3e-3, 0.1e-3) == pytest.approx(0.2e-3)
    assert flow_opening(-0.3e-3, 0.1e-3) == pytest.approx(-0.2e-3)


def test_dead_band_blocks_small_commands_in_the_plant():
    params = PlantParams(valve=ValveParams(dead_band_m=0.1e-3))
    initial = PlantState(x1=-0.5, x2=0.0, x3=2e5, x4=4e5)
    small = Plant(params, initial)
    small.advance(0.1, (0.08e-3,))
    assert small.state.x3 == 2e5 and small.state.x4 == 4e5 and small.state.spool_m == (0.08e-3,)
    large = Plant(params, initial)
    large.advance(0.1, (0.3e-3,))
    assert large.state.x3 > 2.1e5


def test_null_offset_saturation_and_first_order_lag():
    params = PlantParams(valve=ValveParams(time_constant_s=5e-3, null_offset_m=0.2e-3))
    plant = Plant(params, PlantState(x1=-0.5, x2=0.0, x3=2e5, x4=4e5))
    plant.advance(5e-3, (0.5e-3,))
    target = 0.7e-3
    assert plant.state.spool_m[0] == pytest.approx(target * (1 - math.exp(-1.0)), rel=1e-9)
    plant.advance(0.2, (5e-3,))  # far beyond the stroke: saturates at max_spool_m
    assert plant.state.spool_m[0] == pytest.approx(CYL.max_spool_m, rel=1e-9)
    idle = Plant(params, PlantState(x1=-0.5, x2=0.0, x3=2e5, x4=4e5))
    idle.advance(0.1, (0.0,))  # commanded zero, the offset still opens A to supply
    assert idle.state.spool_m[0] == pytest.approx(0.2e-3, rel=1e-6) and idle.state.x3 > 2.1e5


def test_stuck_valve_fault_freezes_the_spool():
    plant = Plant(PlantParams(), paper_initial_state())
    plant.advance(0.01, (0.4e-3,))
    plant.set_valve_stuck(0)
    assert plant.valve_stuck(0)
    plant.advance(0.05, (-1e-3,))
    assert plant.state.spool_m == (0.4e-3,)
    plant.release_valve(0)
    plant.advance(1e-3, (-1e-3,))
    assert plant.state.spool_m == (-1e-3,)
    configured = Plant(PlantParams(valve=ValveParams(stuck_at_m=-0.3e-3)), paper_initial_state())
    configured.advance(0.01, (1e-3,))
    assert configured.state.spool_m == (-0.3e-3,)


def test_two_three_port_valves_are_independent():
    params = PlantParams(cylinder=CylinderParams(layout=ValveLayout.TWO_THREE_PORT))
    both_fill = Plant(params, PlantState(x1=0.0, x2=0.0, x3=2e5, x4=2e5, spool_m=(0.0, 0.0)))
    both_fill.advance(0.5, (1e-3, 1e-3))
    s = both_fill.state
    assert s.x3 > 5e5 and s.x4 > 5e5 and abs(s.x1) < 0.05 and s.spool_m == (1e-3, 1e-3)
    differential = Plant(params, PlantState(x1=0.0, x2=0.0, x3=3e5, x4=3e5, spool_m=(0.0, 0.0)))
    differential.advance(0.2, (1e-3, -1e-3))
    assert differential.state.x1 > 0.01
    with pytest.raises(ValueError, match="2 value"):
        differential.advance(1e-3, (1e-3,))


def test_five_port_mirrors_b_and_moves_both_ways():
    for u, sign in ((0.5e-3, 1.0), (-0.5e-3, -1.0)):
        plant = Plant(PlantParams(), PlantState(x1=0.0, x2=0.0, x3=3e5, x4=3e5))
        plant.advance(0.2, (u,))
        assert math.copysign(1.0, plant.state.x1) == sign


def test_numba_and_plain_python_paths_agree():
    params = PlantParams(friction=FrictionParams(static_n=30.0, coulomb_n=20.0))
    fast, slow = Plant(params, paper_initial_state()), Plant(params, paper_initial_state(), use_numba=False)
    for k in range(150):
        u = (0.8e-3 if k < 100 else -0.8e-3,)
        fast.advance(1e-3, u)
        slow.advance(1e-3, u)
    a, b = fast.state, slow.state
    assert np.allclose([a.x1, a.x2, a.x3, a.x4], [b.x1, b.x2, b.x3, b.x4], rtol=1e-9, atol=1e-12)


def test_user_errors_are_one_line_value_errors():
    with pytest.raises(ValueError, match="outside the stroke"):
        Plant(PlantParams(), PlantState(x1=0.7, x2=0.0, x3=3e5, x4=3e5))
    with pytest.raises(ValueError, match="dead_band_m"):
        PlantParams(valve=ValveParams(dead_band_m=2e-3))
    with pytest.raises(ValueError, match="strictly increasing"):
        FrictionParams(static_profile=((0.1, 10.0), (0.0, 5.0)))
    with pytest.raises(ValueError, match="1 valve"):
        PlantParams(valve=(ValveParams(), ValveParams()))
    plant = Plant(PlantParams(), paper_initial_state())
    with pytest.raises(ValueError, match="finite"):
        plant.advance(1e-3, (math.nan,))
    with pytest.raises(ValueError, match="dt_s"):
        plant.advance(0.0, (0.0,))


class _CostClock:
    """A cost clock on which every plain-Python advance costs `per_call_s` (two reads per advance)."""

    def __init__(self, per_advance_s: float) -> None:
        self.per_read_s = per_advance_s / 2
        self.now = 0.0

    def __call__(self) -> float:
        self.now += self.per_read_s
        return self.now


@pytest.fixture
def fresh_auto_account(monkeypatch):
    from plant_emulator import plant as plant_module

    monkeypatch.setattr(plant_module, "_python_cost_paid_s", 0.0)
    monkeypatch.setattr(integrator, "numba_loaded", lambda: False)
    return plant_module


def test_auto_kernel_stays_plain_python_while_it_is_cheap(fresh_auto_account):
    m = fresh_auto_account
    plant = Plant(PlantParams(), paper_initial_state(), kernel="auto",
                  auto=m.RentOrBuy(run_length_s=2.0, cost_clock=_CostClock(30e-6)))
    for _ in range(2000):
        plant.advance(1e-3, (0.2e-3,))
    assert plant.kernel == "python"


def test_auto_kernel_switches_when_the_rest_of_the_run_would_pay_for_numba(fresh_auto_account):
    m = fresh_auto_account
    clock = _CostClock(30e-6)
    plant = Plant(PlantParams(), paper_initial_state(), kernel="auto",
                  auto=m.RentOrBuy(run_length_s=20.0, cost_clock=clock))
    twin = Plant(PlantParams(), paper_initial_state(), kernel="python")
    for _ in range(m.AUTO_WINDOW_ADVANCES):     # cheap (moving): 18 s x 30 us/ms < numba's price
        plant.advance(1e-3, (0.2e-3,))
        twin.advance(1e-3, (0.2e-3,))
    assert plant.kernel == "python"
    clock.per_read_s = 350e-6 / 2               # at rest: 10x dearer, and most of the run still to go
    for _ in range(m.AUTO_WINDOW_ADVANCES - 1):
        plant.advance(1e-3, (0.2e-3,))
        twin.advance(1e-3, (0.2e-3,))
    assert plant.kernel == "python"
    before = plant.state
    plant.advance(1e-3, (0.2e-3,))              # the window closes inside this advance: switch after it
    twin.advance(1e-3, (0.2e-3,))
    assert plant.kernel == "numba"
    assert plant.state == twin.state and plant.state != before   # the very same state, carried exactly
    plant.advance(1e-3, (0.2e-3,))
    twin.advance(1e-3, (0.2e-3,))
    assert plant.state.x1 == pytest.approx(twin.state.x1, abs=1e-12)


def test_auto_kernel_near_the_end_of_a_run_does_not_buy(fresh_auto_account):
    m = fresh_auto_account
    plant = Plant(PlantParams(), paper_initial_state(), kernel="auto",
                  auto=m.RentOrBuy(run_length_s=0.3, cost_clock=_CostClock(350e-6)))
    for _ in range(300):
        plant.advance(1e-3, (0.2e-3,))
    assert plant.kernel == "python"             # 0.3 s x 350 us/ms is less than loading numba


def test_auto_kernel_buys_once_this_process_paid_its_price(fresh_auto_account):
    m = fresh_auto_account
    m._python_cost_paid_s = m.NUMBA_LOAD_S      # a sweep of short runs paid it already
    plant = Plant(PlantParams(), paper_initial_state(), kernel="auto", run_length_s=1.0)
    assert plant.kernel == "numba"


def test_auto_kernel_of_unknown_length_or_with_numba_loaded_is_numba(fresh_auto_account, monkeypatch):
    assert Plant(PlantParams(), paper_initial_state(), kernel="auto").kernel == "numba"
    monkeypatch.setattr(integrator, "numba_loaded", lambda: True)
    assert Plant(PlantParams(), paper_initial_state(), kernel="auto", run_length_s=1.0).kernel == "numba"
    assert Plant(PlantParams(), paper_initial_state(), kernel="python").kernel == "python"
    with pytest.raises(ValueError, match="kernel"):
        Plant(PlantParams(), paper_initial_state(), kernel="fortran")


def test_plain_python_kernel_keeps_the_fault_hooks():
    plant = Plant(PlantParams(), paper_initial_state(), kernel="python")
    plant.advance(0.05, (0.5e-3,))
    plant.set_valve_stuck(0, 0.2e-3)
    assert plant.valve_stuck(0) and plant.state.spool_m == (0.2e-3,)
    plant.advance(0.05, (-0.8e-3,))
    assert plant.state.spool_m == (0.2e-3,)
    plant.release_valve(0)
    plant.advance(0.05, (-0.8e-3,))
    assert plant.state.spool_m[0] < 0.0
    assert isinstance(plant.state.x1, float) and isinstance(plant.acceleration_mps2, float)
