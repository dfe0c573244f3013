"""The braking-path safe set (the shield's default), specified with geometry independent of the C core.

A candidate acceleration a is safe from (p, v) when the path "one step at a, then the backup law each step
until rest" keeps, at every time: the centre inside the route with the body and the wall margin clear of
the wall, D = 0.45 m from every static object (and at rest), D from every cooperative UAV's own path (its
committed step or its backup, then its backup to rest), and within R_s - sensing_margin - D of p.  Here
the paths are integrated with ``core.kinematics.integrate`` and sampled 50 times per step, and the route
test is the simulator's own rule (``core.geometry.route_membership``, the tube walls moved in by the
clearance): each step's samples inside the current corridor or the two after it, the corridor index
handed over after each step as the simulator hands it over, until the UAV arrives.
"""

from __future__ import annotations

import numpy as np
import pytest

from corridor_safe import CorridorEnv
from corridor_safe.core.controllers import FullThrustController, RandomController, ScriptedController
from corridor_safe.core.env import BREACHED, COLLIDED_NCFO, COLLIDED_UAV
from corridor_safe.core.geometry import Route, RouteArrays, route_membership
from corridor_safe.core.kinematics import clip_norm, integrate, motion_rows, positions_in_step, time_powers
from corridor_safe.runtime.evaluation import evaluate_setting
from corridor_safe.shields import CBFShield
from corridor_safe.shields.cbf import _route_of

SHIELD = CBFShield()
CFG = SHIELD.config
S = CFG.scenario
D = CFG.collision_distance  # 0.45 m
CLEARANCE = S.body_radius + CFG.wall_margin  # 0.3 m
REACH = S.sensing_radius - CFG.sensing_margin - D  # 5.45 m
SUB = 50  # samples per step
TAUS = np.linspace(0.0, 1.0, SUB + 1)
PATTERNS = ("cttcttc", "ttctt", "ttttcttttc")
TOL = 1e-9
NO_OBJECTS = (np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool), np.zeros(0, bool))


# --------------------------------------------------------------------------- independent geometry
def packed(route: Route) -> np.ndarray:
    return _route_of(RouteArrays.stack([route]), 0)


def simulate(rp, pos, vel, first, motions=None):
    """The path from (pos, vel): one step at ``first``, then ``backup`` each step until rest.

    Returns (samples (steps * SUB + 1, 3) at times k + j / SUB, steps), or None when not at rest after 64
    steps; appends each step's motion rows (3, 3) to ``motions`` when given."""
    p, v, a = np.asarray(pos, float), np.asarray(vel, float), np.asarray(first, float)
    pieces = []
    for k in range(64):
        if k > 0:
            a = np.array(SHIELD._core.backup(rp, tuple(p), tuple(v)))
        p1, v1, a_eff = integrate(p, v, a, S)
        pieces.append(positions_in_step(p, v, a_eff, TAUS, S.dt)[:-1])
        if motions is not None:
            motions.append(motion_rows(p, v, a_eff))
        p, v = p1, v1
        if v @ v <= 1e-24:
            return np.vstack(pieces + [p[None]]), k + 1
    return None


def simulator_breaches(route: Route, corridor: int, motions: list, clearance: float = CLEARANCE) -> int:
    """In-step samples (50 a step) the simulator would count as breaches of a body kept ``clearance`` from
    the walls: route_membership on the walls moved in by it, step by step from ``corridor``, the index
    handed over after each step as the simulator does, until the UAV arrives."""
    arrays = RouteArrays.stack([route])
    arrays.tube_radius = arrays.tube_radius - clearance
    k, bad = corridor, 0
    for rows in motions:
        inside, arrived, passed = route_membership(
            arrays, np.zeros(1, np.int64), np.array([k]), rows[None], time_powers(TAUS[1:], S.dt)
        )
        arrive_at = int(np.argmax(arrived[0])) if arrived[0].any() else len(TAUS) - 1
        bad += int((~inside[0] & ~arrived[0])[:arrive_at].sum())
        k += int(passed[0])
        if arrived[0].any() or k >= len(route):
            break
    return bad


def padded(samples, n):
    """Samples extended at their rest point to n samples."""
    return np.vstack([samples, np.repeat(samples[-1:], n - len(samples), axis=0)])


