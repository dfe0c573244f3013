"""Benchmarks (``corridor-safe bench ...``): throughput and latency figures, never asserted in tests."""

from __future__ import annotations

import platform
import time

import numpy as np

from corridor_safe.core.controllers import ScriptedController
from corridor_safe.core.env import CorridorEnv

__all__ = ["cpu_name", "machine_speed", "bench_sim"]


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
