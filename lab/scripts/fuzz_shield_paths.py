"""Extreme inputs through the shield (its C core) and its readable specification (tests.oracle); prints
every disagreement (status, rows, or |da| beyond 1e-12 times the nominal's size - 1e-5 where either answer is
an iterative solver's - or a command outside |a| <= a_max) and the status counts.
Inputs: random safe states, then moved off the route, given speeds beyond v_max or zero, up to 60 random
objects, an object at the UAV, and nominals of the given scales (m/s^2; zero too).

    python lab/scripts/fuzz_shield_paths.py SEED CASES [SCALES]      e.g.  2 6000 0.1,0.3,3.0
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # the repository root, for tests/
from corridor_safe.shields import CBFShield
from tests.oracle import OracleCase, OracleShield
from tests.safety.helpers import random_safe_state

SCALES = [float(x) for x in (sys.argv[3].split(",") if len(sys.argv) > 3 else ["0.1", "0.3", "3.0", "1e6"])]
rng = np.random.default_rng(int(sys.argv[1]) if len(sys.argv) > 1 else 0)
shield, oracle = CBFShield(), OracleShield()
mismatch, statuses = 0, {}
for i in range(int(sys.argv[2]) if len(sys.argv) > 2 else 3000):
    s = random_safe_state(shield, rng, max_objects=int(rng.integers(0, 8)))
    pos, vel = s["pos"].copy(), s["vel"].copy()
    kind = i % 8
    if kind == 1:
        pos = pos + rng.normal(size=3) * rng.choice([0.5, 3.0, 30.0])  # maybe outside the route
    elif kind == 2:
        vel = rng.normal(size=3) * rng.choice([1.0, 5.0])  # beyond v_max
    elif kind == 3:
        vel = np.zeros(3)
    k = int(rng.integers(0, 60)) if kind == 4 else len(s["obj_pos"])
    if kind == 4:
        obj_pos = pos + rng.normal(size=(k, 3)) * rng.choice([0.3, 2.0, 6.0])
        obj_vel = rng.normal(size=(k, 3)) * rng.choice([0.0, 1.0, 3.0])
        coop = rng.uniform(size=k) < 0.5
    else:
        obj_pos, obj_vel, coop = s["obj_pos"], s["obj_vel"], s["coop"]
    if kind == 5 and k:
        obj_pos = obj_pos.copy()
        obj_pos[0] = pos  # an object exactly at the UAV
    mobile = (rng.uniform(size=k) < 0.3) & ~coop
    scale = rng.choice(SCALES)
    a_nom = rng.normal(size=3) * scale
    if kind == 6:
        a_nom = np.zeros(3)
        scale = 0.0
    a = shield.filter(pos, vel, a_nom, s["route"], s["corridor"], obj_pos, obj_vel, coop, mobile)
    case = OracleCase.of(s["route"], s["corridor"], pos, vel, a_nom, obj_pos, obj_vel, coop, mobile)
    b = oracle.filter(case)
    tol = 1e-12 * max(1.0, float(np.abs(a_nom).max()))  # rounding scales with the nominal
    if b.from_solver or a.status in ("solved", "solved_polished"):
        tol = 1e-5  # OSQP's answer moves with rounding-level differences of its rows
    same = (
        a.status == b.status
        and a.rows == b.rows
        and np.max(np.abs(a.accel - b.accel)) <= tol
        and abs(a.slack - b.slack) <= tol
        and np.all(np.isfinite(a.accel))
        and np.linalg.norm(a.accel) <= shield.config.scenario.a_max * (1.0 + 1e-9)
    )
    if not same:
        mismatch += 1
        print("MISMATCH", i, kind, scale, a.rows, b.rows, a.status, b.status, a.accel, b.accel, flush=True)
    statuses[a.status] = statuses.get(a.status, 0) + 1
print("mismatches", mismatch, "statuses", statuses)
