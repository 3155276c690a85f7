"""The live stream's timing decisions, without ROS: order, gaps, stale frames, stamped
calibration updates."""

import numpy as np
import pytest

from mirror_pose_ros.live.timing import CalibrationSchedule, SourceSchedule, StreamTiming

P = 1 / 30


def feed(timing, stamps, lag=0.01):
    """Verdicts for observations received ``lag`` s after their stamps, fitted at once."""
    return [timing.admit(t, t + lag, t + lag) for t in stamps]


def test_a_stamp_far_ahead_is_refused_and_the_stream_goes_on():
    timing = StreamTiming()
    ok = feed(timing, [100 + i * P for i in range(10)])
    assert all(v.fit for v in ok)
    t = 100 + 10 * P
    v = timing.admit(t + 3600.0, t, t)  # one frame stamped an hour ahead
    assert not v.fit and 'ahead of the clock' in v.reason
    later = feed(timing, [t + i * P for i in range(1, 11)])
    assert all(v.fit for v in later)  # not 'not after the previous' for ever


def test_a_new_timeline_after_a_few_backward_stamps():
    timing = StreamTiming(rewind_after=5)
    feed(timing, [50 + i * P for i in range(10)])
    verdicts = feed(timing, [20 + i * P for i in range(8)])  # the sender restarted
    assert [v.fit for v in verdicts] == [False] * 4 + [True] * 4
    assert verdicts[4].reset and not verdicts[5].reset
    assert 'not after the previous' in verdicts[0].reason


def test_one_odd_gap_does_not_become_the_period():
    """A duplicate 1 ms after a frame once made the smallest gap ever seen the period:
    every later frame was 'stale' (0 of 709 fitted)."""
    timing = StreamTiming()
    stamps = [10 + i * P for i in range(10)]
    stamps.insert(5, stamps[4] + 0.001)
    verdicts = feed(timing, stamps + [10 + i * P for i in range(10, 40)], lag=0.012)
    assert abs(timing.period - P) < 1e-3
    assert sum(v.stale for v in verdicts) == 0
    assert all(v.fit for v in verdicts)


def test_the_period_is_forgotten_on_a_gap_reset():
    timing = StreamTiming(reset_gap_s=1.0)
    feed(timing, [i * 0.1 for i in range(10)])  # 10 fps
    assert abs(timing.period - 0.1) < 1e-9
    v = timing.admit(5.0, 5.01, 5.01)
    assert v.fit and v.reset and timing.period is None
    feed(timing, [5.0 + i * P for i in range(1, 6)])
    assert abs(timing.period - P) < 1e-9


def test_missing_frames_are_counted_from_the_period():
    timing = StreamTiming()
    feed(timing, [i * P for i in range(10)])
    v = timing.admit(13 * P, 13 * P + 0.01, 13 * P + 0.01)  # frames 10-12 never came
    assert v.fit and v.missing == 3


def test_stale_frames_by_the_streams_own_lag():
    """Received 10 ms after their stamps is the usual; one 100 ms old when its fit would
    start (90 ms over, > 1.5 x 33 ms) is stale, one 30 ms old is not; a replay of hour-old
    stamps is judged by its own usual lag; skip_stale off never skips."""
    timing = StreamTiming()
    feed(timing, [i * P for i in range(5)])
    t = 5 * P
    assert timing.admit(t, t + 0.01, t + 0.03).fit
    t += P
    v = timing.admit(t, t + 0.01, t + 0.10)
    assert v.stale and not v.fit and 'stale' in v.reason
    replay = StreamTiming()
    verdicts = [replay.admit(i * P, 3600 + i * P, 3600 + i * P) for i in range(10)]
    assert all(v.fit for v in verdicts)
    assert replay.admit(10 * P, 3600 + 10 * P, 3600 + 10 * P + 0.2).stale
    lenient = StreamTiming(stale_frames=12.0)
    [lenient.admit(i * P, 3600 + i * P, 3600 + i * P) for i in range(10)]
    assert lenient.admit(10 * P, 3600 + 10 * P, 3600 + 10 * P + 0.2).fit
    off = StreamTiming(skip_stale=False)
    [off.admit(i * P, i * P, i * P) for i in range(10)]
    assert off.admit(10 * P, 10 * P, 10 * P + 5.0).fit


