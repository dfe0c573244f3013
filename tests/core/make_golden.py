"""Golden vectors of the C shield core, generated from the readable specification (tests.oracle).

Run from the repository root:  ``python -m tests.core.make_golden`` writes tests/core/golden_cases.txt;
``python -m tests.core.make_golden --check`` regenerates it in memory and says whether the committed file
is current (exit status 1 when it is not).

The file (whitespace-separated tokens, read with fscanf; every number printed so that it reads back as
the same double; lines starting with ``#`` only at the top):

    corridor_shield_golden 1
    settings S
      S times:
        the 21 fields of cs_settings in declaration order (dt a_max v_max collision_distance
          sensing_radius tube_radius wall_margin collision_margin sensing_guarantee sensing_margin
          accel_faces tube_facets ring_facet_deg slack_weight accept_tol geometry_tol max_candidate_rows
          initial_pool_rows search_steps closed_form_tol in_step_samples)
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
        objects K
        K lines: pos(3) vel(3) cooperative mobile
        expect OUTCOME STATUS INSIDE STATE_SAFE ROWS ax ay az sigma
        ROWS - n_accel lines (none for recovery): g(3) h soft is_object

OUTCOME is what cs_filter (with the closed form) answers: nominal, closed_form, recovery, needs_solver or
closed_form_rejected; the command (ax ay az sigma) is given for the first three (zeros otherwise).
STATUS is the full decision order's status (the Python shield's, e.g. "solved" or "backup_braking" after
a solver), for reading only.  INSIDE is cs_inside_route of pos, STATE_SAFE cs_state_safe.  ROWS counts
every row of the problem; the first n_accel are the acceleration polytope (the settings' normals with
bound accel_offset - 2 accept_tol), the rows listed follow them (the speed row when present, then the
corridor and object rows), with the tightened h.  Units: m, s, m/s, m/s^2, rad; global frame.

Cases: three route patterns (cttcttc, ttctt, cttcttcttc) and four settings blocks (default,
tube_facets=129, accel_faces=26, and wider margins without the sensing guarantee); 0, 6 and 20 sensed
objects; states near tori, at and beyond the final end plane, outside the route; objects on the UAV, on
its stop segment, coincident, cooperative and mobile.  A drawn state whose decisions sit on a rounding
tie (a row at its pruning threshold, the nominal on a row) is skipped, so that a correct core cannot
disagree with the file.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from corridor_safe.core.geometry import GEOMETRY_TOL, PARAM_END, TORUS, Route, RouteArrays
from corridor_safe.shields import ShieldConfig, mobile_flags
from tests.oracle import OracleCase, OracleShield, corridor_rows, object_rows, solve_closed_form
from tests.oracle.qp import CLOSED_FORM_TOL, INITIAL_POOL_ROWS, MAX_CANDIDATE_ROWS, SEARCH_STEPS
from tests.oracle.shield import IN_STEP_SAMPLES

GOLDEN_PATH = Path(__file__).with_name("golden_cases.txt")
FORMAT_VERSION = 1
PATTERNS = ("cttcttc", "ttctt", "cttcttcttc")
SETTINGS = (
    ShieldConfig(),
    ShieldConfig(tube_facets=129),
    ShieldConfig(accel_faces=26),
    ShieldConfig(sensing_guarantee=False, wall_margin=0.2, collision_margin=0.1, ring_facet_deg=5.0),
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
        f"objects {len(case.obj_pos)}",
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


def generate() -> str:
    rng = np.random.default_rng(20261221)
    routes = golden_routes(rng)
    lines = [
        "# Golden vectors of the C shield core; the format is documented in tests/core/make_golden.py.",
        "# Generated from tests.oracle by `python -m tests.core.make_golden`; do not edit.",
        f"corridor_shield_golden {FORMAT_VERSION}",
        f"settings {len(SETTINGS)}",
    ]
    for config in SETTINGS:
        lines += settings_text(config)
    lines.append(f"routes {len(routes)}")
    for route in routes:
        lines += route_text(route)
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