def path_violations(route, corridor, pos, vel, a, obj_pos, obj_vel, coop, mobile, committed, with_mobile):
    """What the path of candidate ``a`` violates (list of strings; empty: the path is safe)."""
    rp = packed(route)
    problems = []
    if np.linalg.norm(a) > S.a_max + TOL or np.linalg.norm(vel + a * S.dt) > S.v_max + TOL:
        problems.append("outside the acceleration or speed ball")
    motions = []
    mine = simulate(rp, pos, vel, a, motions)
    if mine is None:
        return problems + ["not at rest after 64 steps"]
    samples, steps = mine
    far = np.linalg.norm(samples - pos, axis=1).max()
    if far > REACH + TOL:
        problems.append(f"path reaches {far:.4f} m from the start > {REACH} m")
    bad = simulator_breaches(route, corridor, motions)
    if bad:
        problems.append(f"{bad} samples outside the route or nearer the wall than {CLEARANCE} m")
    times = np.arange(len(samples)) / SUB
    for o in range(len(obj_pos)):
        if coop[o]:
            c = None if committed is None else committed[o]
            first = (
                c
                if c is not None and np.all(np.isfinite(c))
                else SHIELD._core.backup(rp, tuple(obj_pos[o]), tuple(obj_vel[o]))
            )
            theirs = simulate(rp, obj_pos[o], obj_vel[o], np.asarray(first, float))
            if theirs is None:
                problems.append(f"cooperative {o} not at rest")
                continue
            n = max(len(samples), len(theirs[0]))
            d = np.linalg.norm(padded(samples, n) - padded(theirs[0], n), axis=1).min()
        elif mobile[o]:
            if not with_mobile:
                continue
            d = np.linalg.norm(samples - (obj_pos[o] + times[:, None] * obj_vel[o]), axis=1).min()
        else:
            d = np.linalg.norm(samples - obj_pos[o], axis=1).min()
        if d < D - TOL:
            problems.append(
                f"object {o} ({'coop' if coop[o] else 'mobile' if mobile[o] else 'static'}) at {d:.4f} m < D"
            )
    return problems


# --------------------------------------------------------------------------- random cases
def random_state(rng, kinds=("static", "coop", "mobile"), max_objects=3):
    route = Route.generate(PATTERNS[rng.integers(len(PATTERNS))], float(rng.choice([0.1, 1.0])), rng)
    k = int(rng.integers(len(route)))
    c = route[k]
    point, tangent = c.point_at(rng.uniform(0.0, c.centerline_length))
    offset = rng.normal(size=3)
    offset -= tangent * (offset @ tangent)
    offset *= rng.uniform(0.0, 1.75) / max(np.linalg.norm(offset), 1e-9)
    pos = point + offset
    direction = tangent + rng.normal(scale=rng.choice([0.1, 0.5, 2.0]), size=3)
    vel = direction / np.linalg.norm(direction) * rng.uniform(0.0, S.v_max)
    n = int(rng.integers(0, max_objects + 1))
    obj_pos, obj_vel, coop, mobile, committed = [], [], [], [], []
    for _ in range(n):
        kind = kinds[rng.integers(len(kinds))]
        q = pos + rng.normal(size=3) * rng.uniform(0.5, 3.0)
        u, cm = np.zeros(3), np.full(3, np.nan)
        if kind == "coop":
            u = (tangent + rng.normal(scale=0.5, size=3)) * rng.uniform(0.0, S.v_max)
            u = clip_norm(u, S.v_max)
            if rng.uniform() < 0.6:
                cm = clip_norm(rng.normal(size=3), S.a_max * rng.uniform())
                cm = (clip_norm(u + cm * S.dt, S.v_max) - u) / S.dt
        elif kind == "mobile":
            u = rng.normal(size=3)
            u *= rng.uniform(0.5, 2.0) / np.linalg.norm(u)
        obj_pos.append(q)
        obj_vel.append(u)
        coop.append(kind == "coop")
        mobile.append(kind == "mobile")
        committed.append(cm)
    return dict(
        route=route,
        corridor=k,
        pos=pos,
        vel=vel,
        obj_pos=np.array(obj_pos).reshape(-1, 3),
        obj_vel=np.array(obj_vel).reshape(-1, 3),
        coop=np.array(coop, bool),
        mobile=np.array(mobile, bool),
        committed=np.array(committed).reshape(-1, 3) if rng.uniform() < 0.7 else None,
    )


def core_path_safe(st, a, with_mobile, pos=None, vel=None, corridor=None):
    committed = None if st["committed"] is None else np.ascontiguousarray(st["committed"])
    return SHIELD._core.path_safe(
        packed(st["route"]),
        st["corridor"] if corridor is None else corridor,
        np.ascontiguousarray(st["pos"] if pos is None else pos, dtype=float),
        np.ascontiguousarray(st["vel"] if vel is None else vel, dtype=float),
        np.ascontiguousarray(a, dtype=float),
        np.ascontiguousarray(st["obj_pos"]),
        np.ascontiguousarray(st["obj_vel"]),
        np.ascontiguousarray(st["coop"]),
        np.ascontiguousarray(st["mobile"]),
        committed,
        bool(with_mobile),
    )


