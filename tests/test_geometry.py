import math

import numpy as np
import pytest

from corridor_safe.core.geometry import (
    CYLINDER,
    PATTERNS_EVALUATION,
    PATTERNS_TRAINING,
    TORUS,
    Cylinder,
    Route,
    RouteArrays,
    Torus,
    inside_corridor,
    span_and_wall,
    within_span,
    within_wall,
)
from corridor_safe.core.scenario import DEFAULT_SCENARIO


def random_corridors(rng, n=40):
    out = []
    for _ in range(n):
        anchor = rng.uniform(-30, 30, 3)
        d = rng.normal(size=3)
        out.append(Cylinder(anchor, d, rng.uniform(5, 20), 2.0, roll=rng.normal(size=3)))
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        radial = rng.normal(size=3)
        radial -= axis * (radial @ axis)
        radial /= np.linalg.norm(radial)
        big_r = rng.uniform(5, 10)
        out.append(Torus(anchor, axis, 2.0, anchor + big_r * radial, rng.uniform(0.05, 2 * math.pi - 0.05)))
    return out


def test_transforms_are_rigid_and_standardise():
    rng = np.random.default_rng(0)
    for c in random_corridors(rng):
        rot = c.frame.rotation
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
        assert np.linalg.det(rot) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(c.to_local(c.anchor), 0.0, atol=1e-9)
        np.testing.assert_allclose(c.to_local_vectors(c.orientation), [0, 0, 1], atol=1e-12)
        if c.kind == TORUS:
            np.testing.assert_allclose(c.to_local(c.end_center), [0, c.major_radius, 0], atol=1e-9)
            a0 = math.pi / 2 - c.angle
            np.testing.assert_allclose(
                c.to_local(c.start_center),
                [c.major_radius * math.cos(a0), c.major_radius * math.sin(a0), 0],
                atol=1e-9,
            )
        else:
            np.testing.assert_allclose(c.to_local(c.end_center), [0, 0, c.length / 2], atol=1e-9)
            np.testing.assert_allclose(c.to_local(c.start_center), [0, 0, -c.length / 2], atol=1e-9)
        # Homogeneous matrix, inverse and round trip agree with apply().
        p = rng.normal(size=(5, 3)) * 10
        ph = np.c_[p, np.ones(5)] @ c.frame.matrix.T
        np.testing.assert_allclose(ph[:, :3], c.to_local(p), atol=1e-9)
        np.testing.assert_allclose(c.frame.to_global(c.to_local(p)), p, atol=1e-9)
        np.testing.assert_allclose(c.frame.inverse().apply(c.to_local(p)), p, atol=1e-9)


def paper_contains(c, p):
    """Independent check of Eq. 4-6, written in the global frame without the corridor's transform."""
    rel = p - c.anchor
    d = c.orientation
    if c.kind != TORUS:
        ver = np.abs(rel @ d)
        hor = np.sqrt(np.maximum(np.sum(rel * rel, axis=1) - ver**2, 0.0))
        return (ver <= c.length / 2) & (hor <= c.radius)
    q = rel - np.outer(rel @ d, d)  # projection on the ring plane
    b = c.anchor + c.major_radius * q / np.linalg.norm(q, axis=1, keepdims=True)
    in_tube = np.linalg.norm(p - b, axis=1) <= c.radius
    u_end = (c.end_center - c.anchor) / c.major_radius
    ang = np.arctan2(np.cross(u_end, q) @ d, q @ u_end)  # 0 at the end plane, negative toward the start
    ang = np.where(ang > 0, ang - 2 * np.pi, ang)  # measured backwards from the end, in (-2pi, 0]
    return in_tube & (ang >= -c.angle)


def test_contains_matches_paper_inequalities_on_dense_points():
    rng = np.random.default_rng(1)
    for c in random_corridors(rng, 25):
        centre = c.anchor
        span = 12.0 if c.kind == TORUS else c.length / 2 + 3
        p = centre + rng.uniform(-span, span, size=(20000, 3))
        # Concentrate half the points near the tube.
        s = rng.uniform(0, c.centerline_length, 10000)
        pts, _ = c.point_at(s)
        p[:10000] = pts + rng.normal(scale=1.5, size=(10000, 3))
        m = c.metrics(p)
        near_boundary = (
            (np.abs(m.wall_distance) < 1e-7)
            | (np.abs(m.progress) < 1e-7)
            | (np.abs(m.progress - m.span_length) < 1e-7)
        )
        got = c.contains(p)[~near_boundary]
        want = paper_contains(c, p)[~near_boundary]
        assert got.sum() > 1000
        np.testing.assert_array_equal(got, want)


