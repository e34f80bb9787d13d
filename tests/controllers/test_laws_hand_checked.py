"""Each law's output at hand-picked states, against the paper's printed formulas (with the errata),
computed here from scratch (own f~, own constants)."""

import dataclasses
import math

import pytest

from controllers.feedback_linearisation import (
    FeedbackLinearisation5Port,
    FeedbackLinearisationTwoValve,
    LinearisingParams,
    Simplified5Port,
    SimplifiedTwoValve,
    TwoValveParams,
)
from controllers.pid import PidParams, PvaController
from controllers.pressure_free import PressureFree5Port, PressureFreeParams
from controllers.types import CylinderParams, Reference, State, ValveLayout

K = (3375.0, 675.0, 43.5)
BIG = CylinderParams(max_spool_m=1.0)  # no saturation unless a test wants it
BIG2 = dataclasses.replace(BIG, layout=ValveLayout.TWO_THREE_PORT)
PS, PE, TS, KAPPA = 6e5, 1e5, 293.0, 1.4
R, CD, W, M, KF, A = 287.0, 0.8, 8e-3, 10.0, 15.0, math.pi * 0.016**2
HALF, DELTA = 0.5, 0.1
C0 = math.sqrt(KAPPA / R * (2 / (KAPPA + 1)) ** ((KAPPA + 1) / (KAPPA - 1)))
CR = (2 / (KAPPA + 1)) ** (KAPPA / (KAPPA - 1))
CK = math.sqrt(2 / (KAPPA - 1) * ((KAPPA + 1) / 2) ** ((KAPPA + 1) / (KAPPA - 1)))


def f_tilde(pr):
    return 1.0 if pr <= CR else CK * math.sqrt(pr ** (2 / KAPPA) - pr ** ((KAPPA + 1) / KAPPA))


def f_hat_a(x3, a_drives):  # (3a)
    return PS * f_tilde(x3 / PS) / math.sqrt(TS) if a_drives else x3 * f_tilde(PE / x3) / math.sqrt(TS)


def f_hat_b(x4, a_drives):  # (3b)
    return x4 * f_tilde(PE / x4) / math.sqrt(TS) if a_drives else PS * f_tilde(x4 / PS) / math.sqrt(TS)


def z_of(x):
    return x[0], x[1], (-KF * x[1] + A * x[2] - A * x[3]) / M, x[3]


def v_of(z, r, k=K):  # V = omega + K (theta - z)
    return r.omega + k[0] * (r.theta1 - z[0]) + k[1] * (r.theta2 - z[1]) + k[2] * (r.theta3 - z[2])


def eq16(x, r, a_drives):
    z1, z2, z3, z4 = z_of(x)
    d = (HALF + DELTA) ** 2 - z1**2
    psi = KAPPA * R * TS * CD * C0 * W * ((HALF - z1 + DELTA) * f_hat_a(x[2], a_drives)
                                          + (HALF + z1 + DELTA) * f_hat_b(z4, a_drives)) / (M * d)
    drift = KAPPA * (z2 * z3 + KF * z2**2 / M) / (HALF + z1 + DELTA) + A * KAPPA * (2 * HALF + 2 * DELTA) * z2 * z4 / (M * d)
    return (drift + v_of((z1, z2, z3), r)) / psi


C_TILDE = 1.0 / (0.75 * PS * R * math.sqrt(TS) * CD * C0 * W * (2 * HALF + 2 * DELTA))
C_TILDE_1 = 1.0 / (0.75 * PS * KAPPA * R * math.sqrt(TS) * CD * C0 * W)

# states: positive and negative pushes, subsonic and choked flows
STATE_P = State(0.09, 0.29, 4.5e5, 4.31e5)
REF_P = Reference(0.10, 0.30, 0.8, 2.0)
STATE_N = State(-0.17, 0.06, 1.6e5, 1.663e5)
REF_N = Reference(-0.18, 0.05, -0.5, -1.0)


def test_eq16_matches_the_printed_formula_both_directions():
    law = FeedbackLinearisation5Port(BIG, LinearisingParams(K))
    u = law.update(0.0, STATE_P, REF_P).spool_m[0]
    assert u > 0 and u == pytest.approx(eq16((0.09, 0.29, 4.5e5, 4.31e5), REF_P, True), rel=1e-9)
    u = law.update(0.0, STATE_N, REF_N).spool_m[0]
    assert u < 0 and u == pytest.approx(eq16((-0.17, 0.06, 1.6e5, 1.663e5), REF_N, False), rel=1e-9)


def test_eq19_matches_the_printed_formula():
    law = Simplified5Port(BIG, LinearisingParams(K))
    for state, ref in ((STATE_P, REF_P), (STATE_N, REF_N)):
        x1, x2, x3, x4 = state.x1, state.x2, state.x3, state.x4
        e = (x1 - ref.theta1, x2 - ref.theta2, z_of((x1, x2, x3, x4))[2] - ref.theta3)
        ke = sum(k * ei for k, ei in zip(K, e, strict=True))
        expected = (C_TILDE * x2 * (A * x3 * (HALF + DELTA - x1) + A * x4 * (HALF + DELTA + x1))
                    + C_TILDE * M * ((HALF + DELTA) ** 2 - x1**2) * (-ke + ref.omega) / KAPPA)
        assert law.update(0.0, state, ref).spool_m[0] == pytest.approx(expected, rel=1e-9)


