"""Drive parameters: coefficients of model (3) from the physical parameters, and input validation."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from pmsm.model.params import DriveConfig, MotorParams, NoiseModel, VoltageLimit, coeffs, default_drive, psd_factor


def sig5(x: float) -> str:
    return f"{x:.5g}"


# --- coefficients ---------------------------------------------------------------------------------


def test_coefficients_match_notes_to_five_significant_digits(co):
    # docs/model.md, 'The coefficients a to e': a = 0.989899, b = 0.0071753, c = 0.036075, d = 1, e = 0.0149175
    assert sig5(co.a) == sig5(0.989899)
    assert sig5(co.b) == sig5(0.0071753)
    assert sig5(co.c) == sig5(0.036075)
    assert sig5(co.d) == sig5(1.0)
    assert sig5(co.e) == sig5(0.0149175)
    assert co.a == pytest.approx(0.989899, rel=1e-6)
    assert co.b == pytest.approx(0.0071753, rel=1e-5)
    assert co.c == pytest.approx(0.036075, rel=1e-5)
    assert co.e == pytest.approx(0.0149175, rel=1e-6)


def test_document_value_of_a_is_a_truncation_not_a_rounding(co):
    # the seed prints a = 0.9898; the value rounds to 0.9899 (docs/model.md: compute, never hard-code)
    assert round(co.a, 4) == 0.9899


def test_coefficients_follow_the_formulas_for_other_parameters():
    m = MotorParams(Rs=0.5, Ls=0.01, Psi_pm=0.3, kp=1.5, p=3.0, J=0.1, B=0.02, dt=1e-4)
    co = coeffs(DriveConfig(motor=m, T_L=0.7))
    assert co.a == pytest.approx(1 - 0.5 * 1e-4 / 0.01, rel=1e-14)
    assert co.b == pytest.approx(0.3 * 1e-4 / 0.01, rel=1e-14)
    assert co.c == pytest.approx(1e-4 / 0.01, rel=1e-14)
    assert co.d == pytest.approx(1 - 0.02 * 1e-4 / 0.1, rel=1e-14)
    assert co.e == pytest.approx(1e-4 * 1.5 * 9 * 0.3 / 0.1, rel=1e-14)
    assert co.load == pytest.approx(3.0 * 1e-4 / 0.1, rel=1e-14)
    assert co.Ld == co.Lq == co.Ls == 0.01
    assert co.dt == 1e-4


def test_coefficients_scale_with_dt():
    base = coeffs(DriveConfig())
    half = coeffs(DriveConfig(motor=MotorParams(dt=62.5e-6)))
    for name in ("b", "c", "e", "load"):
        assert getattr(half, name) == pytest.approx(getattr(base, name) / 2, rel=1e-14)
    assert 1 - half.a == pytest.approx((1 - base.a) / 2, rel=1e-12)


def test_salient_inductances_default_to_ls_and_can_be_set():
    m = MotorParams()
    assert m.L_d == m.L_q == m.Ls
    co = coeffs(DriveConfig(motor=MotorParams(Ld=0.003, Lq=0.004)))
    assert (co.Ld, co.Lq, co.Ls) == (0.003, 0.004, 0.003465)


def test_voltage_limits():
    assert coeffs(DriveConfig()).u_max == 100.0
    assert coeffs(DriveConfig()).limit_box == 0.0
    box = coeffs(DriveConfig(limit=VoltageLimit(kind="box")))
    assert (box.u_max, box.limit_box) == (50.0, 1.0)
    assert VoltageLimit(kind="circle", u_max=42.0).value == 42.0
    with pytest.raises(ValidationError, match="kind"):
        VoltageLimit(kind="square")
    with pytest.raises(ValidationError, match="u_max"):
        VoltageLimit(u_max=0.0)


def test_default_drive_is_the_test_system_with_the_document_noise():
    d = default_drive()
    np.testing.assert_array_equal(d.noise.Q_array, np.diag([0.0013, 0.0013, 5e-6, 1e-10]))
    np.testing.assert_array_equal(d.noise.R_array, np.diag([0.0006, 0.0006]))
    assert d.T_L == 0.0
    assert d.motor.B == 0.0


# --- validation -----------------------------------------------------------------------------------


@pytest.mark.parametrize("field", ["Rs", "Ls", "J", "dt", "Psi_pm", "kp", "p", "Ld", "Lq"])
@pytest.mark.parametrize("value", [0.0, -1.0])
def test_non_positive_physical_parameters_are_rejected(field, value):
    with pytest.raises(ValidationError) as info:
        MotorParams(**{field: value})
    msg = str(info.value)
    assert field in msg
    assert "is outside" in msg  # the physical range of pmsm.model.bounds, which starts above 0


def test_negative_friction_rejected_zero_allowed():
    assert MotorParams(B=0.0).B == 0.0
    with pytest.raises(ValidationError, match="B"):
        MotorParams(B=-1e-3)


def test_nan_parameter_rejected():
    with pytest.raises(ValidationError, match="Rs"):
        MotorParams(Rs=math.nan)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"motor": {"Psi_pm": math.inf}},
        {"motor": {"Ls": math.inf}},
        {"motor": {"J": math.inf}},
        {"motor": {"B": math.inf}},
        {"T_L": math.nan},
        {"T_L": math.inf},
    ],
    ids=["Psi_pm=inf", "Ls=inf", "J=inf", "B=inf", "T_L=nan", "T_L=inf"],
)
def test_non_finite_parameters_are_rejected(kwargs):
    with pytest.raises(ValueError, match="finite"):
        DriveConfig(**kwargs)


def test_unknown_fields_are_rejected_and_models_are_frozen():
    with pytest.raises(ValidationError, match="extra"):
        MotorParams(Rs=0.28, Lx=1.0)
    m = MotorParams()
    with pytest.raises(ValidationError):
        m.Rs = 1.0


def test_unstable_euler_discretisation_is_rejected():
    # |a| < 1 needs Rs dt / Ls < 2: dt = 2 Ls / Rs is the edge
    dt_edge = 2 * 0.003465 / 0.28
    with pytest.raises(ValidationError, match=r"Rs\*dt/Ls .* unstable"):
        DriveConfig(motor=MotorParams(dt=dt_edge * 1.001))
    DriveConfig(motor=MotorParams(dt=dt_edge * 0.99))
    with pytest.raises(ValidationError, match=r"Rs\*dt/Ld"):
        DriveConfig(motor=MotorParams(Ld=1e-5))


def test_validation_error_is_a_value_error():
    with pytest.raises(ValueError):
        MotorParams(J=-1.0)


def test_diagonal_lists_are_accepted():
    n = NoiseModel(Q=[1.0, 2.0, 3.0, 0.0], R=[0.5, 0.25])
    np.testing.assert_array_equal(n.Q_array, np.diag([1.0, 2.0, 3.0, 0.0]))
    np.testing.assert_array_equal(n.R_array, np.diag([0.5, 0.25]))
    full = NoiseModel(Q=np.diag([1.0, 2.0, 3.0, 0.0]), R=[[0.5, 0.1], [0.1, 0.25]])
    np.testing.assert_array_equal(full.Q_array, n.Q_array)
    assert full.R_array[0, 1] == 0.1


@pytest.mark.parametrize(
    ("kwargs", "pattern"),
    [
        ({"Q": [0.1, 0.1, -1e-6, 0.1]}, "Q must be positive semi-definite"),
        ({"Q": [[1, 2, 0, 0], [2, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}, "Q must be positive semi-definite"),
        ({"R": [0.0006, 0.0]}, "R must be positive definite"),
        ({"R": [0.0006, -0.0006]}, "R must be positive definite"),
        ({"R": [[1.0, 1.0], [1.0, 1.0]]}, "R must be positive definite"),
        ({"Q": [0.1, 0.1, 0.1]}, r"Q must be a 4x4 matrix or its 4 diagonal entries, got shape \(3,\)"),
        ({"Q": np.eye(3)}, r"Q must be a 4x4 matrix .* got shape \(3, 3\)"),
        ({"Q": np.ones((4, 4, 1))}, r"Q must be a 4x4 matrix .* got shape \(4, 4, 1\)"),
        ({"R": np.eye(3)}, r"R must be a 2x2 matrix .* got shape \(3, 3\)"),
        ({"R": [[1.0, 0.5], [0.0, 1.0]]}, "R must be symmetric"),
        ({"Q": np.triu(np.ones((4, 4)))}, "Q must be symmetric"),
        ({"Q": [0.1, math.nan, 0.1, 0.1]}, "Q has non-finite entries"),
        ({"R": [math.inf, 1.0]}, "R has non-finite entries"),
    ],
)
def test_bad_covariances_are_rejected_with_a_message(kwargs, pattern):
    with pytest.raises(ValidationError, match=pattern):
        NoiseModel(**kwargs)


def test_singular_psd_q_is_accepted_and_factored():
    v = np.array([1.0, -2.0, 0.5, 0.0])
    Q = np.outer(v, v)  # rank one
    n = NoiseModel(Q=Q)
    F = psd_factor(n.Q_array)
    np.testing.assert_allclose(F @ F.T, Q, atol=1e-14)
    assert np.isfinite(F).all()


def test_psd_factor_of_a_full_covariance():
    rng = np.random.default_rng(0)
    M = rng.standard_normal((4, 4))
    S = M @ M.T
    F = psd_factor(S)
    np.testing.assert_allclose(F @ F.T, S, rtol=1e-12, atol=1e-13)


def test_a_field_given_twice_in_a_configuration_is_refused():
    """JSON readers keep the last of two equal keys silently; a drive file that says Rs twice is refused."""
    from pmsm.model.params import config_from_json

    with pytest.raises(ValueError, match=r"^cfg: field 'Rs' is given twice in one object; give each field once$"):
        config_from_json('{"motor": {"Rs": 0.28, "Ls": 0.003465, "Rs": 5}}', "cfg")
    assert config_from_json('{"motor": {"Rs": 0.5}, "T_L": 0.01}', "cfg").motor.Rs == 0.5