def test_metrics_on_the_centre_line_and_wall():
    rng = np.random.default_rng(2)
    for c in random_corridors(rng, 10):
        s = np.linspace(0.01, c.centerline_length - 0.01, 50)
        pts, tangents = c.point_at(s)
        np.testing.assert_allclose(c.wall_distance(pts), c.radius, atol=1e-9)
        np.testing.assert_allclose(c.remaining_length(pts), c.centerline_length - s, atol=1e-9)
        np.testing.assert_allclose(c.closest_centerline_point(pts), pts, atol=1e-9)
        np.testing.assert_allclose(c.centerline_tangent(pts), tangents, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(tangents, axis=1), 1.0, atol=1e-12)
        want_k = 1 / c.major_radius if c.kind == TORUS else 0.0
        np.testing.assert_allclose(c.curvature(pts), want_k)
        # A point 0.5 m off the centre line (perpendicular to the tangent) is 1.5 m from the wall.
        off = np.cross(tangents, rng.normal(size=3))
        off /= np.linalg.norm(off, axis=1, keepdims=True)
        np.testing.assert_allclose(c.wall_distance(pts + 0.5 * off), c.radius - 0.5, atol=1e-9)
        assert np.all(c.contains(pts + 0.5 * off))
        # Planes: the start centre is on the start plane, the end centre on the end plane.
        assert c.start_plane_distance(c.start_center) == pytest.approx(0.0, abs=1e-9)
        assert c.end_plane_distance(c.end_center) == pytest.approx(0.0, abs=1e-9)
        assert c.end_plane_distance(c.end_center + 0.3 * c.end_tangent) == pytest.approx(-0.3, abs=1e-9)
        assert c.start_plane_distance(c.start_center - 0.3 * c.start_tangent) == pytest.approx(-0.3, abs=1e-9)


@pytest.mark.parametrize("zeta", [round(0.1 * k, 1) for k in range(1, 11)])
def test_generated_routes_join_and_follow_the_curriculum(zeta):
    s = DEFAULT_SCENARIO
    for seed in range(30):
        for pattern in PATTERNS_TRAINING + PATTERNS_EVALUATION:
            route = Route.generate(pattern, zeta, seed)
            assert route.pattern == pattern
            for a, b in zip(route.corridors[:-1], route.corridors[1:]):
                np.testing.assert_allclose(a.end_center, b.start_center, atol=1e-9)
                np.testing.assert_allclose(a.end_tangent, b.start_tangent, atol=1e-9)
                if a.kind == TORUS and b.kind == TORUS:
                    assert a.major_radius == pytest.approx(b.major_radius, rel=1e-12)
            for c in route.corridors:
                assert c.radius == s.tube_radius
                if c.kind == TORUS:
                    lo = math.pi / 2 * max(0.1, zeta - 0.1)
                    assert lo - 1e-12 <= c.angle <= math.pi / 2 * (zeta + 0.1) + 1e-12
                    assert 5.0 <= c.major_radius <= 10.0
                else:
                    assert 5.0 <= c.length <= 5.0 + 15.0 * zeta + 1e-12
            total = sum(c.centerline_length for c in route)
            assert route.total_length == pytest.approx(total)
            np.testing.assert_allclose(route.remaining_length(route[0].start_center, 0), total, atol=1e-9)


def test_route_rejects_disjoint_corridors():
    a = Cylinder([0, 0, 0], [0, 0, 1], 10.0)
    b = Cylinder([0, 0, 11], [0, 0, 1], 10.0)
    with pytest.raises(ValueError, match="do not join"):
        Route([a, b])


