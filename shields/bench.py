"""``corridor-safe bench shield``: per-UAV shield latency with 0, 6 and 20 sensed objects, per backend.

Views (one UAV's position, velocity, nominal command and sensed objects) are recorded from seeded
simulated flights of 36 UAVs with NCFOs under the scripted controller and the shield; each view is
trimmed to its k nearest sensed objects.  Two times per call: the whole ``filter`` (rows, solve, checks:
what a flight loop pays) and the solver alone.  Backend labels: ``osqp`` is the default shield (the compiled
common path - rows and the exact closed form for at most three binding rows - then OSQP for what it
defers); ``osqp-numpy`` is the same without the compiled path; ``osqp-only`` sends every problem to OSQP
(numpy rows); the qpsolvers solvers (``daqp``, ``clarabel``) come after the compiled closed form;
``cvxpy`` is the specification alone (numpy rows).
"""

from __future__ import annotations

import time

import numpy as np

from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.env import CorridorEnv

from .cbf import CBFShield
from .constraints import mobile_flags

__all__ = ["record_views", "bench_shield"]


def record_views(objects: int, count: int, seed: int = 0, uavs: int = 36) -> list[dict]:
    """``count`` single-UAV views with exactly ``objects`` sensed objects (nearest kept)."""
    views: list[dict] = []
    shield, ctrl = CBFShield(), ScriptedController()
    episode = 0
    while len(views) < count:
        env = CorridorEnv(num_envs=1, num_uavs=uavs, patterns=("cttcttc",))
        env.reset(seed=seed + episode)
        episode += 1
        for _ in range(200):
            if not env.flying.any() or len(views) >= count:
                break
            a_nom = ctrl(env)
            index, valid, body_pos, body_vel, is_uav = env.sensed()
            for m in np.flatnonzero(env.flying[0]):
                idx = index[0, m][valid[0, m]]
                if len(idx) < objects:
                    continue
                idx = idx[:objects]
                vel = body_vel[0, idx]
                views.append(
                    dict(
                        pos=env.pos[0, m].copy(),
                        vel=env.vel[0, m].copy(),
                        a_nom=a_nom[0, m].copy(),
                        route=env.routes[0],
                        route_arrays=env.route_arrays,
                        corridor=int(env.corridor[0, m]),
                        obj_pos=body_pos[0, idx].copy(),
                        obj_vel=vel.copy(),
                        coop=is_uav[idx].copy(),
                        mobile=mobile_flags(vel, is_uav[idx]),
                    )
                )
                if len(views) >= count:
                    break
            env.step(shield.filter_batch(env, a_nom).accel)
    return views


def shield_for(label: str) -> CBFShield:
    """The shield a bench label names (see the module docstring)."""
    backend = label.removesuffix("-only").removesuffix("-numpy")
    return CBFShield(
        backend=backend, closed_form=not label.endswith("-only"), compiled=not label.endswith("-numpy")
    )


def bench_shield(
    backends=("osqp", "osqp-numpy", "osqp-only", "daqp", "clarabel", "cvxpy"),
    objects=(0, 6, 20),
    count: int = 2000,
    slow_count: int = 200,
    seed: int = 0,
) -> list[dict]:
    """One record per (backend, objects): p50/p99/max of the whole per-UAV ``filter`` call and of the
    solver alone (``solve_*``), in microseconds.  ``slow_count`` views for cvxpy."""
    from corridor_safe.runtime.bench import cpu_name

    records = []
    for k in objects:
        views = record_views(k, count, seed)
        for backend in backends:
            shield = shield_for(backend)
            sample = views if backend != "cvxpy" else views[:slow_count]
            for v in sample[:20]:  # warm-up: solver set-up, caches
                shield._filter_one(
                    v["pos"],
                    v["vel"],
                    v["a_nom"],
                    v["route_arrays"],
                    0,
                    v["corridor"],
                    v["obj_pos"],
                    v["obj_vel"],
                    v["coop"],
                    v["mobile"],
                )
            shield.deferred = 0
            total, solve, statuses = [], [], {}
            for v in sample:
                t0 = time.perf_counter()
                r = shield._filter_one(
                    v["pos"],
                    v["vel"],
                    v["a_nom"],
                    v["route_arrays"],
                    0,
                    v["corridor"],
                    v["obj_pos"],
                    v["obj_vel"],
                    v["coop"],
                    v["mobile"],
                )
                total.append((time.perf_counter() - t0) * 1e6)
                if r.solve_us > 0:
                    solve.append(r.solve_us)
                statuses[r.status] = statuses.get(r.status, 0) + 1
            total, solve = np.array(total), np.array(solve if solve else [0.0])
            records.append(
                {
                    "target": "shield",
                    "backend": backend,
                    "objects": k,
                    "samples": len(sample),
                    "p50_us": float(np.percentile(total, 50)),
                    "p99_us": float(np.percentile(total, 99)),
                    "max_us": float(total.max()),
                    "solve_p50_us": float(np.percentile(solve, 50)),
                    "solve_p99_us": float(np.percentile(solve, 99)),
                    "solve_max_us": float(solve.max()),
                    "statuses": statuses,
                    "compiled": shield.compiled,
                    "deferred": shield.deferred,
                    "cpu": cpu_name(),
                }
            )
    return records
