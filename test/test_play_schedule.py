"""The player's schedule (pure): one clock origin, scaled by the rate, a start offset skips."""
import pytest

from logspiral_ros.tools.bag import RawMessage, play_schedule


def _messages(times_ns):
    return [RawMessage('/x', 'std_msgs/msg/Float64', t, b'') for t in times_ns]


@pytest.mark.parametrize('rate', [0.5, 1.0, 4.0])
def test_times_are_the_bag_offsets_scaled_by_the_rate(rate):
    times = [10_000_000_000 + k * 1_234_567 for k in range(1000)]
    schedule = list(play_schedule(_messages(times), rate))
    assert [m.t_ns for _, m in schedule] == times                    # every message, in order
    for (at, m) in schedule:                                         # absolute: no drift
        assert at == pytest.approx((m.t_ns - times[0]) / 1e9 / rate, abs=1e-12)


def test_a_start_offset_skips_the_beginning_and_restarts_the_clock():
    times = [k * 10_000_000 for k in range(100)]                    # every 10 ms
    schedule = list(play_schedule(_messages(times), 2.0, start_offset_s=0.25))
    assert schedule[0][1].t_ns == 250_000_000 and schedule[0][0] == 0.0
    assert len(schedule) == 75 and schedule[-1][0] == pytest.approx(0.74 / 2.0)


def test_a_rate_that_is_not_positive_is_refused():
    with pytest.raises(ValueError, match='rate'):
        list(play_schedule(_messages([0, 1]), 0.0))