@pytest.mark.parametrize(
    "make, name",
    [
        (lambda: Cylinder([0, 0, 0], [0, 0, 0], 5.0), "orientation"),
        (lambda: Cylinder([0, 0, 0], [0, 0, 1], 0.0), "length"),
        (lambda: Cylinder([0, 0, 0], [0, 0, 1], -1.0), "length"),
        (lambda: Cylinder([0, 0, 0], [0, 0, 1], 5.0, radius=0.0), "radius"),
        (lambda: Cylinder([0, np.nan, 0], [0, 0, 1], 5.0), "anchor"),
        (lambda: Cylinder([0, 0, 0], [0, 0, 1], np.inf), "length"),
        (lambda: Torus([0, 0, 0], [0, 0, 1], 2.0, [0, 6, 0], 0.0), "angle"),
        (lambda: Torus([0, 0, 0], [0, 0, 1], 2.0, [0, 6, 0], 2 * math.pi), "angle"),
        (lambda: Torus([0, 0, 0], [0, 0, 1], 2.0, [0, 6, 0], np.nan), "angle"),
        (lambda: Torus([0, 0, 0], [0, 0, 0], 2.0, [0, 6, 0], 1.0), "orientation"),
        (lambda: Torus([0, 0, 0], [0, 0, 1], -2.0, [0, 6, 0], 1.0), "radius"),
        (lambda: Torus([0, 0, 0], [0, 0, 1], 2.0, [0, 6, 1], 1.0), "perpendicular"),
        (lambda: Torus([0, 0, 0], [0, 0, 1], 2.0, [0, 0, 0], 1.0), "end_center"),
        (lambda: Torus([0, 0, 0], [0, 0, 1], 2.0, [0, np.inf, 0], 1.0), "end_center"),
        (lambda: Route.generate("cxt"), "pattern"),
        (lambda: Route.generate("ct", zeta=0.0), "zeta"),
    ],
)
def test_invalid_parameters_name_the_parameter(make, name):
    with pytest.raises(ValueError, match=name):
        make()


@pytest.mark.parametrize("kind", [CYLINDER, TORUS])
def test_span_and_wall_of_one_corridor_equals_the_batched_formulas(kind):
    # The scalar-kind fast path (the shield's) and the mixed-batch selects are the same formulas.
    rng = np.random.default_rng(3)
    p = rng.normal(size=(50, 3)) * 4.0
    one = span_and_wall(*p.T, kind, 7.0, 5.0, 1.2, 1.0)
    kinds = np.where(np.arange(50) % 2 == 0, kind, 1 - kind)  # a mixed batch around the same rows
    batch = span_and_wall(*p.T, kinds, np.full(50, 7.0), np.full(50, 5.0), np.full(50, 1.2), 1.0)
    same = kinds == kind
    for a, b in zip(one, batch):
        np.testing.assert_array_equal((a + np.zeros(50))[same], b[same])


def test_remaining_length_of_route_arrays_along_a_hand_built_route():
    z = np.array([0.0, 0.0, 1.0])
    cyl = Cylinder([0, 0, 5.0], z, 10.0)  # z from 0 to 10
    torus = Torus([7.0, 0, 10.0], [0, 1.0, 0], 2.0, [7.0, 0, 17.0], np.pi / 2)  # quarter ring of radius 7
    route = Route([cyl, torus])
    arrays = RouteArrays.stack([route])
    pos = np.array([[[0.5, 0, 0.001], [0.0, 0.3, 6.0], [0.0, 0.0, -1.0], [7.0, 0.0, 17.0]]])
    corridor = np.array([[0, 0, 0, 1]])
    total = 10.0 + 7.0 * np.pi / 2
    remaining = arrays.remaining_length(pos, corridor)[0]
    np.testing.assert_allclose(remaining, [total - 0.001, total - 6.0, total, 0.0], atol=1e-9)
    for point, k, expected in zip(pos[0], corridor[0], remaining):
        assert route.remaining_length(point, k) == pytest.approx(expected, abs=1e-9)


def test_membership_predicates_count_the_boundary_within_the_tolerance():
    progress = np.array([-2e-9, -5e-10, 0.0, 10.0, 10.0 + 5e-10, 10.0 + 2e-9])
    assert within_span(progress, 10.0).tolist() == [False, True, True, True, True, False]
    assert within_span(progress, 10.0, tol=0.0).tolist() == [False, False, True, True, False, False]
    wall = np.array([-2e-9, -5e-10, 0.0, 1.0])
    assert within_wall(wall).tolist() == [False, True, True, True]
    assert inside_corridor(progress[:4], 10.0, wall).tolist() == [False, True, True, True]


def test_span_and_wall_is_what_a_corridor_reports():
    rng = np.random.default_rng(5)
    for c in random_corridors(rng, n=10):
        points = c.anchor + rng.normal(size=(30, 3)) * 6.0
        x, y, z = np.moveaxis(c.to_local(points), -1, 0)
        a = RouteArrays.stack([Route([c])])
        shape = a.kind[0, 0], a.length[0, 0], a.major_radius[0, 0], a.angle[0, 0], a.tube_radius[0, 0]
        progress, span, wall = span_and_wall(x, y, z, *shape)
        m = c.metrics(points)
        np.testing.assert_array_equal(progress, m.progress)
        np.testing.assert_array_equal(wall, m.wall_distance)
        assert span == pytest.approx(c.centerline_length)
        np.testing.assert_array_equal(c.contains(points), inside_corridor(progress, span, wall, tol=0.0))
