"""The written-out Rodrigues rotation against scipy's (random unit axes and angles)."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from robot_description.kinematics import rotation_about

_unit = st.tuples(*[st.floats(-1.0, 1.0)] * 3).filter(lambda v: np.linalg.norm(v) > 1e-3)


@given(axis=_unit, angle=st.floats(-10.0, 10.0))
def test_rotation_about_matches_scipy(axis: tuple[float, float, float], angle: float) -> None:
    u = np.asarray(axis) / np.linalg.norm(axis)
    expected = Rotation.from_rotvec(u * angle).as_matrix()
    np.testing.assert_allclose(rotation_about(tuple(u), angle), expected, atol=1e-12)
