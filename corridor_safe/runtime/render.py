"""Animated 3D rendering of one episode (in the style of Fig. 1 of the HTransRL paper).

Corridors are drawn as translucent tubes (truncated cylinders and partial tori) built in each corridor's
standard local frame and moved into the global frame with ``corridor.frame.to_global``; UAVs are blue
markers, static NCFOs red squares, mobile NCFOs orange triangles.  A UAV that has left the episode is
shown faded at its last position in the colour of how it left (arrived green, collided or breached red X,
timed out grey).

Typical use::

    env = CorridorEnv(num_uavs=12, patterns=("cttcttc",)); env.reset(seed=0)
    rec = record_episode(env, controller)
    write_animation(rec, "episode.gif")
    write_snapshot(rec, "episode.png")

Everything renders off-screen through matplotlib's Agg canvas (no pyplot, no display needed).  Coordinates
are metres in the global frame.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from corridor_safe.core.env import (
    ABSENT,
    ARRIVED,
    BREACHED,
    COLLIDED_NCFO,
    COLLIDED_UAV,
    FLYING,
    TIMED_OUT,
    CorridorEnv,
)
from corridor_safe.core.geometry import CYLINDER, TORUS, Route
from corridor_safe.core.io import atomic_path

__all__ = ["Recording", "record_episode", "tube_surface", "write_animation", "write_snapshot"]

# Appearance.
TUBE_ALPHA = 0.15
TUBE_COLORS = {CYLINDER: "#7d8fa3", TORUS: "#b07cc6"}
JUNCTION_COLOR = "#4a4a4a"
UAV_COLOR = "#1f4fd8"
ARRIVED_COLOR = "#2ca02c"
INCIDENT_COLOR = "#d62728"
TIMEOUT_COLOR = "#7f7f7f"
STATIC_NCFO_COLOR = "#d62728"
MOBILE_NCFO_COLOR = "#ff8c00"
FADED_ALPHA = 0.45
INCIDENT_STATUSES = (COLLIDED_UAV, COLLIDED_NCFO, BREACHED)


# --------------------------------------------------------------------------- recording
@dataclass
class Recording:
    """Per-frame copies of one environment's episode; frame i is the state after ``steps[i]`` steps.

    pos (T, M, 3) UAV positions (m, global); status (T, M) int8 env status codes (ABSENT slots unused);
    ncfo_pos (T, J, 3); ncfo_mobile (J,) bool; steps (T,) step counter of each frame (0 = after reset).
    """

    route: Route
    pos: np.ndarray
    status: np.ndarray
    ncfo_pos: np.ndarray
    ncfo_mobile: np.ndarray
    steps: np.ndarray

    @property
    def num_frames(self) -> int:
        return int(self.pos.shape[0])

    def counts(self, frame: int) -> dict[str, int]:
        """Number of UAVs flying, arrived, with an incident (collided or breached) and timed out."""
        st = self.status[frame]
        return {
            "flying": int(np.sum(st == FLYING)),
            "arrived": int(np.sum(st == ARRIVED)),
            "incidents": int(np.isin(st, INCIDENT_STATUSES).sum()),
            "timed_out": int(np.sum(st == TIMED_OUT)),
        }


def record_episode(
    env: CorridorEnv,
    controller: Callable[[CorridorEnv], np.ndarray],
    env_index: int = 0,
    max_steps: int | None = None,
) -> Recording:
    """Step ``env`` with ``controller(env) -> (E, M, 3)`` global accelerations and record environment
    ``env_index`` until its episode is done (or ``max_steps`` steps).  ``env`` must already be reset and
    must not autoreset (the final frame would otherwise belong to the next episode).  The initial state is
    frame 0."""
    if env.autoreset:
        raise ValueError("record_episode needs an env with autoreset=False")
    if not (0 <= env_index < env.num_envs):
        raise ValueError(f"env_index must lie in [0, {env.num_envs}), got {env_index}")
    route = env.routes[env_index]
    if route is None:
        raise ValueError("env has not been reset (no route); call env.reset() first")
    if max_steps is not None and max_steps < 0:
        raise ValueError(f"max_steps must be >= 0 or None, got {max_steps}")

    e = env_index
    pos, status, ncfo, steps = (
        [env.pos[e].copy()],
        [env.status[e].copy()],
        [env.ncfo_pos[e].copy()],
        [int(env.t[e])],
    )
    done = not bool((env.status[e] == FLYING).any())
    n = 0
    while not done and (max_steps is None or n < max_steps):
        accel = np.asarray(controller(env), dtype=float)
        result = env.step(accel)
        n += 1
        pos.append(env.pos[e].copy())
        status.append(env.status[e].copy())
        ncfo.append(env.ncfo_pos[e].copy())
        steps.append(int(env.t[e]))
        done = bool(result.episode_done[e])
    j = env.ncfo_pos.shape[1]
    return Recording(
        route=route,
        pos=np.stack(pos),
        status=np.stack(status).astype(np.int8),
        ncfo_pos=np.stack(ncfo).reshape(len(ncfo), j, 3),
        ncfo_mobile=env.ncfo_mobile.copy(),
        steps=np.asarray(steps, np.int64),
    )


# --------------------------------------------------------------------------- geometry -> surfaces
def tube_surface(corridor, n_around: int = 16, n_along: int | None = None):
    """Tube wall of a corridor as meshgrid arrays (X, Y, Z), each (n_along, n_around + 1), global frame.

    Built in the corridor's standard local frame (cylinder: axis +z over z in [-l/2, l/2]; torus: ring in
    the local xy-plane, arc over polar angle [pi/2 - angle, pi/2]) and moved out with ``frame.to_global``.
    Row 0 is the start-plane circle, the last row the end-plane circle; the first and last columns
    coincide so the surface is closed around.  ``n_along`` defaults to about one row per metre.
    """
    if n_around < 3:
        raise ValueError(f"n_around must be >= 3, got {n_around}")
    r = float(corridor.radius)
    if n_along is None:
        n_along = max(2, int(math.ceil(corridor.centerline_length / 1.0)) + 1)
        if corridor.kind == TORUS:
            n_along = max(n_along, int(math.ceil(corridor.angle / (math.pi / 36.0))) + 1)
    if n_along < 2:
        raise ValueError(f"n_along must be >= 2, got {n_along}")
    theta = np.linspace(0.0, 2.0 * math.pi, n_around + 1)[None, :]
    if corridor.kind == CYLINDER:
        half = 0.5 * corridor.length
        z = np.linspace(-half, half, n_along)[:, None]
        local = np.stack(np.broadcast_arrays(r * np.cos(theta), r * np.sin(theta), z), axis=-1)
    elif corridor.kind == TORUS:
        big_r = float(corridor.major_radius)
        phi = np.linspace(0.5 * math.pi - corridor.angle, 0.5 * math.pi, n_along)[:, None]
        ring = big_r + r * np.cos(theta)  # distance from the ring axis
        local = np.stack(
            np.broadcast_arrays(ring * np.cos(phi), ring * np.sin(phi), r * np.sin(theta)), axis=-1
        )
    else:
        raise ValueError(f"unknown corridor kind {corridor.kind!r}")
    pts = corridor.frame.to_global(local)
    return pts[..., 0], pts[..., 1], pts[..., 2]


def _centerline(route: Route, step: float = 0.5) -> np.ndarray:
    """Densely sampled centre line of the whole route (n, 3)."""
    parts = []
    for c in route.corridors:
        n = max(2, int(math.ceil(c.centerline_length / step)) + 1)
        p, _ = c.point_at(np.linspace(0.0, c.centerline_length, n))
        parts.append(np.asarray(p))
    return np.concatenate(parts)


def _auto_view(route: Route) -> tuple[float, float]:
    """(elev, azim) in degrees looking roughly along the normal of the route's best-fit plane, tilted so
    the view keeps some depth."""
    pts = _centerline(route)
    centred = pts - pts.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    normal, major = vt[2], vt[0]
    if normal[2] < 0:
        normal = -normal
    # Tilt the camera 35 degrees from the plane normal toward the route's main direction: flat enough to
    # show the layout, tilted enough to read the tubes as 3D.
    d = math.cos(math.radians(35.0)) * normal + math.sin(math.radians(35.0)) * major
    d /= np.linalg.norm(d)
    elev = math.degrees(math.asin(float(np.clip(d[2], -1.0, 1.0))))
    azim = math.degrees(math.atan2(d[1], d[0]))
    elev = float(np.clip(elev, 12.0, 75.0))
    return elev, azim


# --------------------------------------------------------------------------- drawing
class _Scene:
    """A figure with the route drawn once and marker artists updated per frame."""

    def __init__(
        self,
        rec: Recording,
        figsize=(8.0, 6.5),
        elev: float | None = None,
        azim: float | None = None,
        show_departed: bool = True,
    ):
        import mpl_toolkits.mplot3d  # noqa: F401  (registers the 3d projection)
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.rec = rec
        self.show_departed = show_departed
        self.fig = Figure(figsize=figsize)
        FigureCanvasAgg(self.fig)
        ax = self.fig.add_subplot(projection="3d")
        self.fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.93)
        self.ax = ax
        ax.computed_zorder = False  # markers sit inside translucent tubes: always draw them on top

        lows, highs = [], []
        route = rec.route
        for k, c in enumerate(route.corridors):
            x, y, z = tube_surface(c)
            ax.plot_surface(
                x,
                y,
                z,
                color=TUBE_COLORS[c.kind],
                alpha=TUBE_ALPHA,
                linewidth=0.0,
                edgecolor="none",
                antialiased=True,
                shade=True,
                zorder=1,
            )
            # A sparse wireframe (a ring about every 2 m, 8 lines along) gives the tube its 3D shape.
            rows = np.unique(
                np.linspace(0, x.shape[0] - 1, max(2, int(round(c.centerline_length / 2.0)) + 1))
                .round()
                .astype(int)
            )
            for r in rows:
                ax.plot(x[r], y[r], z[r], color=TUBE_COLORS[c.kind], lw=0.5, alpha=0.35, zorder=1)
            for col in range(0, x.shape[1] - 1, max(1, (x.shape[1] - 1) // 8)):
                ax.plot(
                    x[:, col], y[:, col], z[:, col], color=TUBE_COLORS[c.kind], lw=0.5, alpha=0.35, zorder=1
                )
            # Start-plane circle of every corridor (= junction with the previous one) and the final end.
            ax.plot(x[0], y[0], z[0], color=JUNCTION_COLOR, lw=0.7, alpha=0.55, zorder=2)
            if k == len(route) - 1:
                ax.plot(x[-1], y[-1], z[-1], color=JUNCTION_COLOR, lw=0.7, alpha=0.55, zorder=2)
            pts = np.stack([x, y, z], axis=-1).reshape(-1, 3)
            lows.append(pts.min(axis=0))
            highs.append(pts.max(axis=0))
        cl = _centerline(route)
        for label, p in (("start", route[0].start_center), ("end", route[len(route) - 1].end_center)):
            ax.text(
                p[0],
                p[1],
                p[2] + 1.2 * route[0].radius,
                label,
                fontsize=8,
                color=JUNCTION_COLOR,
                ha="center",
                va="bottom",
                zorder=6,
            )
        ax.plot(
            cl[:, 0], cl[:, 1], cl[:, 2], color=JUNCTION_COLOR, lw=0.6, ls=(0, (3, 3)), alpha=0.5, zorder=2
        )

        used = rec.status[0] != ABSENT
        bodies = [rec.pos[:, used].reshape(-1, 3), rec.ncfo_pos.reshape(-1, 3)]
        for b in bodies:
            if b.size:
                lows.append(b.min(axis=0))
                highs.append(b.max(axis=0))
        lo, hi = np.min(lows, axis=0), np.max(highs, axis=0)
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) + 0.5
        half = np.maximum(half, 0.08 * half.max())  # keep a nearly flat route from collapsing an axis
        ax.set_xlim(mid[0] - half[0], mid[0] + half[0])
        ax.set_ylim(mid[1] - half[1], mid[1] + half[1])
        ax.set_zlim(mid[2] - half[2], mid[2] + half[2])
        ax.set_box_aspect(tuple(half), zoom=1.18)
        auto_elev, auto_azim = _auto_view(route)
        ax.view_init(elev=auto_elev if elev is None else elev, azim=auto_azim if azim is None else azim)
        ax.set_xlabel("x (m)", fontsize=8, labelpad=-2)
        ax.set_ylabel("y (m)", fontsize=8, labelpad=-2)
        ax.zaxis.set_rotate_label(False)
        ax.set_zlabel("z (m)", fontsize=8, labelpad=-2)
        ax.tick_params(labelsize=7, pad=0)
        from matplotlib.ticker import MaxNLocator

        for axis in (ax.xaxis, ax.yaxis, ax.zaxis):
            axis.pane.set_alpha(0.25)
            axis.set_major_locator(MaxNLocator(5))

        def markers(**kw):
            (line,) = ax.plot([], [], [], linestyle="none", zorder=5, **kw)
            return line

        self.static = markers(
            marker="s", ms=6, color=STATIC_NCFO_COLOR, mec="#7a0000", mew=0.6, label="static NCFO"
        )
        self.mobile = markers(
            marker="^", ms=7, color=MOBILE_NCFO_COLOR, mec="#8a4b00", mew=0.6, label="mobile NCFO"
        )
        self.arrived = markers(marker="o", ms=6, color=ARRIVED_COLOR, alpha=FADED_ALPHA, label="arrived")
        self.incident = markers(
            marker="X",
            ms=8,
            color=INCIDENT_COLOR,
            mec="#5a0000",
            mew=0.5,
            alpha=0.8,
            label="collided / breached",
        )
        self.timeout = markers(marker="o", ms=6, color=TIMEOUT_COLOR, alpha=FADED_ALPHA, label="timed out")
        self.flying = markers(marker="o", ms=6, color=UAV_COLOR, mec="#0a1f66", mew=0.6, label="UAV")
        self.title = self.fig.suptitle("", fontsize=11, y=0.985)
        handles = [self.flying, self.arrived, self.incident, self.static, self.mobile]
        self.fig.legend(
            handles=handles, loc="upper left", fontsize=7, frameon=False, ncol=1, bbox_to_anchor=(0.01, 0.99)
        )
        self.artists = [
            self.static,
            self.mobile,
            self.arrived,
            self.incident,
            self.timeout,
            self.flying,
            self.title,
        ]

    def draw_frame(self, i: int):
        rec = self.rec
        pos, st, npos = rec.pos[i], rec.status[i], rec.ncfo_pos[i]

        def put(line, points):
            points = points.reshape(-1, 3)
            line.set_data_3d(points[:, 0], points[:, 1], points[:, 2])

        put(self.flying, pos[st == FLYING])
        dep = self.show_departed
        put(self.arrived, pos[st == ARRIVED] if dep else pos[:0])
        put(self.incident, pos[np.isin(st, INCIDENT_STATUSES)] if dep else pos[:0])
        put(self.timeout, pos[st == TIMED_OUT] if dep else pos[:0])
        put(self.static, npos[~rec.ncfo_mobile])
        put(self.mobile, npos[rec.ncfo_mobile])
        c = rec.counts(i)
        text = (
            f"step {int(rec.steps[i])}  |  flying {c['flying']}  arrived {c['arrived']}  "
            f"incidents {c['incidents']}"
        )
        if c["timed_out"]:
            text += f"  timed out {c['timed_out']}"
        self.title.set_text(f"{text}\nroute {rec.route.pattern}")
        return self.artists


def _frame_index(rec: Recording, frame: int) -> int:
    n = rec.num_frames
    if not (-n <= frame < n):
        raise IndexError(f"frame {frame} out of range for a recording of {n} frames")
    return frame % n


def _positive_int(name: str, value) -> int:
    if int(value) != value or int(value) < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def write_animation(
    recording: Recording,
    out_path,
    fps: int = 8,
    stride: int = 1,
    dpi: int = 80,
    elev: float | None = None,
    azim: float | None = None,
    show_departed: bool = True,
) -> str:
    """Animate ``recording`` to ``out_path`` (.gif via Pillow, or .mp4 via ffmpeg when it is installed).

    Every ``stride``-th frame is drawn (the last frame always is).  The file is written to a temporary
    file in the same directory and moved into place, so a failed run leaves no partial file.
    ``elev``/``azim`` (degrees) override the automatic camera.  Returns the path written.
    """
    from matplotlib import animation

    fps = _positive_int("fps", fps)
    stride = _positive_int("stride", stride)
    dpi = _positive_int("dpi", dpi)
    ext = os.path.splitext(os.fspath(out_path))[1].lower()
    if ext == ".gif":
        writer = animation.PillowWriter(fps=fps)
    elif ext == ".mp4":
        if not animation.FFMpegWriter.isAvailable():
            raise ValueError("writing .mp4 needs ffmpeg on PATH, which was not found; write a .gif instead")
        writer = animation.FFMpegWriter(fps=fps)
    else:
        raise ValueError(f"out_path must end with .gif or .mp4, got {os.fspath(out_path)!r}")

    frames = list(range(0, recording.num_frames, stride))
    if frames[-1] != recording.num_frames - 1:
        frames.append(recording.num_frames - 1)
    scene = _Scene(recording, elev=elev, azim=azim, show_departed=show_departed)
    anim = animation.FuncAnimation(
        scene.fig,
        scene.draw_frame,
        frames=frames,
        init_func=lambda: scene.artists,
        blit=False,
        repeat=False,
        cache_frame_data=False,
    )
    with atomic_path(out_path) as tmp:
        anim.save(tmp, writer=writer, dpi=dpi)
    return os.fspath(out_path)


def write_snapshot(
    recording: Recording,
    out_path,
    frame: int = -1,
    dpi: int = 100,
    elev: float | None = None,
    azim: float | None = None,
    show_departed: bool = True,
) -> str:
    """Draw one frame of ``recording`` (negative indices count from the end) to a PNG at ``out_path``,
    written atomically.  Returns the path written."""
    if os.path.splitext(os.fspath(out_path))[1].lower() != ".png":
        raise ValueError(f"out_path must end with .png, got {os.fspath(out_path)!r}")
    dpi = _positive_int("dpi", dpi)
    i = _frame_index(recording, frame)
    scene = _Scene(recording, elev=elev, azim=azim, show_departed=show_departed)
    scene.draw_frame(i)
    with atomic_path(out_path) as tmp:
        scene.fig.savefig(tmp, format="png", dpi=dpi)
    return os.fspath(out_path)