def backup_of(route, pos, vel):
    return np.array(SHIELD._core.backup(packed(route), tuple(pos), tuple(vel)))


def candidate(st, rng):
    """A candidate acceleration: random in (a little beyond) the a_max ball, the backup, or a blend."""
    brake = backup_of(st["route"], st["pos"], st["vel"])
    r = rng.normal(size=3)
    r *= S.a_max * rng.uniform(0.0, 1.05) / np.linalg.norm(r)
    kind = rng.integers(3)
    if kind == 0:
        return r
    if kind == 1:
        return brake
    return brake + rng.uniform(0.0, 0.5) * (r - brake)


# --------------------------------------------------------------------------- 1. soundness
def test_a_path_the_core_calls_safe_is_safe_sample_by_sample():
    """Whenever path_safe(a) says 1, the simulated path (step at a, backup to rest, 50 samples a step)
    keeps every sample inside the route with the body clear, D from static objects (also at rest), D from
    every cooperative UAV's own path, D from moving objects when they count, within the sensing reach."""
    rng = np.random.default_rng(20240601)
    passed, failures = 0, []
    for case in range(1500):
        st = random_state(rng)
        with_mobile = bool(rng.integers(2))
        for _ in range(3):
            a = candidate(st, rng)
            if not core_path_safe(st, a, with_mobile):
                continue
            passed += 1
            problems = path_violations(
                st["route"],
                st["corridor"],
                st["pos"],
                st["vel"],
                a,
                st["obj_pos"],
                st["obj_vel"],
                st["coop"],
                st["mobile"],
                st["committed"],
                with_mobile,
            )
            if problems:
                failures.append((case, a.tolist(), problems))
    assert passed >= 500, passed
    assert not failures, (len(failures), failures[:5])


# --------------------------------------------------------------------------- 2. invariance
def next_corridor(route, corridor, pos, vel, a_eff):
    """The simulator's hand-over rule for one step (None once arrived)."""
    ra = RouteArrays.stack([route])
    motion = motion_rows(pos, vel, a_eff)[None]
    _, _, passed = route_membership(
        ra, np.zeros(1, np.int64), np.array([corridor]), motion, time_powers(TAUS[1:], S.dt)
    )
    k = corridor + int(passed[0])
    return None if k >= len(route) else k


@pytest.mark.parametrize("with_neighbour", [False, True], ids=["static_objects", "cooperative_neighbour"])
def test_flying_the_backup_keeps_the_backup_path_safe(with_neighbour):
    """Tail property: from a state whose backup path is safe, one step of the backup (and of the
    neighbour's backup) reaches a state whose backup path is safe again."""
    rng = np.random.default_rng(7 + with_neighbour)
    kinds = ("static", "coop") if with_neighbour else ("static",)
    safe, failures = 0, []
    for case in range(1200):
        st = random_state(rng, kinds=kinds)
        st["committed"] = None
        route, k = st["route"], st["corridor"]
        brake = backup_of(route, st["pos"], st["vel"])
        if not core_path_safe(st, brake, False):
            continue
        safe += 1
        p1, v1, a_eff = integrate(st["pos"], st["vel"], brake, S)
        k1 = next_corridor(route, k, st["pos"], st["vel"], a_eff)
        if k1 is None:
            continue
        q1, u1 = st["obj_pos"].copy(), st["obj_vel"].copy()
        for o in np.flatnonzero(st["coop"]):
            q1[o], u1[o], _ = integrate(q1[o], u1[o], backup_of(route, q1[o], u1[o]), S)
        nxt = dict(st, obj_pos=q1, obj_vel=u1)
        if not core_path_safe(nxt, backup_of(route, p1, v1), False, pos=p1, vel=v1, corridor=k1):
            failures.append(
                dict(
                    case=case,
                    pos=st["pos"].tolist(),
                    vel=st["vel"].tolist(),
                    corridor=k,
                    route=route.pattern,
                    objects=st["obj_pos"].tolist(),
                    coop=st["coop"].tolist(),
                )
            )
    assert safe >= 300, safe
    assert not failures, (len(failures), failures[:3])


# --------------------------------------------------------------------------- 3. the filter
BACKUPS_AND_ESCAPES = ("backup_braking", "backup_emergency", "recovery", "relaxed")


