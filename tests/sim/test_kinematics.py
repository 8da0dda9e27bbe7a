"""The compiled forward kinematics agrees with Drake's plant of the same SDF."""

import numpy as np
import pytest

from balero import sim
from balero.sim.kinematics import cup_poses


def test_cup_poses_match_the_control_plant():
    plant = sim.MakeControlPlant()
    context = plant.CreateDefaultContext()
    cup = plant.GetFrameByName(sim.CUP_FRAME_NAME)
    rng = np.random.default_rng(0)
    lo, hi = sim.POSITION_LOWER_LIMITS, sim.POSITION_UPPER_LIMITS
    qs = rng.uniform(lo, hi, size=(25, 7))
    position, axis = cup_poses(qs)
    for q, p, a in zip(qs, position, axis):
        plant.SetPositions(context, q)
        X = cup.CalcPoseInWorld(context)
        np.testing.assert_allclose(p, X.translation(), atol=1e-12)
        np.testing.assert_allclose(a, X.rotation().matrix()[:, 2], atol=1e-12)


def test_default_posture_puts_the_cup_upright_where_documented():
    p, a = cup_poses(np.array(sim.DEFAULT_Q0))
    np.testing.assert_allclose(p, sim.SHOULDER_POSITION + sim.CUP_OFFSET_FROM_SHOULDER, atol=2e-3)
    assert a[2] > 0.99


def test_leading_shapes_broadcast_and_bad_shape_is_refused():
    q = np.zeros((2, 3, 7))
    p, a = cup_poses(q)
    assert p.shape == (2, 3, 3) and a.shape == (2, 3, 3)
    with pytest.raises(ValueError, match="7 entries"):
        cup_poses(np.zeros((4, 6)))
