import numpy as np
import pytest

from mirror_pose_ros.geometry.vanishing import _segment_errors_many, estimate_vanishing_point, \
    segment_errors


def _segments_through(v_xy, count, rng, length=(40, 200)):
    """Segments whose supporting lines all pass through the finite point v_xy."""
    starts = rng.uniform([200, 200], [1700, 900], size=(count, 2))
    d = v_xy - starts
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ends = starts + d * rng.uniform(*length, size=(count, 1))
    return starts, ends


def test_exact_lines_recover_finite_vanishing_point():
    rng = np.random.default_rng(0)
    a, b = _segments_through(np.array([2500.0, -400.0]), 12, rng)
    vp = estimate_vanishing_point(a, b)
    assert vp.v[2] > 0
    assert np.allclose(vp.v[:2] / vp.v[2], [2500.0, -400.0], atol=1e-6 * 2500)
    assert vp.count == 12 and vp.rms_px < 1e-6


def test_parallel_lines_give_a_point_at_infinity():
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 1000, size=(10, 2))
    direction = np.array([0.6, 0.8])
    b = a + direction * rng.uniform(50, 150, size=(10, 1))
    vp = estimate_vanishing_point(a, b)
    assert abs(vp.v[2]) < 1e-9
    assert abs(abs(vp.v[:2] @ direction) - 1.0) < 1e-9


def test_ransac_survives_30_percent_outliers():
    rng = np.random.default_rng(2)
    a, b = _segments_through(np.array([900.0, 3000.0]), 35, rng)
    a = a + rng.normal(0, 1.0, a.shape)  # 1 px noise
    out_a = rng.uniform(0, 1900, size=(15, 2))
    out_b = out_a + rng.normal(0, 100, size=(15, 2))
    vp = estimate_vanishing_point(np.vstack([a, out_a]), np.vstack([b, out_b]), threshold_px=3.0)
    v = vp.v[:2] / vp.v[2]
    assert np.linalg.norm(v - [900.0, 3000.0]) < 60.0  # ~1% of the distance to the point
    assert vp.inliers[:35].mean() > 0.9 and vp.inliers[35:].mean() < 0.3


def test_too_few_segments_is_a_clear_error():
    with pytest.raises(ValueError, match='at least 2 usable segments'):
        estimate_vanishing_point(np.zeros((1, 2)), np.ones((1, 2)) * 100)
    with pytest.raises(ValueError, match='at least 2 usable segments'):  # all too short
        estimate_vanishing_point(np.zeros((3, 2)), np.ones((3, 2)))


def test_segment_errors_by_hand():
    # Segment (0,0)-(10,0), v = (5, 5): the line through the midpoint (5,0) and v is x = 5;
    # both endpoints are 5 px away.
    err = segment_errors(np.array([[0.0, 0.0]]), np.array([[10.0, 0.0]]),
                         np.array([5.0, 5.0, 1.0]))
    assert err[0] == pytest.approx(5.0)


def test_incremental_estimate_converges_and_reports_material_changes():
    from mirror_pose_ros.geometry.vanishing import IncrementalVanishingPoint

    rng = np.random.default_rng(5)
    inc = IncrementalVanishingPoint(every=5)
    changes = []
    for _ in range(40):
        a, b = _segments_through(np.array([3000.0, 600.0]), 20, rng, length=(200, 600))
        changes.append(inc.add(a + rng.normal(0, 2.0, a.shape), b, np.ones(20)))
    v = inc.estimate.v[:2] / inc.estimate.v[2]
    assert np.linalg.norm(v - [3000.0, 600.0]) < 30.0
    assert changes[0] and not any(changes[-10:])  # settled: no more republishing
    assert sum(changes) < 8


def test_batched_segment_errors_equal_the_single_ones():
    # RANSAC scores all hypotheses at once: the same distances as one at a time,
    # including a vanishing point at infinity and a point on a segment's midpoint (inf).
    g = np.random.default_rng(3)
    a, b = g.uniform(0, 1000, (40, 2)), g.uniform(0, 1000, (40, 2))
    vs = np.concatenate([g.normal(size=(5, 3)), [[1.0, 0.5, 0.0]],
                         [[*(0.5 * (a[0] + b[0])), 1.0]]])
    many = _segment_errors_many(a, b, vs)
    assert many.shape == (7, 40)
    for h, v in enumerate(vs):
        one = segment_errors(a, b, v)
        assert np.array_equal(np.isinf(one), np.isinf(many[h]))
        fin = np.isfinite(one)
        assert np.allclose(many[h][fin], one[fin], rtol=1e-9, atol=1e-9)
    assert np.isinf(many[6, 0])


def test_incremental_estimate_backs_off_while_it_holds():
    """A static mirror, 400 frames, every=10, max_every=160: after the first estimates,
    each re-estimate that does not move v0 doubles the interval (10, 20, 40, 80, 160, then
    160), so 400 frames cost at most 9 re-estimates instead of 40; the estimate stays on
    v0; a re-estimate that moves it (the next frames from another mirror) goes back to
    every 10 frames."""
    from mirror_pose_ros.geometry.vanishing import IncrementalVanishingPoint

    rng = np.random.default_rng(7)
    inc = IncrementalVanishingPoint(every=10, max_every=160)
    at, original = [], inc.update

    def counted():
        at.append(inc.frames)
        return original()
    inc.update = counted
    for _ in range(400):
        a, b = _segments_through(np.array([3000.0, 600.0]), 20, rng, length=(200, 600))
        inc.add(a + rng.normal(0, 2.0, a.shape), b, np.ones(20))
    gaps = np.diff(at)
    assert len(at) <= 9 and gaps.max() == 160 and np.all(np.diff(gaps[-4:]) >= 0), at
    v = inc.estimate.v[:2] / inc.estimate.v[2]
    assert np.linalg.norm(v - [3000.0, 600.0]) < 30.0
    inc.a, inc.b, inc.w = inc.a[:0], inc.b[:0], inc.w[:0]  # (a new mirror, nothing old)
    inc.next_at = inc.frames + 1
    for _ in range(30):
        a, b = _segments_through(np.array([-2500.0, 700.0]), 20, rng, length=(200, 600))
        inc.add(a + rng.normal(0, 2.0, a.shape), b, np.ones(20))
    moved = [f for f in at if f > 400]
    assert moved[:2] == [401, 411], at  # moved at once: back to every 10 frames
    v = inc.estimate.v[:2] / inc.estimate.v[2]
    assert np.linalg.norm(v - [-2500.0, 700.0]) < 30.0
