"""Fiducial registration (Kabsch via scipy): recovery under noise, FRE, refused sets.

Tolerance under noise, derived rather than tuned. Let the true motion map a_i to
b_i - n_i, with every noise component |n| <= eps, so ||n|| <= eps sqrt(3N) over the whole set.
The fit minimises the residual, so ||e - n|| <= ||n|| for its errors e_i = fit(a_i) -
true(a_i) at the fiducials, hence ||e|| <= 2 ||n|| (triangle inequality): every fiducial is
recovered to within 2 eps sqrt(3N). For the rotation, to first order e_i - mean(e) =
dtheta x (a_i - mean(a)), so |dtheta|^2 lambda_min(J) <= ||e||^2 with J the inertia tensor
sum(|c|^2 I - c c^T) of the centred fiducials: |dtheta| <= 2 ||n|| / sqrt(lambda_min(J)) (10%
slack for the linearisation). And the RMS FRE the fit reports is at most the noise's RMS.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from robot_description.errors import RegistrationError
from robot_description.registration import (
    Registration,
    RegistrationLimits,
    line_spread_m,
    register_fiducials,
)

MM = 1e-3
finite = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def transforms(draw: st.DrawFn) -> np.ndarray:
    q = np.array([draw(finite) for _ in range(4)])
    assume(np.linalg.norm(q) > 0.1)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q / np.linalg.norm(q)).as_matrix()
    T[:3, 3] = [draw(st.floats(-2.0, 2.0)) for _ in range(3)]
    return T


@st.composite
def fiducial_sets(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """(image points (N, 3) [m] in a 150 mm cube, true transform, noise (N, 3) [m], eps)."""
    n = draw(st.integers(3, 8))
    pts = draw(arrays(float, (n, 3), elements=st.floats(-0.075, 0.075)))
    # Well spread: the rotation is well determined (the refusal limit is 1 mm).
    assume(line_spread_m(pts) >= 0.01)
    eps = draw(st.sampled_from([0.0, 0.01 * MM, 0.1 * MM, 0.3 * MM]))
    noise = draw(arrays(float, (n, 3), elements=st.floats(-1.0, 1.0))) * eps
    return pts, draw(transforms()), noise, eps


def _apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


@settings(max_examples=300, deadline=None)
@given(case=fiducial_sets())
def test_noisy_fiducials_recover_the_transform(
        case: tuple[np.ndarray, np.ndarray, np.ndarray, float]) -> None:
    a, T0, noise, eps = case
    b = _apply(T0, a) + noise
    reg = register_fiducials(a, b)
    n = len(a)
    noise_norm = float(np.linalg.norm(noise))
    bound = 2.0 * noise_norm + 1e-12
    e = _apply(reg.transform, a) - _apply(T0, a)
    assert float(np.linalg.norm(e)) <= bound
    assert float(np.max(np.linalg.norm(e, axis=1))) <= 2.0 * eps * math.sqrt(3 * n) + 1e-12
    c = a - a.mean(axis=0)
    J = np.sum(c * c) * np.eye(3) - c.T @ c
    dtheta = Rotation.from_matrix(reg.transform[:3, :3] @ T0[:3, :3].T).magnitude()
    assert dtheta <= 1.1 * bound / math.sqrt(np.linalg.eigvalsh(J)[0]) + 1e-12
    # The reported FRE is the fit's own residual, and no larger than the noise.
    resid = np.linalg.norm(_apply(reg.transform, a) - b, axis=1)
    np.testing.assert_allclose(reg.errors_m, resid, atol=1e-15)
    assert reg.fre_rms_mm == pytest.approx(math.sqrt(np.mean(resid**2)) / MM, abs=1e-12)
    assert reg.fre_rms_mm <= math.sqrt(np.mean(np.sum(noise**2, axis=1))) / MM + 1e-9
    assert reg.fre_max_mm == pytest.approx(resid.max() / MM, abs=1e-12)
    assert reg.worst == f"F{int(np.argmax(resid)) + 1}"
    np.testing.assert_allclose(np.linalg.det(reg.transform[:3, :3]), 1.0, atol=1e-12)


# A mandible-sized arch of five fiducials [m] (chin, both angles, both condyle regions).
ARCH = np.array([[0.0, 0.0, 0.0], [0.045, 0.035, 0.01], [-0.045, 0.035, 0.01],
                 [0.05, 0.08, 0.045], [-0.05, 0.08, 0.045]])
T_ARCH = np.eye(4)
T_ARCH[:3, :3] = Rotation.from_euler("zyx", [100.0, -5.0, 8.0], degrees=True).as_matrix()
T_ARCH[:3, 3] = [0.55, 0.02, 1.0]
NAMES = ("chin", "angle_L", "angle_R", "ramus_L", "ramus_R")


def test_fre_is_reported_in_mm_with_the_worst_fiducial() -> None:
    noise = np.zeros_like(ARCH)
    noise[3] = [0.0, 0.0, 0.4 * MM]
    reg = register_fiducials(ARCH, _apply(T_ARCH, ARCH) + noise, NAMES)
    assert isinstance(reg, Registration) and reg.names == NAMES
    assert 0.0 < reg.fre_rms_mm < reg.fre_max_mm < 0.4
    assert reg.worst == "ramus_L"
    assert reg.summary().startswith(f"FRE {reg.fre_rms_mm:.2f} mm RMS, max ")
    assert reg.summary().endswith("at ramus_L (5 fiducials)")
    assert not reg.transform.flags.writeable
    pose = np.eye(4)
    pose[:3, 3] = ARCH[0]
    np.testing.assert_allclose(reg.pose_to_robot(pose)[:3, 3], reg.to_robot(ARCH[0]))


@pytest.mark.parametrize("moved", range(5))
@pytest.mark.parametrize("direction", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (0.6, -0.8, 0)])
def test_one_fiducial_moved_by_10_mm_is_refused_and_named(
        moved: int, direction: tuple[float, float, float]) -> None:
    b = _apply(T_ARCH, ARCH)
    b[moved] += 10.0 * MM * np.asarray(direction)
    with pytest.raises(RegistrationError, match="registration refused") as info:
        register_fiducials(ARCH, b, NAMES)
    msg = str(info.value)
    assert f"check fiducial {NAMES[moved]}" in msg
    reg = info.value.registration
    assert isinstance(reg, Registration) and reg.worst == NAMES[moved]
    assert reg.fre_max_mm > 3.0


def test_one_bad_fiducial_among_many_is_caught_by_the_single_fiducial_limit() -> None:
    rng = np.random.default_rng(3)
    a = rng.uniform(-0.07, 0.07, size=(30, 3))
    b = _apply(T_ARCH, a)
    b[7] += [0.0, 0.01, 0.0]  # 10 mm: the RMS stays under 2 mm with 30 fiducials
    with pytest.raises(RegistrationError, match="F8 above the single-fiducial limit 3 mm"):
        register_fiducials(a, b)
    reg = register_fiducials(a, b, limits=RegistrationLimits(max_fiducial_mm=20.0))
    assert reg.fre_rms_mm < 2.0 and reg.worst == "F8"


def test_threshold_is_configurable() -> None:
    b = _apply(T_ARCH, ARCH)
    b[1] += [0.0, 0.0, 1.5 * MM]
    reg = register_fiducials(ARCH, b, NAMES)  # default 2 mm RMS, 3 mm per fiducial: accepted
    with pytest.raises(RegistrationError, match=r"RMS above the limit 0.5 mm.*angle_L"):
        register_fiducials(ARCH, b, NAMES, RegistrationLimits(max_rms_mm=0.5))
    assert reg.fre_rms_mm > 0.5
    with pytest.raises(RegistrationError, match="max_rms_mm must be > 0"):
        RegistrationLimits(max_rms_mm=0.0)


def test_collinear_and_too_few_fiducials_are_refused() -> None:
    line = np.array([[0.0, 0.0, 0.0], [0.03, 0.0, 0.0], [0.06, 0.0, 0.0], [0.09, 0.0, 0.0]])
    line[2, 1] = 0.0002  # 0.2 mm off the line: still collinear for the rotation
    with pytest.raises(RegistrationError, match="collinear in image coordinates") as info:
        register_fiducials(line, _apply(T_ARCH, line))
    assert info.value.registration is None
    assert "undetermined" in str(info.value)
    bent = _apply(T_ARCH, ARCH)
    bent[:, :] = bent[0] + np.outer(np.arange(5), [0.01, 0.0, 0.0])
    with pytest.raises(RegistrationError, match="collinear in robot coordinates"):
        register_fiducials(ARCH, bent)
    with pytest.raises(RegistrationError, match=r"at least 3 fiducials.*got 2"):
        register_fiducials(ARCH[:2], _apply(T_ARCH, ARCH[:2]))
    with pytest.raises(RegistrationError, match="got 0"):
        register_fiducials(np.zeros((0, 3)), np.zeros((0, 3)))


def test_malformed_fiducials_are_refused() -> None:
    b = _apply(T_ARCH, ARCH)
    with pytest.raises(RegistrationError, match="5 image fiducials but 4 robot"):
        register_fiducials(ARCH, b[:4])
    with pytest.raises(RegistrationError, match=r"shape \(N, 3\)"):
        register_fiducials(ARCH[:, :2], b)
    bad = b.copy()
    bad[0, 0] = math.nan
    with pytest.raises(RegistrationError, match="NaN or inf"):
        register_fiducials(ARCH, bad)
    with pytest.raises(RegistrationError, match="unique"):
        register_fiducials(ARCH, b, ["a", "a", "b", "c", "d"])
    with pytest.raises(RegistrationError, match="4 fiducial names for 5"):
        register_fiducials(ARCH, b, ["a", "b", "c", "d"])
