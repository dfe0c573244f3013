"""Benchmarks (``corridor-safe bench sim|shield|act``): throughput and latency figures, never asserted in
tests.

* ``sim`` (:func:`bench_sim`): agent-steps per second of the batched simulator.
* ``shield`` (:func:`bench_shield`): per-UAV shield latency with 0, 6 and 20 sensed objects, per backend.
  Views (one UAV's position, velocity, nominal command and sensed objects; :func:`record_views`) are
  recorded from seeded simulated flights of 36 UAVs with NCFOs under the scripted controller and the
  shield; each view is trimmed to its k nearest sensed objects.  Two times per call: the whole
  public ``CBFShield.filter`` (rows, solve, checks: what a flight loop pays) and the solver alone (the
  closed form included).  Backend labels: ``osqp`` is the default shield (the C core's rows and exact
  closed form for at most three binding rows, then OSQP for what it declines); ``osqp-only`` sends every
  problem the nominal fails to OSQP; the qpsolvers solvers (``daqp``, ``clarabel``) come after the closed
  form.
* ``act`` (:func:`bench_act`): onboard latency of one UAV's control period, one thread; rows (each
  p50/p99/max over ``calls`` timed calls, cycling over recorded views with exactly 0, 6 or 20 sensed
  objects): ``actor`` (``OnnxActor.beta_action`` on the encoded observation, fp32 and int8 files),
  ``shield`` (``CBFShield.filter`` on the actor's nominal command) and ``act`` (the whole
  ``SafePolicy.act``: validate + encode + actor + shield).  Nothing else runs in the process while
  timing; the CPU model and the thread count are recorded.  Needs no torch.
"""

from __future__ import annotations

import gc
import platform
import time

import numpy as np

from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.env import CorridorEnv
from corridor_safe.shields import CBFShield, mobile_flags

from .flight import FlightObservation, encode_flight
from .onnx_actor import OnnxActor
from .policy import SafePolicy

__all__ = [
    "cpu_name",
    "machine_speed",
    "bench_sim",
    "record_views",
    "shield_for",
    "bench_shield",
    "view_observation",
    "bench_act",
]


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_speed() -> dict:
    """Three fixed probes, so latency figures taken on different days (or machines) can be compared: the
    best of 5 runs of a pure-Python loop of 10^6 additions, of one small numpy call (3-vector add), and of
    one small BLAS product (8 x 128 by 128 x 128, float32: the size of the actor's token projections; hosts
    have differed 5x here while the Python loop read the same)."""
    loop, ufunc, matmul = [], [], []
    x = np.ones(3)
    tokens, weights = np.ones((8, 128), np.float32), np.ones((128, 128), np.float32)
    for _ in range(5):
        t0 = time.perf_counter()
        total = 0
        for i in range(1_000_000):
            total += i
        t1 = time.perf_counter()
        for _ in range(10_000):
            np.add(x, x)
        t2 = time.perf_counter()
        for _ in range(2_000):
            np.matmul(tokens, weights)
        t3 = time.perf_counter()
        loop.append(t1 - t0)
        ufunc.append((t2 - t1) / 10_000)
        matmul.append((t3 - t2) / 2_000)
    return {
        "python_loop_1e6_ms": round(1e3 * min(loop), 1),
        "numpy_small_add_us": round(1e6 * min(ufunc), 2),
        "numpy_matmul_8x128x128_us": round(1e6 * min(matmul), 2),
    }


def _check_counts(**counts) -> None:
    """ValueError naming the first argument that is not an integer >= 1."""
    for name, value in counts.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {value!r}")


def bench_sim(
    envs: int = 64,
    uavs: int = 12,
    steps: int = 300,
    seed: int = 0,
    warmup: int = 20,
    path: str = "cttcttc",
    incident_check: str = "in_step",
) -> dict:
    """Agent-steps per second of ``CorridorEnv.step`` (dynamics, in-step incidents, hand-over, rewards and
    the encoded observations it returns) with autoreset, flown by the scripted controller (timed apart).

    An agent-step is one flying UAV advanced by one step; episode regeneration on autoreset is included.
    """
    _check_counts(envs=envs, uavs=uavs, steps=steps)
    env = CorridorEnv(
        num_envs=envs, num_uavs=uavs, patterns=(path,), autoreset=True, incident_check=incident_check
    )
    env.reset(seed=seed)
    controller = ScriptedController()
    for _ in range(warmup):
        env.step(controller(env))
    sim_time = ctrl_time = 0.0
    agent_steps = 0
    for _ in range(steps):
        t0 = time.perf_counter()
        accel = controller(env)
        t1 = time.perf_counter()
        agent_steps += int(env.flying.sum())
        env.step(accel)
        t2 = time.perf_counter()
        ctrl_time += t1 - t0
        sim_time += t2 - t1
    return {
        "bench": "sim",
        "envs": envs,
        "uavs": uavs,
        "path": path,
        "incident_check": incident_check,
        "steps": steps,
        "agent_steps": agent_steps,
        "agent_steps_per_s": agent_steps / sim_time,
        "step_ms": 1e3 * sim_time / steps,
        "controller_agent_steps_per_s": agent_steps / ctrl_time,
        "cpu": cpu_name(),
        "numpy": np.__version__,
    }


