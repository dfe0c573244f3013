"""Outside the safe set with no path that passes, the shield's least-harm escape never buys separation that
is no collision with a real violation: the deepest real violation (a centre distance under two body radii,
or the body through the wall, in-step) comes first (shields/core/SAFE_SET.md)."""

import numpy as np
import pytest

from corridor_safe.core.geometry import Cylinder, Route
from corridor_safe.core.scenario import DEFAULT_SCENARIO
from corridor_safe.shields import CBFShield, mobile_flags
from tests.safety.helpers import inside

# Recorded by `corridor-safe verify` on a model with negated weights (released_37, UAV 13, step 348): a UAV
# released at rest on the outer ring, its body against the wall at the start plane, with cooperative
# neighbours 0.45-0.48 m away (nearer than the shield's D = 0.45 m plus rounding, farther than a collision).
# The escape used to be a = (0.3, 0, 0): 0.115 m of body through the wall to gain a few millimetres on D.
ROUTE = Route(
    [
        Cylinder(
            [45.80765864663264, 42.607936205082424, -51.758343070015734],
            [0.10051133158607155, -0.9334640696084022, -0.34429972839506395],
            14.890046498862468,
            2.0,
        )
    ]
)
POS = np.array([46.413045300301015, 49.27710534885545, -48.04227363183529])
NOMINAL = np.array([0.08466382102092244, 0.005995677055370546, 0.04962132116062445])
NEIGHBOURS = np.array(
    [
        [46.00754348035231, 49.08923462926482, -47.96723126374948],
        [46.112122053504685, 49.32957934007941, -48.393003927687616],
        [46.45142578592802, 48.99024043005535, -48.4072266543407],
        [46.53850664551584, 49.449893463842066, -48.47393433296173],
    ]
)
NEIGHBOUR_VEL = np.array(
    [[-0.01995087796402771, 0.04335790504358454, -0.05486262343190612]] + [[0.0] * 3] * 3
)
COMMITTED = np.array([[np.nan] * 3, [0.0] * 3, [np.nan] * 3, [np.nan] * 3])  # neighbour 1 decided: stay


@pytest.mark.parametrize("neighbours", [1, 2, 4])
def test_the_escape_of_a_uav_released_against_the_wall_keeps_its_body_inside(neighbours):
    body = DEFAULT_SCENARIO.body_radius
    assert inside(ROUTE, POS, body - 1e-6).all() and not inside(ROUTE, POS, body + 1e-6).any()  # at the wall
    pos, vel = NEIGHBOURS[:neighbours], NEIGHBOUR_VEL[:neighbours]
    coop = np.ones(neighbours, bool)
    result = CBFShield().filter(
        POS, np.zeros(3), NOMINAL, ROUTE, 0, pos, vel, coop, mobile_flags(vel, coop), COMMITTED[:neighbours]
    )
    assert not result.state_safe  # outside the safe set: the escape, no guarantee
    for t in np.linspace(0.0, 1.0, 41):  # the step the dynamics fly, from rest
        x = POS + 0.5 * result.flown * t**2
        assert inside(ROUTE, x, body - 1e-9).all(), (result.status, result.flown, t)
        gaps = np.linalg.norm(pos + vel * t - x, axis=1)
        assert gaps.min() > DEFAULT_SCENARIO.collision_distance, (result.status, result.flown, t)