def test_eq24_matches_erratum_6():
    mu, eta = 0.75, 0.70
    law = PressureFree5Port(BIG, PressureFreeParams(K, mu, eta))
    k1 = C_TILDE * A * (mu + eta) * PS * (HALF + DELTA)
    k2 = C_TILDE * M * (HALF + DELTA) ** 2 / KAPPA
    k3 = C_TILDE * M / KAPPA
    for state, ref in ((STATE_P, REF_P), (STATE_N, REF_N)):
        v = ref.omega - K[0] * (state.x1 - ref.theta1) - K[1] * (state.x2 - ref.theta2)  # K3 = 0
        expected = k1 * state.x2 + k2 * v - k3 * state.x1**2 * v
        # pressures must not matter
        other = State(state.x1, state.x2, 1.0, 9.9e9)
        assert law.update(0.0, state, ref).spool_m[0] == pytest.approx(expected, rel=1e-9)
        assert law.update(0.0, other, ref).spool_m[0] == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("pb_set", [0.0, 3.5e5])
def test_eq20_21_match_the_corrected_formulas(pb_set):
    q = 10.0
    law = SimplifiedTwoValve(BIG2, TwoValveParams(K, q=q, pb_set_pa=pb_set))
    for state, ref in ((STATE_P, REF_P), (STATE_N, REF_N)):
        x1, x2, x3, x4 = state.x1, state.x2, state.x3, state.x4
        la, lb = HALF + DELTA + x1, HALF + DELTA - x1
        e = (x1 - ref.theta1, x2 - ref.theta2, z_of((x1, x2, x3, x4))[2] - ref.theta3)
        ke = sum(k * ei for k, ei in zip(K, e, strict=True))
        v2 = q * pb_set
        u1 = C_TILDE_1 * (KAPPA * A * x2 * x3 - M * la * q * (A / M) * x4 - M * la * (ke - ref.omega) + A * la * v2)
        u2 = C_TILDE_1 * A * (-KAPPA * x2 * x4 - q * lb * x4 + lb * v2)
        command = law.update(0.0, state, ref)
        assert command.spool_m == (pytest.approx(u1, rel=1e-9), pytest.approx(u2, rel=1e-9))


def test_eq17_18_match_the_rederived_z_form():
    q, pb_set = 10.0, 3.0e5
    law = FeedbackLinearisationTwoValve(BIG2, TwoValveParams(K, q=q, pb_set_pa=pb_set))
    x = (0.12, 0.35, 4.5e5, 1.6e5)
    z1, z2, z3, z4 = z_of(x)
    la, lb = HALF + z1 + DELTA, HALF - z1 + DELTA
    c = KAPPA * R * TS * CD * C0 * W
    v2 = q * pb_set
    n2 = -KAPPA * z2 * z4 / lb - q * z4 + v2
    u2 = lb * A / (c * f_hat_b(z4, n2 < 0)) * n2  # n2 > 0 means valve B fills (supply branch)
    v1 = v_of((z1, z2, z3), REF_P) + A / M * v2
    n1 = KAPPA * (z2 * z3 + A * z2 * z4 / M + KF * z2**2 / M) / la - A / M * q * z4 + v1
    u1 = M * la / (c * f_hat_a(x[2], n1 > 0)) * n1
    command = law.update(0.0, State(*x), REF_P)
    assert command.spool_m == (pytest.approx(u1, rel=1e-9), pytest.approx(u2, rel=1e-9))


def test_every_law_saturates_and_reports_the_request():
    small = CylinderParams(max_spool_m=1e-5)
    small2 = dataclasses.replace(small, layout=ValveLayout.TWO_THREE_PORT)
    far = Reference(0.4, 0.0, 0.0, 0.0)
    state = State(-0.3, 0.0, 3e5, 3e5)
    for law in (FeedbackLinearisation5Port(small), Simplified5Port(small), PressureFree5Port(small),
                PvaController(small, PidParams(bandwidth_rad_s=30.0)), FeedbackLinearisationTwoValve(small2), SimplifiedTwoValve(small2)):
        command = law.update(0.0, state, far)
        assert all(abs(u) <= 1e-5 for u in command.spool_m)
        assert command.spool_m[0] == 1e-5  # the push towards +x1
        assert command.requested_spool_m[0] > 1e-5


def test_nan_state_closes_the_valve_instead_of_opening_it():
    law = FeedbackLinearisation5Port(CylinderParams())
    command = law.update(0.0, State(0.0, 0.0, math.nan, 3e5), Reference(0.1, 0.0, 0.0, 0.0))
    assert command.spool_m == (0.0,)


def test_pva_terms_and_anti_windup():
    c = CylinderParams()
    p = PidParams(kp=0.01, ki=0.1, kd=1e-3, kdd=0.0, kv=4e-4, ka=2e-5, kw=0.0, integral_limit_m=2e-4)
    law = PvaController(c, p)
    ref = Reference(0.1, 0.2, 0.5, 0.0)
    state = State(0.099, 0.19, 3e5, 3e5)
    u0 = law.update(0.0, state, ref).spool_m[0]
    expected = 0.01 * 1e-3 + 1e-3 * 0.01 + 4e-4 * 0.2 + 2e-5 * 0.5
    assert u0 == pytest.approx(expected)
    u1 = law.update(0.01, state, ref).spool_m[0]
    assert u1 - u0 == pytest.approx(0.1 * 1e-3 * 0.01)  # one integration step
    # a big error saturates: the integral stops growing, and is clamped anyway
    far = State(-0.4, 0.19, 3e5, 3e5)
    for n in range(2, 200):
        assert law.update(0.01 * n, far, ref).spool_m[0] == c.max_spool_m
    assert law._integral <= 2e-4
    two = PvaController(dataclasses.replace(c, layout=ValveLayout.TWO_THREE_PORT), p)
    command = two.update(0.0, state, ref)
    assert command.spool_m == (pytest.approx(expected), pytest.approx(-expected))