def filter_cases(n=1500, seed=99):
    """(state, nominal, result) of the filter on random cases."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        st = random_state(rng)
        a_nom = rng.normal(size=3)
        a_nom *= S.a_max * rng.uniform(0.0, 1.5) / np.linalg.norm(a_nom)
        if rng.uniform() < 0.3:
            a_nom = backup_of(st["route"], st["pos"], st["vel"]) + 0.05 * a_nom
        res = SHIELD.filter(
            st["pos"],
            st["vel"],
            a_nom,
            st["route"],
            st["corridor"],
            st["obj_pos"],
            st["obj_vel"],
            st["coop"],
            st["mobile"],
            st["committed"],
        )
        yield st, a_nom, res


def test_the_filter_flies_a_step_whose_path_is_safe_unless_it_reports_a_backup_or_an_escape():
    """The flown step of every answer but backup_braking / backup_emergency / recovery / relaxed passes
    path_safe; backup_braking comes with state_safe True and a safe backup path; "nominal" returns the
    nominal unchanged."""
    counts, failures = {}, []
    for case, (st, a_nom, res) in enumerate(filter_cases()):
        counts[res.status] = counts.get(res.status, 0) + 1
        flown = integrate(st["pos"], st["vel"], clip_norm(res.accel, S.a_max), S)[2]
        problems = []
        if res.status == "nominal" and not np.array_equal(res.accel, a_nom):
            problems.append("nominal status with a changed command")
        if res.status not in BACKUPS_AND_ESCAPES and not core_path_safe(st, flown, False):
            problems.append("flown step fails path_safe")
        if res.status == "backup_braking" and not (
            res.state_safe and core_path_safe(st, backup_of(st["route"], st["pos"], st["vel"]), False)
        ):
            problems.append("backup_braking from a state whose backup path is not safe")
        if problems:
            failures.append((case, res.status, problems))
    assert counts.get("nominal", 0) >= 100 and counts.get("blended", 0) >= 100, counts
    assert not failures, (len(failures), failures[:5], counts)


# --------------------------------------------------------------------------- 4. traffic
@pytest.mark.parametrize(
    "uavs, controller",
    [
        (12, ScriptedController()),
        (36, ScriptedController()),
        (12, RandomController(seed=3)),
        (12, FullThrustController()),
    ],
    ids=["scripted_12", "scripted_36", "random_12", "full_thrust_12"],
)
def test_batched_traffic_has_no_collision_breach_or_body_breach(uavs, controller):
    env = CorridorEnv(num_envs=4, num_uavs=uavs, patterns=PATTERNS, static_ncfos=4, mobile_ncfos=0)
    env.reset(seed=uavs + 5)
    shield = CBFShield()
    incidents = {"uav": 0, "ncfo": 0, "breach": 0, "body": 0}
    for _ in range(300):
        if not env.flying.any():
            break
        r = env.step(shield.filter_batch(env.traffic(), controller(env)).accel)
        incidents["uav"] += int((r.event == COLLIDED_UAV).sum())
        incidents["ncfo"] += int((r.event == COLLIDED_NCFO).sum())
        incidents["breach"] += int((r.event == BREACHED).sum())
        incidents["body"] += int(r.body_breached.sum())
    assert incidents == {"uav": 0, "ncfo": 0, "breach": 0, "body": 0}


# --------------------------------------------------------------------------- 5. reproducibility
def _record(shield, batch, seed=5):
    rec = evaluate_setting(ScriptedController, "cttcttc", 8, 4, seed, batch=batch, shield=shield)
    rec.pop("shield_solve_us_mean")  # wall-clock time, not a result
    return rec


def test_an_episode_is_the_same_whatever_was_flown_before_and_whatever_the_batch():
    used = CBFShield()
    _record(used, 2, seed=11)  # another setting first
    reference = _record(CBFShield(), 4)
    for batch in (1, 2, 4):
        assert _record(used, batch) == reference, batch


def test_nominal_means_the_nominal_unchanged_and_only_an_escape_also_keeps_it():
    """ "nominal" returns the nominal unchanged; the only other status that may return it unchanged is
    "relaxed" (the state is outside the safe set and the nominal is the escape that keeps the wall no
    nearer and every object clear)."""
    mismatched = [
        (case, res.status)
        for case, (_, a_nom, res) in enumerate(filter_cases())
        if (res.status == "nominal" and not np.array_equal(res.accel, a_nom))
        or (res.status not in ("nominal", "relaxed") and np.array_equal(res.accel, a_nom))
    ]
    assert not mismatched, (len(mismatched), mismatched[:5])
