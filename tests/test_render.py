"""Episode rendering: recording, tube surfaces and GIF/PNG output (headless)."""

import os
import shutil

import numpy as np
import pytest

pytest.importorskip("matplotlib")
PIL_Image = pytest.importorskip("PIL.Image")

from corridor_safe.core.env import ABSENT, FLYING, CorridorEnv  # noqa: E402
from corridor_safe.core.geometry import Route  # noqa: E402
from corridor_safe.runtime.render import record_episode, tube_surface, write_animation, write_snapshot  # noqa: E402


def follow_centerline(env, speed=1.0):
    """Demo controller: fly along the current corridor's tangent, pushed back only near the wall."""
    accel = np.zeros_like(env.pos)
    for e in range(env.num_envs):
        for m in range(env.num_uavs):
            if env.status[e, m] != FLYING:
                continue
            corridor = env.routes[e][int(env.corridor[e, m])]
            p = env.pos[e, m]
            offset = corridor.closest_centerline_point(p) - p
            d = float(np.linalg.norm(offset))
            pull = offset / max(d, 1e-9) * 0.5 * max(0.0, d - 1.7)
            target = speed * corridor.centerline_tangent(p) + pull
            accel[e, m] = (target - env.vel[e, m]) / env.scenario.dt
    return accel


@pytest.fixture(scope="module")
def recording():
    env = CorridorEnv(num_envs=1, num_uavs=3, patterns=("ct",), zeta=0.3)
    env.reset(seed=0)
    start = env.pos[0].copy()
    rec = record_episode(env, follow_centerline, max_steps=20)
    return rec, start


def test_record_episode_frames(recording):
    rec, start = recording
    t = rec.num_frames
    assert 2 <= t <= 21
    assert rec.pos.shape == (t, 3, 3) and rec.status.shape == (t, 3)
    assert rec.ncfo_pos.shape[0] == t and rec.ncfo_pos.shape[1] == rec.ncfo_mobile.shape[0]
    np.testing.assert_array_equal(rec.pos[0], start)  # frame 0 is the reset state
    np.testing.assert_array_equal(rec.steps, np.arange(t))
    assert (rec.status[0] == FLYING).all()
    assert not np.shares_memory(rec.pos[0], rec.pos[-1])
    assert rec.route.pattern == "ct"
    assert (rec.pos[-1] != rec.pos[0]).any()  # the controller moved them


def test_record_episode_rejects_autoreset():
    env = CorridorEnv(num_envs=1, num_uavs=2, patterns=("ct",), zeta=0.3, autoreset=True)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="autoreset"):
        record_episode(env, follow_centerline, max_steps=2)


@pytest.mark.parametrize("pattern", ["ct", "cttcttc"])
def test_tube_surface_on_wall_and_joined(pattern):
    route = Route.generate(pattern, 1.0, 3)
    rings = []
    for c in route:
        x, y, z = tube_surface(c, n_around=12)
        assert x.shape == y.shape == z.shape and x.shape[1] == 13 and x.shape[0] >= 2
        pts = np.stack([x, y, z], axis=-1)
        m = c.metrics(pts)
        np.testing.assert_allclose(m.wall_distance, 0.0, atol=1e-9)  # on the tube wall
        np.testing.assert_allclose(m.progress[0], 0.0, atol=1e-9)  # first row: start plane
        np.testing.assert_allclose(m.progress[-1], c.centerline_length, atol=1e-9)  # last row: end plane
        rings.append((pts[0], pts[-1]))
    for k in range(len(route) - 1):  # end circle of k is the start circle of k + 1
        nxt = route[k + 1]
        end = rings[k][1]
        np.testing.assert_allclose(np.linalg.norm(end - nxt.start_center, axis=1), nxt.radius, atol=1e-9)
        np.testing.assert_allclose((end - nxt.start_center) @ nxt.start_tangent, 0.0, atol=1e-9)


def test_write_animation_gif(recording, tmp_path):
    rec, _ = recording
    out = tmp_path / "episode.gif"
    written = write_animation(rec, out, fps=8, stride=1, dpi=50)
    assert os.fspath(written) == os.fspath(out)
    assert out.exists() and out.stat().st_size > 0
    with PIL_Image.open(out) as im:
        assert im.format == "GIF"
        assert im.n_frames > 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["episode.gif"]  # no temporary left behind


def test_write_snapshot_png(recording, tmp_path):
    rec, _ = recording
    out = tmp_path / "frame.png"
    write_snapshot(rec, out, frame=-1, dpi=60)
    assert out.stat().st_size > 0
    with PIL_Image.open(out) as im:
        assert im.format == "PNG"
        assert im.size[0] > 100 and im.size[1] > 100
    write_snapshot(rec, tmp_path / "first.png", frame=0, dpi=40)
    with pytest.raises(IndexError):
        write_snapshot(rec, tmp_path / "bad.png", frame=rec.num_frames)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["first.png", "frame.png"]


def test_bad_output_paths(recording, tmp_path):
    rec, _ = recording
    with pytest.raises(ValueError, match=".gif or .mp4"):
        write_animation(rec, tmp_path / "episode.avi")
    with pytest.raises(ValueError, match=".png"):
        write_snapshot(rec, tmp_path / "frame.jpg")
    with pytest.raises(ValueError, match="stride"):
        write_animation(rec, tmp_path / "episode.gif", stride=0)
    if shutil.which("ffmpeg") is None:
        with pytest.raises(ValueError, match="ffmpeg"):
            write_animation(rec, tmp_path / "episode.mp4")
    assert list(tmp_path.iterdir()) == []


def test_absent_slots_not_drawn(tmp_path):
    env = CorridorEnv(num_envs=1, num_uavs=(1, 4), patterns=("ct",), zeta=0.3)
    env.reset(seed=1)
    rec = record_episode(env, follow_centerline, max_steps=3)
    assert (rec.status == ABSENT).any() or (rec.status[0] != ABSENT).sum() == 4
    write_snapshot(rec, tmp_path / "absent.png", dpi=40)
    assert (tmp_path / "absent.png").stat().st_size > 0