def test_non_finite_stamps_are_refused():
    timing = StreamTiming()
    assert not timing.admit(float('nan'), 0.0, 0.0).fit
    assert not timing.admit(float('inf'), 0.0, 0.0).fit
    assert timing.admit(1.0, 1.0, 1.0).fit


def test_calibration_updates_with_one_stamp_and_array_values():
    """Two camera updates stamped alike (arrays inside) once crashed the node's
    'u not in due' with 'truth value of an array is ambiguous'; the later one wins."""
    schedule = CalibrationSchedule(delay_s=0.2)
    schedule.add(1.0, 'camera', np.eye(3))
    schedule.add(1.0, 'camera', 2 * np.eye(3))
    schedule.add(1.0, 'plane', np.array([0.0, 0.0, 1.0]))
    schedule.add(0.5, 'plane', np.array([0.0, 1.0, 0.0]))
    first = schedule.due(1.1)  # only the update stamped 0.5 is due (0.5 + 0.2 <= 1.1)
    assert [k for k, _ in first] == ['plane'] and np.array_equal(first[0][1], [0, 1, 0])
    due = schedule.due(1.2)
    assert [k for k, _ in due] == ['camera', 'plane']
    assert np.array_equal(due[0][1], 2 * np.eye(3))
    assert schedule.due(10.0) == []


def _hand_out(schedule, ticks, count=None):
    """Drive a SourceSchedule like the ingestion node: [(tick index, frame, stamp)]."""
    out = []
    for k, now in enumerate(ticks):
        due = schedule.due(now)
        if count is not None:
            due = min(due, count)
        while schedule.index < due:
            out.append((k, schedule.index, schedule.stamp(schedule.index)))
            schedule.index += 1
    return out


def test_source_schedule_locks_onto_a_timer_whose_first_tick_came_late():
    # the timer ticks at k / 30 s; its first tick was handled 10 ms late, so t0 = 0.010
    # and every later tick is 10 ms before its frame: without the lock frame k would go
    # out at tick k + 1, one period (33 ms) late, all stream long
    s = SourceSchedule(30.0)
    s.start(0.010)
    ticks = [0.010] + [k / 30.0 for k in range(1, 10)]
    out = _hand_out(s, ticks)
    assert [(k, i) for k, i, _ in out] == [(k, k) for k in range(10)]
    stamps = [t for _, _, t in out]
    assert stamps[0] == pytest.approx(0.010)
    assert stamps[1:] == pytest.approx([k / 30.0 for k in range(1, 10)])
    assert s.shift == pytest.approx(0.010)


def test_source_schedule_keeps_its_stamps_on_time_ticks_and_catches_up_after_a_late_one():
    s = SourceSchedule(30.0)
    s.start(0.0)
    # on time, then a tick 75 ms late (a busy CPU: the timer skipped two), then on time
    ticks = [0.0, 1 / 30, 2 / 30, 2 / 30 + 0.075, 5 / 30, 6 / 30]
    out = _hand_out(s, ticks)
    assert [(k, i) for k, i, _ in out] == [(0, 0), (1, 1), (2, 2), (3, 3), (3, 4),
                                           (4, 5), (5, 6)]
    assert [t for _, _, t in out] == pytest.approx([i / 30.0 for i in range(7)])
    assert s.shift == 0.0


def test_source_schedule_stamps_increase_and_its_shift_is_bounded_under_jitter():
    rng = np.random.default_rng(3)
    s = SourceSchedule(60.0)
    s.start(0.004)  # the first tick 4 ms late; later ticks 0-3 ms late
    ticks = [0.004] + [k / 60.0 + rng.uniform(0.0, 0.003) for k in range(1, 600)]
    out = _hand_out(s, ticks)
    stamps = np.array([t for _, _, t in out])
    assert len(out) == 600 and np.all(np.diff(stamps) > 0)
    # the lock settles at the earliest tick phase: t0 moved back by under 4 ms in all
    assert 0.0 < s.shift <= 0.004
    # and every frame went out at the tick of its own index
    assert all(k == i for k, i, _ in out)
