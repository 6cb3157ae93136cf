"""The compiled controller period against the NumPy reference: the same commands to 1e-9.

Observations wander along and off a route with sharp and short legs, over a ground function with
holes (invalid terrain) so every branch is reached: several waypoints passed in one period, the
look-ahead walking on over later legs, the horizontal stop, missing terrain, completion.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from terrafollow.control import ControllerParams, Observation, Route, TerrainFollowingController
from terrafollow.control.terrain_following import ReferenceController

FIELDS = ("v_east_mps", "v_north_mps", "v_up_mps", "error_m", "reference_m", "lookahead_east_m",
          "lookahead_north_m", "waypoint_index", "horizontal_stop", "complete", "terrain_valid", "cross_track_m")


def terrain():
    """Ground function: rolling hills (m), unknown for 10 periods (a void crossed by the look-ahead)."""
    calls = [0]

    def ground(east, north):
        calls[0] += 1
        h = 300.0 + 40.0 * np.sin(east / 60.0) * np.cos(north / 45.0)
        valid = np.full(np.shape(east), not 100 <= calls[0] < 110)
        return np.where(valid, h, np.nan), valid
    return ground


ROUTE = Route(np.array([[0.0, 0.0], [300.0, 0.0], [303.0, 2.0], [305.0, 250.0], [0.0, 250.0]]))


def _run(cls, params: ControllerParams, n: int, route: Route = ROUTE):
    rng = np.random.default_rng(3)
    ctrl = cls(params, route, terrain(), n=n)
    pos = np.zeros((n, 2)) + rng.normal(0.0, 1.0, (n, 2))
    alt = np.full(n, 330.0)
    out = []
    for _ in range(1500):
        cmd = ctrl.step(Observation(pos[:, 0].copy(), pos[:, 1].copy(), alt.copy()))
        out.append(np.array([np.asarray(getattr(cmd, f), float) for f in FIELDS]))
        pos += 0.2 * np.column_stack([cmd.v_east_mps, cmd.v_north_mps]) + rng.normal(0.0, 0.3, (n, 2))
        alt += 0.2 * cmd.v_up_mps + rng.normal(0.0, 0.5, n)
    return np.array(out)


@pytest.mark.parametrize("n", [1, 5])
@pytest.mark.parametrize("overrides", [{}, {"steering": "leg"}, {"approach_accel_mps2": 0.0, "look_ahead_m": 40.0}])
def test_compiled_controller_matches_reference(n: int, overrides: dict) -> None:
    params = dataclasses.replace(ControllerParams(kp=np.linspace(0.5, 2.0, n), kd=0.8, look_ahead_m=12.0,
                                                  max_v_hor_mps=8.0), **overrides)
    compiled, reference = _run(TerrainFollowingController, params, n), _run(ReferenceController, params, n)
    i_stop, i_valid, i_done = FIELDS.index("horizontal_stop"), FIELDS.index("terrain_valid"), FIELDS.index("complete")
    assert reference[:, i_stop].any() and not reference[:, i_valid].all() and reference[-1, i_done].all()
    np.testing.assert_allclose(compiled, reference, rtol=0.0, atol=1e-9, equal_nan=True)