def record_views(objects: int, count: int, seed: int = 0, uavs: int = 36, shield=None) -> list[dict]:
    """``count`` single-UAV views with exactly ``objects`` sensed objects (nearest kept), from scripted
    traffic flown under ``shield`` (None: ``CBFShield()``)."""
    views: list[dict] = []
    shield, ctrl = shield or CBFShield(), ScriptedController()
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
            env.step(shield.filter_batch(env.traffic(), a_nom).accel)
    return views


def shield_for(label: str) -> CBFShield:
    """The shield a bench label names (see the module docstring)."""
    return CBFShield(backend=label.removesuffix("-only"), closed_form=not label.endswith("-only"))


def filter_view(shield: CBFShield, view: dict):
    """``shield.filter`` of one recorded view (see :func:`record_views`)."""
    v = view
    return shield.filter(
        v["pos"],
        v["vel"],
        v["a_nom"],
        v["route"],
        v["corridor"],
        v["obj_pos"],
        v["obj_vel"],
        v["coop"],
        v["mobile"],
    )


def bench_shield(
    backends=("osqp", "osqp-only", "daqp", "clarabel"),
    objects=(0, 6, 20),
    count: int = 2000,
    seed: int = 0,
) -> list[dict]:
    """One record per (backend, objects): p50/p99/max of the whole per-UAV ``filter`` call and of the
    solver alone (``solve_*``), in microseconds."""
    _check_counts(count=count)
    records = []
    for k in objects:
        views = record_views(k, count, seed)
        for backend in backends:
            shield = shield_for(backend)
            for v in views[:20]:  # warm-up: solver set-up, caches
                filter_view(shield, v)
            total, solve, statuses = [], [], {}
            for v in views:
                t0 = time.perf_counter()
                r = filter_view(shield, v)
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
                    "samples": len(views),
                    "p50_us": float(np.percentile(total, 50)),
                    "p99_us": float(np.percentile(total, 99)),
                    "max_us": float(total.max()),
                    "solve_p50_us": float(np.percentile(solve, 50)),
                    "solve_p99_us": float(np.percentile(solve, 99)),
                    "solve_max_us": float(solve.max()),
                    "statuses": statuses,
                    "cpu": cpu_name(),
                }
            )
    return records


def view_observation(view: dict) -> FlightObservation:
    """The flight-software view of a recorded shield-bench view."""
    return FlightObservation(
        view["pos"],
        view["vel"],
        view["route"],
        view["corridor"],
        view["obj_pos"],
        view["obj_vel"],
        view["coop"],
    )


def _stats(times_us: list[float]) -> dict:
    t = np.asarray(times_us)
    return {
        "p50_us": float(np.percentile(t, 50)),
        "p99_us": float(np.percentile(t, 99)),
        "max_us": float(t.max()),
        "mean_us": float(t.mean()),
    }


def _timed(fn, items, calls: int, warmup: int = 50) -> list[float]:
    for i in range(warmup):
        fn(items[i % len(items)])
    out = []
    gc.disable()  # a collection inside a timed call is real but not the code under test; counted apart
    try:
        for i in range(calls):
            item = items[i % len(items)]
            t0 = time.perf_counter()
            fn(item)
            out.append((time.perf_counter() - t0) * 1e6)
    finally:
        gc.enable()
    return out


def bench_act(
    models: dict[str, str],
    objects=(0, 6, 20),
    calls: int = 10_000,
    views: int = 1000,
    threads: int = 1,
    seed: int = 0,
) -> list[dict]:
    """One record per (target, precision, objects); ``models`` maps a precision label ("fp32", "int8") to
    an ONNX file."""
    _check_counts(calls=calls, views=views, threads=threads)
    if not models:
        raise ValueError("models must name at least one ONNX file")
    actors = {label: OnnxActor(path, threads=threads) for label, path in models.items()}
    records = []
    for k in objects:
        sample = record_views(k, views, seed)
        observations = [view_observation(v) for v in sample]
        base = {
            "objects": k,
            "calls": calls,
            "distinct_views": len(sample),
            "threads": threads,
            "cpu": cpu_name(),
        }
        for label, actor in actors.items():
            encoded = [encode_flight(o, actor.object_capacity) for o in observations]
            records.append(
                {
                    "target": "actor",
                    "precision": label,
                    "model": str(actor.path),
                    **_stats(_timed(actor.beta_action, encoded, calls)),
                    **base,
                }
            )
        shield = CBFShield()
        policy = SafePolicy(next(iter(actors.values())), shield)
        nominals = [policy.act(o).nominal for o in observations]
        items = list(zip(observations, nominals))

        def shield_call(item, shield=shield):
            o, a = item
            shield.filter(
                o.position,
                o.velocity,
                a,
                o.route,
                o.corridor_index,
                o.objects_position,
                o.objects_velocity,
                o.objects_cooperative,
                mobile_flags(o.objects_velocity, o.objects_cooperative),
            )

        records.append(
            {
                "target": "shield",
                "precision": "-",
                "model": "-",
                **_stats(_timed(shield_call, items, calls)),
                **base,
            }
        )
        for label, actor in actors.items():
            policy = SafePolicy(actor, CBFShield())
            records.append(
                {
                    "target": "act",
                    "precision": label,
                    "model": str(actor.path),
                    **_stats(_timed(policy.act, observations, calls)),
                    **base,
                }
            )
    return records
