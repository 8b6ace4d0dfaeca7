"""The controller's feature book (sensorimotor.logic.features), on its own: one source a
feature, freshness by robot states and by the wall clock, and what it refuses.  (The
servo's use of it: test_servo's freshness and provenance tests.)"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sensorimotor.logic.features import FeatureBook
from sensorimotor.messages import Features
from tests.unit.test_fusion import Clock

NAMES = ("kappa", "theta")


def sample(sensor, seq, y, names=NAMES, rate=None, latency=None, reason=None):
    y = None if y is None else np.asarray(y, float)
    sigma = np.full(len(names), 0.1)
    return Features(
        sensor, 0.05 * seq, seq, list(names), y, sigma, "", reason, None, None, rate, latency
    )


def book(**kw):
    clock = Clock()
    kw = {"stale_after": 1.0, "stale_periods": 3, "announced_only": False, **kw}
    return FeatureBook(NAMES, clock=clock, **kw), clock


def test_one_source_a_feature_the_other_reported_until_the_source_goes():
    b, clock = book(announced_only=True)
    b.take(sample("cam", 1, [1.0, 2.0]))  # not announced: not taken
    assert b.latest == {} and b.counts["unannounced"] == 1
    b.sensor_alive("cam")
    b.sensor_alive("tracker")
    b.on_state(1, 0.05)
    b.take(sample("cam", 1, [1.0, 2.0]))
    b.take(sample("tracker", 1, [9.0, 9.0]))  # the source is fresh: not mixed in
    np.testing.assert_array_equal(b.values(NAMES), [1.0, 2.0])
    assert b.conflicts() == {"kappa": ["cam", "tracker"], "theta": ["cam", "tracker"]}
    assert b.counts["conflicts"] == 2
    b.sensor_gone("cam")  # lost at once ...
    assert b.values(NAMES) is None and b.latest["kappa"].reason == "sensor gone"
    b.take(sample("tracker", 1, [9.0, 9.0]))  # ... and the other takes over
    np.testing.assert_array_equal(b.values(NAMES), [9.0, 9.0])
    assert b.conflicts() == {}
    clock.now = 5.0  # the tracker's samples stale now, but cam has no token: not taken
    b.take(sample("cam", 1, [1.0, 2.0]))
    assert b.latest["kappa"].sensor == "tracker"


def test_a_sample_ahead_of_the_newest_state_is_refused_and_unknown_names_are_not_kept():
    b, _ = book()
    b.on_state(5, 0.25)
    b.take(sample("cam", 6, [1.0, 2.0]))  # one state ahead: in flight, taken
    with pytest.raises(ValueError, match="state_seq: 7 is ahead of the newest robot state 5"):
        b.take(sample("cam", 7, [1.0, 2.0]))
    assert b.counts["ahead"] == 1 and b.latest["kappa"].state_seq == 6
    b.take(sample("cam", 5, [1.0, 2.0, 3.0], names=("kappa", "theta", "junk")))
    assert "junk" not in b.latest and b.counts["unknown_features"] == 1


def test_stale_after_its_periods_of_robot_states_or_its_wall_seconds():
    b, clock = book()
    b.on_state(10, 0.5)
    b.on_state(11, 0.55)  # the period: 0.05 s
    assert b.period == pytest.approx(0.05)
    b.take(sample("cam", 11, [1.0, 2.0]))
    lt = b.latest["kappa"]
    b.on_state(13, 0.65)
    assert not b.stale(lt, clock.now)  # 2 states old
    b.on_state(14, 0.7)
    assert b.stale(lt, clock.now)  # 3: stale
    fresh = dataclasses.replace(lt, state_seq=14)
    clock.now = 1.01
    assert b.stale(fresh, clock.now)  # by the wall clock
    # a 10 Hz sensor at 20 Hz: 3 of its own periods (6 states), plus a 0.12 s latency (3)
    assert b.stale_bound(dataclasses.replace(lt, rate=10.0, latency=0.12)) == 3 * 2 + 3
    assert book(stale_periods=0)[0].stale_bound(lt) == 0


def test_the_jacobian_ages_by_its_sim_time_and_the_wall_clock():
    b, _ = book()
    assert not b.jacobian_stale(wall=0.0, t=0.0, now=0.5)  # no period yet: the wall alone
    assert b.jacobian_stale(wall=0.0, t=0.0, now=1.5)
    b.on_state(1, 0.05)
    b.on_state(2, 0.10)
    assert not b.jacobian_stale(0.0, t=0.0, now=0.0)  # 2 periods behind: < 2.5
    b.on_state(3, 0.15)
    assert b.jacobian_stale(0.0, t=0.0, now=0.0)  # 3 periods behind
    assert not b.jacobian_stale(0.0, t=None, now=0.0)  # (no sim time said)


def test_a_seq_gone_back_is_a_restarted_sim_and_forgets_what_was_measured():
    b, _ = book()
    b.on_state(40, 2.0)
    b.on_state(41, 2.05)
    b.take(sample("cam", 41, [1.0, 2.0]))
    assert b.seen_since(NAMES, 41) and not b.seen_since(NAMES, 42)
    assert b.on_state(3, 0.15) is True  # went back
    assert b.latest == {} and b.period is None and b.state_seq == 3
    assert b.on_state(4, 0.2) is False


@pytest.mark.parametrize(
    "settings, error",
    [
        ({"stale_after": 0}, "stale_after: expected a number > 0"),
        ({"stale_after": "1"}, "stale_after: expected a number"),
        ({"stale_periods": -1}, "stale_periods"),
    ],
)
def test_a_bad_setting_is_refused_by_name(settings, error):
    with pytest.raises(ValueError, match=error):
        book(**settings)
