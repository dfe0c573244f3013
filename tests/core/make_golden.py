"""Golden vectors of the C shield core: the linear-braking safe set generated from the readable
specification (tests.oracle), and the braking-path safe set recorded from the current core.

Run from the repository root:  ``python -m tests.core.make_golden`` writes tests/core/golden_cases.txt;
``python -m tests.core.make_golden --check`` regenerates it in memory and says whether the committed file
is current (exit status 1 when it is not).

The file (whitespace-separated tokens, read with fscanf; every number printed so that it reads back as
the same double, NaN as ``nan``; lines starting with ``#`` only at the top):

    corridor_shield_golden 2
    settings S
      S times:
        the 26 fields of cs_settings in declaration order (dt a_max v_max collision_distance
          sensing_radius tube_radius wall_margin collision_margin sensing_guarantee sensing_margin
          accel_faces tube_facets ring_facet_deg slack_weight accept_tol geometry_tol max_candidate_rows
          initial_pool_rows search_steps closed_form_tol in_step_samples safe_set body_radius path_spacing
          blend_steps backup_turn_share)
        derived n_accel accel_offset v_cap kappa t_stop row_distance tube_inner_radius
        n_accel lines: a unit normal of the acceleration polytope (x y z), in row order
    routes R
      R times:
        route n_corridors
        n_corridors lines: kind origin(3) rotation(9, row-major, columns = local axes) length
          major_radius angle tube_radius end_center(3)            (the fields of cs_corridor)
    cases N
      N times:
        case NAME SETTINGS ROUTE CORRIDOR                          (0-based indices)
        pos(3) vel(3) accel_nominal(3)
        objects K COMMITTED                                        (COMMITTED 0: cs_objects.committed NULL)
        K lines: pos(3) vel(3) cooperative mobile [committed(3) when COMMITTED is 1; NaN: not decided]
        expect OUTCOME STATUS INSIDE STATE_SAFE ROWS ax ay az sigma
        linear-braking settings (safe_set 0): ROWS - n_accel lines (none for recovery): g(3) h soft is_object
        braking-path settings (safe_set 1): one line
          path flown(3) BLEND PATH_SAFE_NOMINAL PATH_SAFE_NOMINAL_STATIC PATH_SAFE_FLOWN backup(3)

Linear braking (blocks 0-3, safe_set 0, generated from tests.oracle).  OUTCOME is what cs_filter (with the
closed form) answers: nominal, closed_form, recovery, needs_solver or closed_form_rejected; the command
(ax ay az sigma) is given for the first three (zeros otherwise).  STATUS is the full decision order's status
(the Python shield's, e.g. "solved" or "backup_braking" after a solver), for reading only.  INSIDE is
cs_inside_route of pos, STATE_SAFE cs_state_safe.  ROWS counts every row of the problem; the first n_accel
are the acceleration polytope (the settings' normals with bound accel_offset - 2 accept_tol), the rows
listed follow them (the speed row when present, then the corridor and object rows), with the tightened h.
Units: m, s, m/s, m/s^2, rad; global frame.  Cases: three route patterns (cttcttc, ttctt, cttcttcttc) and
four settings blocks (default, tube_facets=129, accel_faces=26, and wider margins without the sensing
guarantee); 0, 6 and 20 sensed objects; states near tori, at and beyond the final end plane, outside the
route; objects on the UAV, on its stop segment, coincident, cooperative and mobile.  A drawn state whose
decisions sit on a rounding tie (a row at its pruning threshold, the nominal on a row) is skipped, so that a
correct core cannot disagree with the file.

Braking path (the last block: ShieldConfig(), safe_set 1).  These cases are NOT from tests.oracle: they are
regression vectors recorded from the current core through its Python binding, so that a C-only build
(golden_test.c, no Python) proves it computes what the core computed here.  OUTCOME: nominal, blended,
braking, braking_unsafe, recovering or recovery; the command (ax ay az sigma) is checked for every outcome;
ROWS is 0.  flown is cs_result.flown (the step the dynamics fly, what the UAV commits to); BLEND is
cs_result.blend for blended, braking and braking_unsafe, NaN for the outcomes the header defines none for
(both as the binding returns them); PATH_SAFE_NOMINAL(_STATIC) is cs_path_safe of the nominal with_mobile
1 (0), PATH_SAFE_FLOWN cs_path_safe of flown with_mobile 0; backup is cs_backup(pos, vel); STATE_SAFE is
cs_state_safe (the braking path's: cs_path_safe of cs_backup without moving objects, the committed commands
included).
Cases: UAVs of simulated traffic (CorridorEnv with static and mobile NCFOs, the scripted and the random
controller, flown through the shield; cooperative objects carry the committed steps of the UAVs before them,
NaN for the later ones), and drawn states on the golden routes: random with 0, 6 and 20 objects, near the
wall, in tori, about the start plane, toward and past the final end plane, at rest, at v_max, objects on the
braking path, a nominal with a NaN or infinity; committed commands none (NULL), not decided, the object's
backup, inside and beyond the a_max ball; then states sought until each outcome has OUTCOME_MINIMUM cases.
A state whose decisions change when pos moves by 1e-9 m (a rounding tie), or whose braking command is not
cs_backup (against the header), is skipped.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
from pathlib import Path

import numpy as np

from corridor_safe.core.controllers import RandomController, ScriptedController
from corridor_safe.core.env import CorridorEnv
from corridor_safe.core.geometry import GEOMETRY_TOL, PARAM_END, TORUS, Route, RouteArrays
from corridor_safe.shields import CBFShield, ShieldConfig, _core, mobile_flags
from corridor_safe.shields.cbf import _BRAKING_PATH_OUTCOMES, _route_of
from corridor_safe.shields.constraints import SAFE_SETS
from tests.oracle import OracleCase, OracleShield, corridor_rows, object_rows, solve_closed_form
from tests.oracle.qp import CLOSED_FORM_TOL, INITIAL_POOL_ROWS, MAX_CANDIDATE_ROWS, SEARCH_STEPS
from tests.oracle.shield import IN_STEP_SAMPLES

GOLDEN_PATH = Path(__file__).with_name("golden_cases.txt")
FORMAT_VERSION = 2
PATTERNS = ("cttcttc", "ttctt", "cttcttcttc")
LINEAR = "linear_braking"
SETTINGS = (  # the linear-braking blocks, answered by tests.oracle
    ShieldConfig(safe_set=LINEAR),
    ShieldConfig(safe_set=LINEAR, tube_facets=129),
    ShieldConfig(safe_set=LINEAR, accel_faces=26),
    ShieldConfig(
        safe_set=LINEAR, sensing_guarantee=False, wall_margin=0.2, collision_margin=0.1, ring_facet_deg=5.0
    ),
)
TIE = 1e-9  # decisions closer than this to their threshold are not golden material
# Cases per settings block: the default block gets the most.
DRAWS = {0: {0: 36, 6: 16, 20: 6}, 1: {0: 5, 6: 2, 20: 1}, 2: {0: 16, 6: 8, 20: 3}, 3: {0: 8, 6: 4, 20: 1}}
SPECIAL_PER_BLOCK = {0: 3, 1: 1, 2: 1, 3: 1}  # of each special kind (end, beyond, outside, torus, edge)
# Outcomes sought beyond the random draws (cases per block of each), and how their states are drawn.
CROWDED = dict(n_objects=6, radius_range=(1.2, 1.9), distances=(0.6, 3.0))
SOUGHT = {"nominal": dict(n_objects=6), "needs_solver": CROWDED, "closed_form_rejected": CROWDED}
SOUGHT_PER_BLOCK = {0: 3, 1: 1, 2: 2, 3: 1}
SOUGHT_ATTEMPTS = 400
MAX_ROWS = {1: 70}  # the 129-facet block keeps to problems of at most this many rows (the file's size)


def number(x) -> str:
    """The shortest decimal that reads back as the same double."""
    return repr(float(x))


def numbers(values) -> str:
    return " ".join(number(v) for v in np.ravel(values))


def settings_fields(config: ShieldConfig) -> list:
    """The cs_settings fields of a ShieldConfig, in declaration order."""
    s = config.scenario
    return [
        s.dt,
        s.a_max,
        s.v_max,
        s.collision_distance,
        s.sensing_radius,
        s.tube_radius,
        config.wall_margin,
        config.collision_margin,
        int(config.sensing_guarantee),
        config.sensing_margin,
        config.accel_faces,
        config.tube_facets,
        config.ring_facet_deg,
        config.slack_weight,
        config.accept_tol,
        GEOMETRY_TOL,
        MAX_CANDIDATE_ROWS,
        INITIAL_POOL_ROWS,
        SEARCH_STEPS,
        CLOSED_FORM_TOL,
        IN_STEP_SAMPLES,
        SAFE_SETS.index(config.safe_set),
        s.body_radius,
        config.path_spacing,
        config.blend_steps,
        config.backup_turn_share,
    ]


def settings_text(config: ShieldConfig) -> list[str]:
    fields = " ".join(str(v) if isinstance(v, int) else number(v) for v in settings_fields(config))
    derived = [
        config.accel_offset,
        config.v_cap,
        config.kappa,
        config.t_stop,
        config.collision_distance,
        config.tube_inner_radius,
    ]
    return [fields, f"derived {len(config.accel_normals)} {numbers(derived)}"] + [
        numbers(n) for n in config.accel_normals
    ]


def route_text(route: Route) -> list[str]:
    ra = RouteArrays.stack([route])
    lines = [f"route {len(route)}"]
    for k in range(len(route)):
        values = [
            *ra.origin[0, k],
            *ra.rotation[0, k].ravel(),
            ra.length[0, k],
            ra.major_radius[0, k],
            ra.angle[0, k],
            ra.tube_radius[0, k],
            *ra.params[0, k, PARAM_END],
        ]
        lines.append(f"{int(ra.kind[0, k])} {numbers(values)}")
    return lines


@dataclasses.dataclass
class Expected:
    """The golden answer of one case (see the file format above)."""

    outcome: str
    status: str
    inside: bool
    state_safe: bool
    rows: int
    command: np.ndarray  # (4,): a, sigma
    g: np.ndarray
    h: np.ndarray
    soft: np.ndarray
    is_object: np.ndarray


def expected(oracle: OracleShield, case: OracleCase) -> Expected | None:
    """What cs_filter answers for ``case`` by the oracle, or None on a rounding tie."""
    c = oracle.config
    inside = bool(oracle.inside_route(case.pos[None], case.route, case.corridor)[0])
    status = oracle.filter(case).status
    state_safe = oracle.state_is_safe(case)
    none = np.zeros((0, 3)), np.zeros(0), np.zeros(0, bool), np.zeros(0, bool)
    if not inside:
        command = np.append(oracle.recovery(case), 0.0)
        return Expected("recovery", status, inside, state_safe, 0, command, *none)
    problem = oracle.build_problem(case)
    qp = problem.qp
    if _on_a_tie(oracle, case, qp):
        return None
    n = len(c.accel_normals)
    rows = (qp.g[n:], qp.h[n:], qp.soft[n:], problem.is_object[n:])
    if qp.violation(case.accel_nominal) <= 0.0:
        return Expected(
            "nominal", status, inside, state_safe, len(qp.h), np.append(case.accel_nominal, 0.0), *rows
        )
    solution = solve_closed_form(qp)
    if solution is None:
        return Expected("needs_solver", status, inside, state_safe, len(qp.h), np.zeros(4), *rows)
    if not oracle.recheck(case, solution.a):
        return Expected("closed_form_rejected", status, inside, state_safe, len(qp.h), np.zeros(4), *rows)
    command = np.append(solution.a, solution.sigma)
    return Expected("closed_form", status, inside, state_safe, len(qp.h), command, *rows)


def _on_a_tie(oracle: OracleShield, case: OracleCase, qp) -> bool:
    """A raw row within TIE (per unit of |g|) of its pruning threshold |g| a_max = h, or the nominal
    within TIE of a pruned row: decisions that rounding alone could flip."""
    c = oracle.config
    g, h = corridor_rows(case.pos, case.vel, oracle.shapes(case.route), case.corridor, c)
    if len(case.obj_pos):
        g_obj, h_obj, _ = object_rows(
            case.pos, case.vel, case.obj_pos, case.obj_vel, case.cooperative, case.mobile, c
        )
        g, h = np.concatenate([g, g_obj]), np.concatenate([h, h_obj])
    norms = np.linalg.norm(g, axis=1)
    if np.any(np.abs(norms * c.scenario.a_max - h) <= TIE * norms):
        return True
    residual = qp.g @ case.accel_nominal - qp.h
    return bool(np.any(np.abs(residual) <= TIE))


def case_text(name: str, block: int, route_index: int, case: OracleCase, result: Expected) -> list[str]:
    lines = [
        f"case {name} {block} {route_index} {case.corridor}",
        f"{numbers(case.pos)} {numbers(case.vel)} {numbers(case.accel_nominal)}",
        f"objects {len(case.obj_pos)} 0",
    ]
    for p, v, coop, mob in zip(case.obj_pos, case.obj_vel, case.cooperative, case.mobile):
        lines.append(f"{numbers(p)} {numbers(v)} {int(coop)} {int(mob)}")
    lines.append(
        f"expect {result.outcome} {result.status} {int(result.inside)} {int(result.state_safe)} "
        f"{result.rows} {numbers(result.command)}"
    )
    for g, h, soft, obj in zip(result.g, result.h, result.soft, result.is_object):
        lines.append(f"{numbers(g)} {number(h)} {int(soft)} {int(obj)}")
    return lines


# --------------------------------------------------------------------------- drawing states
class Draw:
    """Random states on the golden routes (seeded, so the file is reproducible)."""

    def __init__(self, config: ShieldConfig, routes: list[Route], rng: np.random.Generator):
        self.config, self.routes, self.rng = config, routes, rng

    def route(self) -> int:
        return int(self.rng.integers(len(self.routes)))

    def on_centerline(self, r: int, k: int, s: float, radius: float):
        """A point at arc length s of corridor k, ``radius`` m off the centre line; and the tangent."""
        point, tangent = self.routes[r][k].point_at(s)
        offset = self.rng.normal(size=3)
        offset -= tangent * (offset @ tangent)
        return point + offset * radius / np.linalg.norm(offset), tangent

    def velocity(self, tangent: np.ndarray) -> np.ndarray:
        direction = tangent + self.rng.normal(scale=self.rng.choice([0.1, 0.5, 2.0]), size=3)
        speed = self.rng.uniform(0.0, 1.1 * self.config.v_cap)  # at times above v_cap: the speed row's floor
        return direction / np.linalg.norm(direction) * speed

    def nominal(self, pos, tangent, centre, obj_pos) -> np.ndarray:
        a_max = self.config.scenario.a_max
        kind = self.rng.integers(5)
        if kind == 0:
            v = self.rng.normal(size=3)
            return v / np.linalg.norm(v) * a_max * self.rng.uniform(0.0, 1.5)
        if kind == 1:  # outward, toward the wall
            d = pos - centre + 1e-3 * self.rng.normal(size=3)
            return d / np.linalg.norm(d) * a_max
        if kind == 2 and len(obj_pos):
            d = obj_pos[0] - pos
            return d / max(np.linalg.norm(d), 1e-9) * a_max
        return tangent * a_max * (1.0 if kind == 3 else -1.0)

    def objects(self, pos, vel, tangent, count: int, distances=(0.8, 5.5)):
        """``count`` objects at ``distances`` (m) from pos: cooperative UAVs, static and mobile objects."""
        rng = self.rng
        direction = rng.normal(size=(count, 3))
        direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        obj_pos = pos + direction * rng.uniform(*distances, size=(count, 1))
        kind = rng.integers(3, size=count)  # 0 static, 1 cooperative, 2 mobile
        obj_vel = np.zeros((count, 3))
        for i in np.flatnonzero(kind == 1):
            obj_vel[i] = self.velocity(tangent)
        for i in np.flatnonzero(kind == 2):
            obj_vel[i] = rng.normal(size=3) * rng.uniform(0.5, 2.0)
        cooperative = kind == 1
        return obj_pos, obj_vel, cooperative, mobile_flags(obj_vel, cooperative)

    def state(self, n_objects: int, r=None, k=None, radius_range=(0.0, 1.9), distances=(0.8, 5.5)):
        """A random state ``radius_range`` m off the centre line of corridor k of route r (random when
        None), with ``n_objects`` objects at ``distances`` m."""
        r = self.route() if r is None else r
        route = self.routes[r]
        k = int(self.rng.integers(len(route))) if k is None else k
        s = self.rng.uniform(0.0, route[k].centerline_length)
        pos, tangent = self.on_centerline(r, k, s, self.rng.uniform(*radius_range))
        vel = self.velocity(tangent)
        obj = self.objects(pos, vel, tangent, n_objects, distances)
        centre = route[k].point_at(s)[0]
        a_nom = self.nominal(pos, tangent, centre, obj[0])
        return r, OracleCase.of(route, k, pos, vel, a_nom, *obj)

    def special(self, kind: str):
        """A state of one edge kind (see the module docstring)."""
        rng = self.rng
        if kind == "end":  # in the last corridor, flying toward its end plane
            r = self.route()
            route = self.routes[r]
            k = len(route) - 1
            s = route[k].centerline_length - rng.uniform(0.0, 2.0)
            pos, tangent = self.on_centerline(r, k, s, rng.uniform(0.0, 1.5))
            vel = tangent * rng.uniform(0.3, 1.0) * self.config.v_cap
            return r, OracleCase.of(route, k, pos, vel, tangent * self.config.scenario.a_max)
        if kind == "beyond":  # past the final end plane, inside the straight extension
            r = self.route()
            route = self.routes[r]
            k = len(route) - 1
            last = route[k]
            lateral = rng.normal(size=3)
            lateral -= last.end_tangent * (lateral @ last.end_tangent)
            pos = last.end_center + last.end_tangent * rng.uniform(0.1, 3.0) + lateral * rng.uniform(0.0, 0.7)
            vel = last.end_tangent * rng.uniform(0.0, 1.0) * self.config.v_cap
            a_nom = rng.normal(size=3) * 0.3
            return r, OracleCase.of(route, k, pos, vel, a_nom)
        if kind == "outside":  # beyond the tube wall: recovery
            r, case = self.state(0, radius_range=(2.05, 3.0))
            return r, case
        if kind == "torus":  # in a torus, near its inner wall or its end
            r = self.route()
            route = self.routes[r]
            tori = [k for k in range(len(route)) if route[k].kind == TORUS]
            k = int(rng.choice(tori))
            return self.state(0, r, k, radius_range=(1.5, 1.95))
        if kind == "edge":  # objects on the UAV, on its stop segment, coincident; cooperative and mobile
            r, case = self.state(0)
            stop = case.pos + self.config.t_stop * case.vel
            obj_pos = np.array(
                [case.pos, 0.5 * (case.pos + stop), stop + [0.0, 0.0, 1.0], stop + [0.0, 0.0, 1.0]]
            )
            obj_vel = np.array([np.zeros(3), np.zeros(3), case.vel, -case.vel])
            cooperative = np.array([False, False, True, False])
            return r, dataclasses.replace(
                case,
                obj_pos=obj_pos,
                obj_vel=obj_vel,
                cooperative=cooperative,
                mobile=mobile_flags(obj_vel, cooperative),
            )
        raise ValueError(kind)


SPECIAL_KINDS = ("end", "beyond", "outside", "torus", "edge")


def golden_routes(rng: np.random.Generator) -> list[Route]:
    return [Route.generate(pattern, zeta, rng) for pattern in PATTERNS for zeta in (0.5, 1.0)]


def add_case(cases: list, oracle: OracleShield, block: int, name: str, drawn, wanted=None) -> bool:
    """Append the drawn (route index, case) to ``cases`` unless it sits on a tie, has another outcome
    than ``wanted`` (when given) or more rows than its block allows; returns whether it was added."""
    r, case = drawn
    result = expected(oracle, case)
    if result is None or (wanted is not None and result.outcome != wanted):
        return False
    if result.rows > MAX_ROWS.get(block, result.rows):
        return False
    cases.append(case_text(f"{name}-{len(cases)}", block, r, case, result))
    return True


# --------------------------------------------------------------------------- the braking-path safe set
BRAKING_PATH = ShieldConfig()  # the default: safe_set "braking_path" (its block follows SETTINGS)
OUTCOME_NAMES = {
    _core.NOMINAL: "nominal",
    _core.RECOVERY: "recovery",
    _core.BLENDED: "blended",
    _core.BRAKING: "braking",
    _core.BRAKING_UNSAFE: "braking_unsafe",
    _core.RECOVERING: "recovering",
}
STATUS_OF_OUTCOME = {  # the Python shield's status of each outcome (for reading)
    "nominal": "nominal",
    "recovery": "recovery",
    **{OUTCOME_NAMES[code]: status for code, (status, _) in _BRAKING_PATH_OUTCOMES.items()},
}
BLEND_DEFINED = ("blended", "braking", "braking_unsafe")  # the outcomes whose blend the header defines
TRAFFIC_PATTERNS = ("cttcttc", "cttcttcttc")
TRAFFIC_STEPS = 60  # steps flown per controller; states recorded at TRAFFIC_RECORD_EVERY
TRAFFIC_RECORD_EVERY = 10
TRAFFIC_PER_RECORD = 2  # UAVs recorded per environment and recorded step
# Drawn states per kind (see BrakingDraw.case); then each outcome sought up to OUTCOME_MINIMUM cases.
BRAKING_DRAWS = {
    "random0": 10,
    "random6": 16,
    "random20": 6,
    "wall": 10,
    "torus": 10,
    "start": 6,
    "end": 6,
    "beyond": 6,
    "rest": 6,
    "fast": 6,
    "on-path": 6,
    "not-finite": 2,
}
OUTCOME_MINIMUM = 6
SOUGHT_BRAKING_ATTEMPTS = 6000
PERTURBATIONS = 1e-9 * np.vstack([np.eye(3), -np.eye(3)])  # pos moved by 1e-9 m (the tie test)


@dataclasses.dataclass
class BrakingCase:
    """One braking-path state: the objects' committed commands are None (a NULL pointer) or (K, 3) with
    NaN rows (not decided)."""

    route: int
    corridor: int
    pos: np.ndarray
    vel: np.ndarray
    accel_nominal: np.ndarray
    obj_pos: np.ndarray
    obj_vel: np.ndarray
    cooperative: np.ndarray
    mobile: np.ndarray
    committed: np.ndarray | None


class BrakingRecorder:
    """What the current core (through its Python binding) answers for braking-path cases."""

    def __init__(self, routes: list[Route]):
        self.shield = CBFShield(BRAKING_PATH)
        self.core = self.shield._core
        self.routes = routes
        self.packed = [_route_of(RouteArrays.stack([route]), 0) for route in routes]

    def answer(self, case: BrakingCase, pos=None) -> dict:
        """Every recorded decision of ``case`` (at ``pos`` when given, for the tie test)."""
        pos = case.pos if pos is None else pos
        route, core = self.packed[case.route], self.core
        objects = (case.obj_pos, case.obj_vel, case.cooperative, case.mobile)
        answer = core.filter(
            route, case.corridor, pos, case.vel, case.accel_nominal, *objects, True, case.committed
        )
        outcome, ax, ay, az, sigma, rows = answer[:6]
        accel = np.array([ax, ay, az])
        name = OUTCOME_NAMES[outcome]
        a_nom = case.accel_nominal
        flown = np.array(answer[8])  # cs_result.flown: the step the dynamics fly, what the UAV commits to
        backup = np.array(core.backup(route, tuple(pos), tuple(case.vel)))
        inside = np.zeros(1, bool)
        core.inside_route(route, case.corridor, np.ascontiguousarray(pos[None]), inside)

        def path_safe(a, with_mobile):
            a = np.ascontiguousarray(a, dtype=float)
            return core.path_safe(
                route, case.corridor, pos, case.vel, a, *objects, case.committed, with_mobile
            )

        # cs_state_safe of the braking path is cs_path_safe of cs_backup without moving objects (the header);
        # the binding's state_safe takes no committed commands, so it is asked only where there are none
        state_safe = path_safe(backup, False)
        if case.committed is None:
            assert state_safe == core.state_safe(route, case.corridor, pos, case.vel, *objects)
        return dict(
            outcome=name,
            accel=accel,
            sigma=sigma,
            rows=rows,
            flown=flown,
            blend=float(answer[9]) if name in BLEND_DEFINED else math.nan,  # cs_result.blend
            inside=bool(inside[0]),
            state_safe=state_safe,
            nominal_safe=path_safe(a_nom, True),
            nominal_safe_static=path_safe(a_nom, False),
            flown_safe=path_safe(flown, False),
            backup=backup,
        )

    def expected(self, case: BrakingCase) -> dict | None:
        """The recorded answer, or None when moving pos by 1e-9 m changes a decision (a rounding tie)."""
        result = self.answer(case)
        braking = result["outcome"] in ("braking", "braking_unsafe")
        if braking and not np.array_equal(result["accel"], result["backup"]):
            return None  # against the header (braking: accel = cs_backup), not golden material
        flags = ("outcome", "inside", "state_safe", "nominal_safe", "nominal_safe_static", "flown_safe")
        for dp in PERTURBATIONS:
            moved = self.answer(case, case.pos + dp)
            if any(moved[f] != result[f] for f in flags):
                return None
            if any(np.max(np.abs(moved[f] - result[f])) > 1e-6 for f in ("accel", "flown", "backup")):
                return None
            if not (
                moved["blend"] == result["blend"] or math.isnan(moved["blend"]) == math.isnan(result["blend"])
            ):
                return None
        result["status"] = STATUS_OF_OUTCOME[result["outcome"]]
        return result


def braking_case_text(name: str, block: int, case: BrakingCase, result: dict) -> list[str]:
    with_committed = case.committed is not None
    lines = [
        f"case {name} {block} {case.route} {case.corridor}",
        f"{numbers(case.pos)} {numbers(case.vel)} {numbers(case.accel_nominal)}",
        f"objects {len(case.obj_pos)} {int(with_committed)}",
    ]
    for i in range(len(case.obj_pos)):
        line = f"{numbers(case.obj_pos[i])} {numbers(case.obj_vel[i])} {int(case.cooperative[i])} "
        line += str(int(case.mobile[i]))
        lines.append(line + (f" {numbers(case.committed[i])}" if with_committed else ""))
    r = result
    lines.append(
        f"expect {r['outcome']} {r['status']} {int(r['inside'])} {int(r['state_safe'])} {r['rows']} "
        f"{numbers(r['accel'])} {number(r['sigma'])}"
    )
    lines.append(
        f"path {numbers(r['flown'])} {number(r['blend'])} {int(r['nominal_safe'])} "
        f"{int(r['nominal_safe_static'])} {int(r['flown_safe'])} {numbers(r['backup'])}"
    )
    return lines


class BrakingDraw(Draw):
    """Braking-path states on the golden routes: Draw's states, with committed commands for cooperative
    objects (none, not decided, their backup, or any command in and beyond the a_max ball)."""

    def __init__(self, routes: list[Route], recorder: BrakingRecorder, rng: np.random.Generator):
        super().__init__(BRAKING_PATH, routes, rng)
        self.recorder = recorder

    def committed(self, r: int, obj_pos, obj_vel, cooperative) -> np.ndarray | None:
        rng = self.rng
        if rng.random() < 0.25:
            return None
        committed = np.full((len(obj_pos), 3), np.nan)
        for i in np.flatnonzero(cooperative):
            kind = rng.integers(4)
            if kind == 1:
                committed[i] = self.recorder.core.backup(
                    self.recorder.packed[r], tuple(obj_pos[i]), tuple(obj_vel[i])
                )
            elif kind >= 2:
                committed[i] = rng.normal(size=3) * self.config.scenario.a_max * (0.6 if kind == 2 else 1.5)
        return committed

    def braking_case(self, r: int, case: OracleCase) -> BrakingCase:
        committed = self.committed(r, case.obj_pos, case.obj_vel, case.cooperative)
        return BrakingCase(
            r,
            case.corridor,
            case.pos,
            case.vel,
            case.accel_nominal,
            np.asarray(case.obj_pos, float).reshape(-1, 3),
            np.asarray(case.obj_vel, float).reshape(-1, 3),
            np.asarray(case.cooperative, bool),
            np.asarray(case.mobile, bool),
            committed,
        )

    def case(self, kind: str) -> BrakingCase:
        """A state of ``kind`` (BRAKING_DRAWS): random with 0, 6 or 20 objects; near a wall; in a torus;
        at the start plane; toward and past the final end plane; at rest; at v_max; objects on the
        backup path; a nominal with a NaN or infinity."""
        rng, s = self.rng, self.config.scenario
        if kind.startswith("random"):
            return self.braking_case(*self.state(int(kind[len("random") :])))
        if kind == "wall":  # within a few body clearances of the tube wall, some objects
            return self.braking_case(*self.state(int(rng.integers(4)), radius_range=(1.55, 1.99)))
        if kind == "torus":
            r = self.route()
            tori = [k for k in range(len(self.routes[r])) if self.routes[r][k].kind == TORUS]
            return self.braking_case(*self.state(int(rng.integers(4)), r, int(rng.choice(tori))))
        if kind == "start":  # about the start plane of the first corridor (before it: recovery)
            r = self.route()
            first = self.routes[r][0]
            basis = first.start_plane_basis()
            lateral = basis.T @ rng.normal(size=2)
            pos = first.start_center + first.start_tangent * rng.uniform(-0.2, 1.0)
            pos = pos + lateral / np.linalg.norm(lateral) * rng.uniform(0.0, 1.6)
            vel = first.start_tangent * rng.uniform(0.0, s.v_max)
            case = OracleCase.of(self.routes[r], 0, pos, vel, self.nominal(pos, first.start_tangent, pos, []))
            return self.braking_case(r, case)
        if kind in ("end", "beyond"):
            r, case = self.special(kind)
            obj = self.objects(case.pos, case.vel, self.routes[r][case.corridor].end_tangent, 3)
            return self.braking_case(
                r,
                dataclasses.replace(case, obj_pos=obj[0], obj_vel=obj[1], cooperative=obj[2], mobile=obj[3]),
            )
        if kind == "rest":
            r, case = self.state(int(rng.integers(7)))
            return self.braking_case(r, dataclasses.replace(case, vel=np.zeros(3)))
        if kind == "fast":  # at v_max, nominal along the velocity (the speed clip) or any
            r, case = self.state(int(rng.integers(4)))
            vel = case.vel / max(np.linalg.norm(case.vel), 1e-9) * s.v_max
            a_nom = vel / s.v_max * s.a_max if rng.random() < 0.5 else case.accel_nominal
            return self.braking_case(r, dataclasses.replace(case, vel=vel, accel_nominal=a_nom))
        if kind == "on-path":  # objects on and beside the braking path, static, cooperative and mobile
            r, case = self.state(0, radius_range=(0.0, 1.2))
            speed = np.linalg.norm(case.vel)
            stop = case.pos + case.vel * (0.5 * speed / s.a_max + 0.5)
            side = np.cross(case.vel, rng.normal(size=3))
            side *= rng.uniform(0.2, 0.8) / max(np.linalg.norm(side), 1e-9)
            obj_pos = np.array([stop, stop + side, 0.5 * (case.pos + stop) + side, case.pos + 2.0 * side])
            obj_vel = np.array([np.zeros(3), -case.vel, rng.normal(size=3) * 0.5, case.vel])
            cooperative = np.array([False, True, False, True])
            return self.braking_case(
                r,
                dataclasses.replace(
                    case,
                    obj_pos=obj_pos,
                    obj_vel=obj_vel,
                    cooperative=cooperative,
                    mobile=mobile_flags(obj_vel, cooperative),
                ),
            )
        if kind == "not-finite":
            r, case = self.state(int(rng.integers(3)))
            a_nom = np.array([np.nan, 0.0, 0.1]) if rng.random() < 0.5 else np.array([0.0, np.inf, 0.0])
            return self.braking_case(r, dataclasses.replace(case, accel_nominal=a_nom))
        raise ValueError(kind)


def traffic_cases(recorder: BrakingRecorder, rng: np.random.Generator):
    """(name, case) of UAVs in simulated traffic (CorridorEnv with static and mobile NCFOs), flown by the
    scripted and the random controller through the braking-path shield; each UAV's cooperative objects
    carry the flown steps of the UAVs before it (filter_batch's order), the later ones not decided.
    Appends the environments' routes to recorder.routes."""
    out = []
    for c, controller in enumerate((ScriptedController(), RandomController(seed=3))):
        env = CorridorEnv(num_envs=2, num_uavs=12, patterns=TRAFFIC_PATTERNS, zeta=1.0)
        env.reset(seed=20261222 + c)
        base = len(recorder.routes)
        for route in env.routes:
            recorder.routes.append(route)
            recorder.packed.append(_route_of(RouteArrays.stack([route]), 0))
        for t in range(TRAFFIC_STEPS):
            accel = controller(env)
            traffic = env.traffic()
            batch = recorder.shield.filter_batch(traffic, accel)
            if t % TRAFFIC_RECORD_EVERY == TRAFFIC_RECORD_EVERY - 1:
                for e in range(env.num_envs):
                    cases = in_index_order(recorder, traffic, accel, e, base + e)
                    for m, _case, (command, _flown) in cases:
                        # the per-UAV calls in index order are filter_batch's (so flown is derived right)
                        assert np.allclose(command, batch.accel[e, m], rtol=0, atol=1e-12), (t, e, m)
                    chosen = rng.choice(len(cases), size=min(TRAFFIC_PER_RECORD, len(cases)), replace=False)
                    out += [(f"traffic-{'scripted' if c == 0 else 'random'}", cases[i][1]) for i in chosen]
            env.step(batch.accel)
    return out


def in_index_order(recorder: BrakingRecorder, traffic, accel, e: int, route: int):
    """(m, case, (command, flown)) of every flying UAV of environment e, decided in index order."""
    flown = {}
    out = []
    for m in np.flatnonzero(traffic.flying[e]):
        idx = traffic.sensed_index[e, m][traffic.sensed_valid[e, m]]
        obj_vel = np.ascontiguousarray(traffic.body_vel[e, idx], float)
        coop = np.asarray(traffic.body_is_uav[idx], bool)
        committed = np.array([flown.get(int(i), np.full(3, np.nan)) for i in idx]).reshape(-1, 3)
        case = BrakingCase(
            route,
            int(traffic.corridor[e, m]),
            np.array(traffic.pos[e, m], float),
            np.array(traffic.vel[e, m], float),
            np.array(accel[e, m], float),
            np.ascontiguousarray(traffic.body_pos[e, idx], float),
            obj_vel,
            coop,
            mobile_flags(obj_vel, coop),
            committed,
        )
        result = recorder.answer(case)
        flown[int(m)] = result["flown"]
        out.append((int(m), case, (result["accel"], result["flown"])))
    return out


def braking_cases(routes: list[Route], block: int, rng: np.random.Generator) -> tuple[list, list[Route]]:
    """The braking-path cases (lines) and the routes they add (simulated traffic's)."""
    recorder = BrakingRecorder(list(routes))
    draw = BrakingDraw(routes, recorder, rng)
    cases: list[list[str]] = []
    counts: dict[str, int] = {}

    def add(name: str, case: BrakingCase, wanted=None) -> bool:
        result = recorder.expected(case)
        if result is None or (wanted is not None and result["outcome"] != wanted):
            return False
        counts[result["outcome"]] = counts.get(result["outcome"], 0) + 1
        cases.append(braking_case_text(f"bp-{name}-{len(cases)}", block, case, result))
        return True

    for name, case in traffic_cases(recorder, rng):
        add(name, case)
    for kind, count in BRAKING_DRAWS.items():
        added = 0
        while added < count:
            added += add(kind, draw.case(kind))
    kinds = [k for k in BRAKING_DRAWS if k != "not-finite"]
    for outcome in OUTCOME_NAMES.values():
        for _ in range(SOUGHT_BRAKING_ATTEMPTS):
            if counts.get(outcome, 0) >= OUTCOME_MINIMUM:
                break
            add(outcome.replace("_", "-"), draw.case(kinds[int(rng.integers(len(kinds)))]), outcome)
    return cases, recorder.routes[len(routes) :]


def generate() -> str:
    rng = np.random.default_rng(20261221)
    routes = golden_routes(rng)
    lines = [
        "# Golden vectors of the C shield core; the format is documented in tests/core/make_golden.py.",
        "# Generated by `python -m tests.core.make_golden` (linear braking from tests.oracle, braking path",
        "# recorded from the core); do not edit.",
        f"corridor_shield_golden {FORMAT_VERSION}",
        f"settings {len(SETTINGS) + 1}",
    ]
    for config in (*SETTINGS, BRAKING_PATH):
        lines += settings_text(config)
    cases: list[list[str]] = []
    for block, config in enumerate(SETTINGS):
        oracle, draw = OracleShield(config), Draw(config, routes, rng)
        for n_objects, count in DRAWS[block].items():
            added = 0
            while added < count:
                added += add_case(cases, oracle, block, f"random{n_objects}", draw.state(n_objects))
        for kind in SPECIAL_KINDS:
            added = 0
            while added < SPECIAL_PER_BLOCK[block]:
                added += add_case(cases, oracle, block, kind, draw.special(kind))
        for outcome, how in SOUGHT.items():
            found = 0
            for _ in range(SOUGHT_ATTEMPTS):
                if found == SOUGHT_PER_BLOCK[block]:
                    break
                name = outcome.replace("_", "-")
                found += add_case(cases, oracle, block, name, draw.state(**how), outcome)
    braking, traffic_routes = braking_cases(routes, len(SETTINGS), np.random.default_rng(20261222))
    cases += braking
    lines.append(f"routes {len(routes) + len(traffic_routes)}")
    for route in routes + traffic_routes:
        lines += route_text(route)
    lines.append(f"cases {len(cases)}")
    for case in cases:
        lines += case
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="say whether the committed file is current")
    args = parser.parse_args(argv)
    text = generate()
    if args.check:
        current = GOLDEN_PATH.exists() and GOLDEN_PATH.read_text() == text
        print(f"{GOLDEN_PATH.name}: {'current' if current else 'stale (regenerate it)'}")
        return 0 if current else 1
    GOLDEN_PATH.write_text(text)
    n_cases = text.count("\ncase ")
    print(f"wrote {GOLDEN_PATH} ({n_cases} cases, {len(text.encode())} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
