"""The world's surveillance range (Scenario.surveillance_range_m): an aircraft observes the others
within it, none beyond, and the sensor errors of those it does observe are the same draws."""
import pytest

from world.engine import World
from world.scenario import ScenarioError, scenario_from_dict


def _three(**extra):
    # AC1 at the origin; AC2 10 km east, AC3 30 km east, all flying north
    return scenario_from_dict({"name": "three", "duration_s": 10, "sensor_errors": True, "seed": 3, **extra,
                               "aircraft": [{"id": i, "x_m": x, "y_m": 0.0, "track_deg": 0, "speed_kt": 120,
                                             "route": [{"x_m": x, "y_m": 50_000.0, "track_deg": 0}]}
                                            for i, x in ((1, 0.0), (2, 10_000.0), (3, 30_000.0))]})


def test_an_aircraft_beyond_the_range_is_not_observed_and_the_others_draws_are_the_same():
    full, ranged = World(_three(), "r"), World(_three(surveillance_range_m=20_000.0), "r")
    for _ in range(3):  # each pair's AR(1) error moves at each observation
        seen = {w: {i: w.observations(i) for i in (1, 2, 3)} for w in (full, ranged)}
        assert [o.target for o in seen[full][1]] == [2, 3]
        assert [o.target for o in seen[ranged][1]] == [2]  # AC3 is 30 km away
        assert [o.target for o in seen[ranged][3]] == [2]
        assert [o.target for o in seen[ranged][2]] == [1, 3]
        a, b = seen[full][1][0], seen[ranged][1][0]
        assert (b.x, b.y, b.vx, b.vy) == (a.x, a.y, a.vx, a.vy) and b.x != 10_000.0  # noisy, and the same draw


def test_the_range_is_a_positive_distance():
    with pytest.raises(ScenarioError, match="surveillance_range_m"):
        _three(surveillance_range_m=0.0)
