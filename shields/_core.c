/* corridor_safe.shields._core: the CPython binding of the C shield core (shields/core/corridor_shield.h).

   The only Python-aware C of the package: it converts arguments (contiguous arrays through the buffer
   protocol, no numpy headers), owns a workspace per Shield object, and calls the core.  Routes cross as
   float64 arrays of PACKED_CORRIDOR numbers per corridor (see shields/cbf.py pack_routes):
   kind, origin (3), rotation (9, row-major), length, major_radius, angle, tube_radius, end_center (3).
   A state with a NaN or infinity (the core's CS_ERR_ARGUMENT) raises corridor_safe.core.errors.
   ShieldInputError naming the argument. */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <limits.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "core/corridor_shield.h"

#define PACKED_CORRIDOR 20
#define MAX_ROUTE_CORRIDORS (1 << 20)
#define NOT_FINITE "contains NaN or infinity"

static PyObject *shield_input_error; /* corridor_safe.core.errors.ShieldInputError */

static double monotonic_us(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1e6 + t.tv_nsec * 1e-3;
}

/* ------------------------------------------------------------------ settings */
static const char *SETTING_NAMES[] = {
    "dt", "a_max", "v_max", "collision_distance", "sensing_radius", "tube_radius", "wall_margin",
    "collision_margin", "sensing_guarantee", "sensing_margin", "accel_faces", "tube_facets", "ring_facet_deg",
    "slack_weight", "accept_tol", "geometry_tol", "max_candidate_rows", "initial_pool_rows", "search_steps",
    "closed_form_tol", "in_step_samples", "safe_set", "body_radius", "path_spacing", "blend_steps",
    "backup_turn_share", NULL};

/* cs_shield from keyword arguments (every field of cs_settings by name); 0 with ValueError set. */
static int shield_from_kwargs(PyObject *args, PyObject *kwargs, cs_shield *shield) {
    cs_settings s;
    memset(&s, 0, sizeof(s));
    if (!PyArg_ParseTupleAndKeywords(
            args, kwargs, "$ddddddddpdiiddddiiidiiddid", (char **)SETTING_NAMES, &s.dt, &s.a_max, &s.v_max,
            &s.collision_distance, &s.sensing_radius, &s.tube_radius, &s.wall_margin, &s.collision_margin,
            &s.sensing_guarantee, &s.sensing_margin, &s.accel_faces, &s.tube_facets, &s.ring_facet_deg,
            &s.slack_weight, &s.accept_tol, &s.geometry_tol, &s.max_candidate_rows, &s.initial_pool_rows,
            &s.search_steps, &s.closed_form_tol, &s.in_step_samples, &s.safe_set, &s.body_radius,
            &s.path_spacing, &s.blend_steps, &s.backup_turn_share))
        return 0;
    const char *field = "?";
    if (cs_shield_init(shield, &s, &field) != CS_OK) {
        PyErr_Format(PyExc_ValueError, "shield settings: %s is out of range", field);
        return 0;
    }
    return 1;
}

/* ------------------------------------------------------------------ buffers */
typedef struct {
    Py_buffer views[24]; /* the most any call holds: filter_batch, 17 */
    int held;
} buffers;

static void release(buffers *b) {
    for (int i = 0; i < b->held; i++) PyBuffer_Release(&b->views[i]);
    b->held = 0;
}

/* A C-contiguous buffer of `format` with `count` items (count < 0: any), or NULL with an exception set. */
static void *get(buffers *b, PyObject *obj, const char *format, Py_ssize_t count, const char *name,
                 int writable) {
    Py_buffer *v = &b->views[b->held];
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, v, flags) < 0) return NULL;
    b->held++;
    int int64 = strcmp(format, "q") == 0; /* numpy's int64 is 'l' on LP64 hosts, 'q' elsewhere */
    Py_ssize_t itemsize = (format[0] == 'd' || int64) ? 8 : 1;
    int same = v->format && (strcmp(v->format, format) == 0 || (int64 && strcmp(v->format, "l") == 0));
    if (v->itemsize != itemsize || !same) {
        PyErr_Format(PyExc_TypeError, "%s: expected a contiguous array of format '%s', got '%s'", name,
                     format, v->format ? v->format : "?");
        return NULL;
    }
    if (count >= 0 && v->len != count * itemsize) {
        PyErr_Format(PyExc_ValueError, "%s: expected %zd items, got %zd", name, count, v->len / itemsize);
        return NULL;
    }
    return v->buf;
}

/* ------------------------------------------------------------------ the Shield type */
typedef struct {
    PyObject_HEAD cs_shield shield;
    int ready;    /* 1 once __init__ has succeeded (0 after a failed one) */
    void *memory; /* the workspace */
    size_t bytes;
    cs_corridor *corridors; /* the route of the current call */
    int corridor_capacity;
    double *objects; /* gathered objects of the batch: pos, vel, committed (K, 3) each */
    double *committed; /* filter_batch, braking path: the commands of one environment's UAVs so far (M, 3) */
    Py_ssize_t committed_capacity;
    unsigned char *flags; /* cooperative, mobile (K,) each */
    int object_capacity;
} ShieldObject;

static void shield_dealloc(ShieldObject *self) {
    free(self->memory);
    free(self->corridors);
    free(self->objects);
    free(self->committed);
    free(self->flags);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int shield_init(ShieldObject *self, PyObject *args, PyObject *kwargs) {
    self->ready = 0; /* a failed re-initialisation leaves no settings to fly with */
    if (!shield_from_kwargs(args, kwargs, &self->shield)) return -1;
    self->ready = 1;
    return 0;
}

/* 1 when the Shield has been initialised; else 0 with RuntimeError set. */
static int ready(const ShieldObject *self) {
    if (self->ready) return 1;
    PyErr_SetString(PyExc_RuntimeError, "Shield is not initialised: call Shield(**settings)");
    return 0;
}

/* ShieldInputError(argument, reason); returns 0. */
static int input_error(const char *argument, const char *reason) {
    PyObject *exc = PyObject_CallFunction(shield_input_error, "ss", argument, reason);
    if (exc) {
        PyErr_SetObject(shield_input_error, exc);
        Py_DECREF(exc);
    }
    return 0;
}

static int finite3(const double *x) { return isfinite(x[0]) && isfinite(x[1]) && isfinite(x[2]); }

/* The packed route (n, PACKED_CORRIDOR) as cs_corridor records; 0 with an exception set. */
static int unpack_route(ShieldObject *self, const double *packed, Py_ssize_t n, cs_route *route) {
    if (n < 1) {
        PyErr_SetString(PyExc_ValueError, "a route needs at least one corridor");
        return 0;
    }
    if (n > MAX_ROUTE_CORRIDORS) {
        PyErr_Format(PyExc_ValueError, "a route of %zd corridors: at most %d", n, MAX_ROUTE_CORRIDORS);
        return 0;
    }
    if (n > self->corridor_capacity) {
        cs_corridor *grown = realloc(self->corridors, sizeof(cs_corridor) * (size_t)n);
        if (!grown) {
            PyErr_NoMemory();
            return 0;
        }
        self->corridors = grown;
        self->corridor_capacity = (int)n;
    }
    for (Py_ssize_t k = 0; k < n; k++) {
        const double *p = packed + PACKED_CORRIDOR * k;
        cs_corridor *c = &self->corridors[k];
        c->kind = (int)p[0];
        memcpy(c->origin, p + 1, sizeof(c->origin));
        memcpy(c->rotation, p + 4, sizeof(c->rotation));
        c->length = p[13];
        c->major_radius = p[14];
        c->angle = p[15];
        c->tube_radius = p[16];
        memcpy(c->end_center, p + 17, sizeof(c->end_center));
    }
    route->corridors = self->corridors;
    route->n_corridors = (int)n;
    return 1;
}

/* A workspace of at least `need` bytes; 0 with an exception set. */
static int workspace_of(ShieldObject *self, size_t need, cs_workspace *ws) {
    if (need > self->bytes) {
        void *grown = realloc(self->memory, need);
        if (!grown) {
            PyErr_NoMemory();
            return 0;
        }
        self->memory = grown;
        self->bytes = need;
    }
    ws->memory = self->memory;
    ws->bytes = self->bytes;
    ws->clock_us = monotonic_us;
    ws->exhaustive = 0;
    return 1;
}

/* A workspace for this route and object count; 0 with an exception set. */
static int workspace(ShieldObject *self, const cs_route *route, int n_objects, cs_workspace *ws) {
    size_t need = cs_workspace_bytes(&self->shield, route, n_objects);
    if (need == 0) {
        PyErr_SetString(PyExc_ValueError, cs_route_check(route) != CS_OK
                                              ? "malformed route (cs_route_check)"
                                              : "route and object count too large for a workspace");
        return 0;
    }
    return workspace_of(self, need, ws);
}

static int raise_core(int code) {
    if (code == CS_ERR_ROUTE)
        PyErr_SetString(PyExc_ValueError, "corridor index out of range or malformed route");
    else if (code == CS_ERR_WORKSPACE) PyErr_SetString(PyExc_RuntimeError, "shield workspace too small");
    else if (code == CS_ERR_ARGUMENT)
        PyErr_SetString(PyExc_ValueError, "shield core: a NaN or infinity in the input");
    else PyErr_Format(PyExc_ValueError, "shield core error %d", code);
    return 0;
}

/* Route, corridor, pos, vel and objects of a one-UAV call. */
typedef struct {
    cs_route route;
    int corridor;
    const double *pos, *vel;
    cs_objects objects;
} one_uav;

/* A failed one-UAV call: ShieldInputError naming the first non-finite state argument for CS_ERR_ARGUMENT
   (none: the rows overflowed), else raise_core. */
static int raise_uav(int code, const one_uav *u) {
    if (code != CS_ERR_ARGUMENT) return raise_core(code);
    char name[48];
    if (!finite3(u->pos)) return input_error("pos", NOT_FINITE);
    if (!finite3(u->vel)) return input_error("vel", NOT_FINITE);
    for (int o = 0; o < u->objects.count; o++) {
        int bad_pos = !finite3(u->objects.pos + 3 * o);
        if (bad_pos || !finite3(u->objects.vel + 3 * o)) {
            snprintf(name, sizeof(name), "%s[%d]", bad_pos ? "obj_pos" : "obj_vel", o);
            return input_error(name, NOT_FINITE);
        }
    }
    return input_error("pos, vel and objects", "so large that a row of the shield's QP overflows");
}

/* A packed route (pack_routes: rows of PACKED_CORRIDOR numbers) into *route; 0 with an error set. */
static int parse_route(ShieldObject *self, buffers *b, PyObject *route_o, cs_route *route) {
    const double *packed = get(b, route_o, "d", -1, "route", 0);
    if (!packed) return 0;
    Py_ssize_t bytes = b->views[b->held - 1].len;
    if (bytes % (8 * PACKED_CORRIDOR)) {
        PyErr_SetString(PyExc_ValueError, "route: expected rows of 20 numbers (pack_routes)");
        return 0;
    }
    return unpack_route(self, packed, bytes / (8 * PACKED_CORRIDOR), route);
}

static int parse_uav(ShieldObject *self, buffers *b, PyObject *route_o, int corridor, PyObject *pos_o,
                     PyObject *vel_o, PyObject *op_o, PyObject *ov_o, PyObject *coop_o, PyObject *mob_o,
                     one_uav *u) {
    if (!parse_route(self, b, route_o, &u->route)) return 0;
    if (corridor < 0 || corridor >= u->route.n_corridors) {
        PyErr_SetString(PyExc_ValueError, "corridor index out of range");
        return 0;
    }
    u->corridor = corridor;
    if (!(u->pos = get(b, pos_o, "d", 3, "pos", 0)) || !(u->vel = get(b, vel_o, "d", 3, "vel", 0))) return 0;
    const unsigned char *coop = get(b, coop_o, "?", -1, "cooperative", 0);
    if (!coop) return 0;
    Py_ssize_t k = b->views[b->held - 1].len;
    if (k > INT_MAX / 6) {
        PyErr_Format(PyExc_ValueError, "cooperative: %zd objects, at most %d", k, INT_MAX / 6);
        return 0;
    }
    u->objects.count = (int)k;
    u->objects.committed = NULL;
    u->objects.cooperative = coop;
    if (!(u->objects.pos = get(b, op_o, "d", 3 * k, "obj_pos", 0)) ||
        !(u->objects.vel = get(b, ov_o, "d", 3 * k, "obj_vel", 0)))
        return 0;
    if (mob_o == Py_None) {
        u->objects.mobile = coop; /* unused by the callers that pass None (the re-check) */
    } else if (!(u->objects.mobile = get(b, mob_o, "?", k, "mobile", 0))) {
        return 0;
    }
    return 1;
}

static PyObject *problem_tuple(const cs_problem *p) {
    Py_ssize_t n = p->n_rows;
    return Py_BuildValue("(y#y#y#y#)", (const char *)p->g, 24 * n, (const char *)p->h, 8 * n,
                         (const char *)p->soft, n, (const char *)p->is_object, n);
}

/* The optional committed commands (K, 3) of a one-UAV call's objects (None: none); 0 with an error set. */
static int parse_committed(buffers *b, PyObject *committed_o, one_uav *u) {
    if (committed_o == Py_None) return 1;
    u->objects.committed = get(b, committed_o, "d", 3 * (Py_ssize_t)u->objects.count, "committed", 0);
    return u->objects.committed != NULL;
}

static PyObject *shield_filter(ShieldObject *self, PyObject *args) {
    PyObject *route_o, *pos_o, *vel_o, *anom_o, *op_o, *ov_o, *coop_o, *mob_o, *committed_o = Py_None;
    int corridor, closed_form, exhaustive = 0;
    if (!ready(self) || !PyArg_ParseTuple(args, "OiOOOOOOOp|Op", &route_o, &corridor, &pos_o, &vel_o, &anom_o,
                                          &op_o, &ov_o, &coop_o, &mob_o, &closed_form, &committed_o, &exhaustive))
        return NULL;
    buffers b = {.held = 0};
    PyObject *out = NULL;
    one_uav u;
    cs_workspace ws;
    cs_result r;
    const double *a_nom;
    if (!parse_uav(self, &b, route_o, corridor, pos_o, vel_o, op_o, ov_o, coop_o, mob_o, &u)) goto done;
    if (!parse_committed(&b, committed_o, &u)) goto done;
    if (!(a_nom = get(&b, anom_o, "d", 3, "accel_nominal", 0))) goto done;
    if (!workspace(self, &u.route, u.objects.count, &ws)) goto done;
    ws.exhaustive = exhaustive;
    int code =
        cs_filter(&self->shield, &u.route, u.corridor, u.pos, u.vel, a_nom, &u.objects, closed_form, &ws, &r);
    if (code != CS_OK) {
        raise_uav(code, &u);
        goto done;
    }
    if (r.outcome == CS_NEEDS_SOLVER || r.outcome == CS_CLOSED_FORM_REJECTED) {
        PyObject *problem = problem_tuple(&r.problem);
        if (problem)
            out = Py_BuildValue("iddddidN(ddd)d", r.outcome, r.accel[0], r.accel[1], r.accel[2], r.sigma, r.rows,
                                r.closed_form_us, problem, r.flown[0], r.flown[1], r.flown[2], r.blend);
    } else {
        out = Py_BuildValue("iddddidO(ddd)d", r.outcome, r.accel[0], r.accel[1], r.accel[2], r.sigma, r.rows,
                            r.closed_form_us, Py_None, r.flown[0], r.flown[1], r.flown[2], r.blend);
    }
done:
    release(&b);
    return out;
}

static PyObject *shield_build_problem(ShieldObject *self, PyObject *args) {
    PyObject *route_o, *pos_o, *vel_o, *anom_o, *op_o, *ov_o, *coop_o, *mob_o;
    int corridor;
    if (!ready(self) || !PyArg_ParseTuple(args, "OiOOOOOOO", &route_o, &corridor, &pos_o, &vel_o, &anom_o,
                                          &op_o, &ov_o, &coop_o, &mob_o))
        return NULL;
    buffers b = {.held = 0};
    PyObject *out = NULL;
    one_uav u;
    cs_workspace ws;
    cs_problem p;
    const double *a_nom;
    if (!parse_uav(self, &b, route_o, corridor, pos_o, vel_o, op_o, ov_o, coop_o, mob_o, &u)) goto done;
    if (!(a_nom = get(&b, anom_o, "d", 3, "accel_nominal", 0))) goto done;
    if (!workspace(self, &u.route, u.objects.count, &ws)) goto done;
    int code =
        cs_build_problem(&self->shield, &u.route, u.corridor, u.pos, u.vel, a_nom, &u.objects, &ws, &p);
    if (code == CS_ERR_ARGUMENT && !finite3(a_nom)) input_error("accel_nominal", NOT_FINITE);
    else if (code != CS_OK) raise_uav(code, &u);
    else out = problem_tuple(&p);
done:
    release(&b);
    return out;
}

static PyObject *shield_closed_form(ShieldObject *self, PyObject *args) {
    PyObject *g_o, *h_o, *soft_o, *anom_o, *object_o = Py_None;
    if (!ready(self) || !PyArg_ParseTuple(args, "OOOO|O", &g_o, &h_o, &soft_o, &anom_o, &object_o))
        return NULL;
    buffers b = {.held = 0};
    PyObject *out = NULL;
    cs_problem p;
    const double *a_nom;
    const unsigned char *soft = get(&b, soft_o, "?", -1, "soft", 0);
    if (!soft) goto done;
    if (b.views[b.held - 1].len > INT_MAX / 4) {
        PyErr_SetString(PyExc_ValueError, "soft: too many rows");
        goto done;
    }
    p.n_rows = (int)b.views[b.held - 1].len;
    p.soft = (unsigned char *)soft;
    p.is_object = NULL;
    if (object_o != Py_None &&
        !(p.is_object = (unsigned char *)get(&b, object_o, "?", p.n_rows, "is_object", 0)))
        goto done;
    if (!(p.g = get(&b, g_o, "d", 3 * (Py_ssize_t)p.n_rows, "g", 0)) ||
        !(p.h = get(&b, h_o, "d", p.n_rows, "h", 0)) || !(a_nom = get(&b, anom_o, "d", 3, "a_nominal", 0)))
        goto done;
    memcpy(p.a_nominal, a_nom, sizeof(p.a_nominal));
    p.slack_weight = self->shield.settings.slack_weight;
    cs_workspace ws;
    if (!workspace_of(self, cs_closed_form_bytes(&self->shield, p.n_rows), &ws)) goto done;
    double a[3], sigma;
    int found = cs_closed_form(&self->shield, &p, &ws, a, &sigma);
    if (found < 0) raise_core(found);
    else if (!found) out = Py_NewRef(Py_None);
    else out = Py_BuildValue("dddd", a[0], a[1], a[2], sigma);
done:
    release(&b);
    return out;
}

static PyObject *shield_recheck(ShieldObject *self, PyObject *args) {
    PyObject *route_o, *pos_o, *vel_o, *a_o, *op_o, *ov_o, *coop_o;
    int corridor;
    if (!ready(self) ||
        !PyArg_ParseTuple(args, "OiOOOOOO", &route_o, &corridor, &pos_o, &vel_o, &a_o, &op_o, &ov_o, &coop_o))
        return NULL;
    buffers b = {.held = 0};
    PyObject *out = NULL;
    one_uav u;
    const double *a;
    if (!parse_uav(self, &b, route_o, corridor, pos_o, vel_o, op_o, ov_o, coop_o, Py_None, &u)) goto done;
    if (!(a = get(&b, a_o, "d", 3, "accel", 0))) goto done;
    out = PyBool_FromLong(cs_recheck(&self->shield, &u.route, u.corridor, u.pos, u.vel, a, &u.objects));
done:
    release(&b);
    return out;
}

static PyObject *shield_path_safe(ShieldObject *self, PyObject *args) {
    PyObject *route_o, *pos_o, *vel_o, *a_o, *op_o, *ov_o, *coop_o, *mob_o, *committed_o;
    int corridor, with_mobile;
    if (!ready(self) || !PyArg_ParseTuple(args, "OiOOOOOOOOp", &route_o, &corridor, &pos_o, &vel_o, &a_o, &op_o,
                                          &ov_o, &coop_o, &mob_o, &committed_o, &with_mobile))
        return NULL;
    buffers b = {.held = 0};
    PyObject *out = NULL;
    one_uav u;
    const double *a;
    if (!parse_uav(self, &b, route_o, corridor, pos_o, vel_o, op_o, ov_o, coop_o, mob_o, &u)) goto done;
    if (!parse_committed(&b, committed_o, &u)) goto done;
    if (!(a = get(&b, a_o, "d", 3, "accel", 0))) goto done;
    out = PyBool_FromLong(
        cs_path_safe(&self->shield, &u.route, u.corridor, u.pos, u.vel, a, &u.objects, with_mobile));
done:
    release(&b);
    return out;
}

static PyObject *shield_backup(ShieldObject *self, PyObject *args) {
    PyObject *route_o;
    double p[3], v[3], a[3];
    if (!ready(self) ||
        !PyArg_ParseTuple(args, "O(ddd)(ddd)", &route_o, &p[0], &p[1], &p[2], &v[0], &v[1], &v[2]))
        return NULL;
    buffers b = {.held = 0};
    PyObject *out = NULL;
    cs_route route;
    if (!parse_route(self, &b, route_o, &route)) goto done;
    if (!finite3(p) || !finite3(v)) {
        input_error(finite3(p) ? "vel" : "pos", NOT_FINITE);
        goto done;
    }
    cs_backup(&self->shield, &route, p, v, a);
    out = Py_BuildValue("(ddd)", a[0], a[1], a[2]);
done:
    release(&b);
    return out;
}

static PyObject *shield_state_safe(ShieldObject *self, PyObject *args) {
    PyObject *route_o, *pos_o, *vel_o, *op_o, *ov_o, *coop_o, *mob_o;
    int corridor;
    if (!ready(self) || !PyArg_ParseTuple(args, "OiOOOOOO", &route_o, &corridor, &pos_o, &vel_o, &op_o, &ov_o,
                                          &coop_o, &mob_o))
        return NULL;
    buffers b = {.held = 0};
    PyObject *out = NULL;
    one_uav u;
    if (parse_uav(self, &b, route_o, corridor, pos_o, vel_o, op_o, ov_o, coop_o, mob_o, &u))
        out = PyBool_FromLong(cs_state_safe(&self->shield, &u.route, u.corridor, u.pos, u.vel, &u.objects));
    release(&b);
    return out;
}

static PyObject *shield_inside_route(ShieldObject *self, PyObject *args) {
    PyObject *route_o, *points_o, *out_o;
    int corridor;
    if (!ready(self) || !PyArg_ParseTuple(args, "OiOO", &route_o, &corridor, &points_o, &out_o)) return NULL;
    buffers b = {.held = 0};
    PyObject *out = NULL;
    cs_route route;
    const double *points;
    unsigned char *inside;
    if (!parse_route(self, &b, route_o, &route)) goto done;
    if (corridor < 0 || corridor >= route.n_corridors) {
        PyErr_SetString(PyExc_ValueError, "corridor index out of range");
        goto done;
    }
    if (!(points = get(&b, points_o, "d", -1, "points", 0))) goto done;
    if (b.views[b.held - 1].len % 24) {
        PyErr_SetString(PyExc_ValueError, "points: expected rows of 3 numbers");
        goto done;
    }
    Py_ssize_t n = b.views[b.held - 1].len / 24;
    if (!(inside = get(&b, out_o, "?", n, "inside", 1))) goto done;
    for (Py_ssize_t i = 0; i < n; i++)
        inside[i] = (unsigned char)cs_inside_route(&self->shield, &route, corridor, points + 3 * i);
    out = Py_NewRef(Py_None);
done:
    release(&b);
    return out;
}

/* A failed call for UAV m of environment e in filter_batch: ShieldInputError naming pos[e, m], vel[e, m]
   or the first sensed body's body_pos[e, b] / body_vel[e, b] with a NaN or infinity (see raise_uav). */
static int raise_batch(int code, Py_ssize_t e, Py_ssize_t m, const double *pos, const double *vel,
                       const long long *index, const unsigned char *valid, Py_ssize_t k_n,
                       const double *body_pos, const double *body_vel) {
    if (code != CS_ERR_ARGUMENT) return raise_core(code);
    char name[80];
    if (!finite3(pos) || !finite3(vel)) {
        snprintf(name, sizeof(name), "%s[%zd, %zd]", finite3(pos) ? "vel" : "pos", e, m);
        return input_error(name, NOT_FINITE);
    }
    for (Py_ssize_t s = 0; s < k_n; s++) {
        if (!valid[s]) continue;
        int bad_pos = !finite3(body_pos + 3 * index[s]);
        if (bad_pos || !finite3(body_vel + 3 * index[s])) {
            snprintf(name, sizeof(name), "%s[%zd, %lld]", bad_pos ? "body_pos" : "body_vel", e, index[s]);
            return input_error(name, NOT_FINITE);
        }
    }
    snprintf(name, sizeof(name), "pos[%zd, %zd], vel and sensed bodies", e, m);
    return input_error(name, "so large that a row of the shield's QP overflows");
}

/* Every flying UAV of every environment.  Arrays (E environments, M UAVs, K sensed slots, B bodies, C
   corridor slots): routes (E, C, 20), n_corridors (E,) int64, pos, vel, accel_nominal (E, M, 3),
   corridor (E, M) int64, flying (E, M) bool, index (E, M, K) int64 into the bodies, valid (E, M, K) bool,
   body_pos, body_vel (E, B, 3), body_cooperative (B,) bool, body_mobile (E, B) bool; outputs accel
   (E, M, 3), outcome (E, M) int8, sigma (E, M), rows (E, M) int64 written for the flying UAVs.  Returns the
   closed form's total time (us). */
static PyObject *shield_filter_batch(ShieldObject *self, PyObject *args) {
    PyObject *o[18];
    int closed_form;
    if (!ready(self) ||
        !PyArg_ParseTuple(args, "OOOOOOOOOOOOOpOOOO", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7],
                          &o[8], &o[9], &o[10], &o[11], &o[12], &closed_form, &o[13], &o[14], &o[15], &o[16]))
        return NULL;
    buffers b = {.held = 0};
    PyObject *out = NULL;
    const double *routes = get(&b, o[0], "d", -1, "routes", 0);
    if (!routes) goto done;
    Py_buffer *rv = &b.views[0];
    if (rv->ndim != 3 || rv->shape[2] != PACKED_CORRIDOR) {
        PyErr_SetString(PyExc_ValueError, "routes: expected (E, C, 20)");
        goto done;
    }
    Py_ssize_t e_n = rv->shape[0], c_n = rv->shape[1];
    const long long *n_corr = get(&b, o[1], "q", e_n, "n_corridors", 0);
    if (!n_corr) goto done;
    const double *pos = get(&b, o[2], "d", -1, "pos", 0);
    if (!pos) goto done;
    Py_buffer *pv = &b.views[b.held - 1];
    if (pv->ndim != 3 || pv->shape[0] != e_n || pv->shape[2] != 3) {
        PyErr_SetString(PyExc_ValueError, "pos: expected (E, M, 3), E the routes'");
        goto done;
    }
    Py_ssize_t m_n = pv->shape[1];
    const double *vel = get(&b, o[3], "d", e_n * m_n * 3, "vel", 0);
    const double *a_nom = vel ? get(&b, o[4], "d", e_n * m_n * 3, "accel_nominal", 0) : NULL;
    const long long *corridor = a_nom ? get(&b, o[5], "q", e_n * m_n, "corridor", 0) : NULL;
    const unsigned char *flying = corridor ? get(&b, o[6], "?", e_n * m_n, "flying", 0) : NULL;
    const long long *index = flying ? get(&b, o[7], "q", -1, "index", 0) : NULL;
    if (!index) goto done;
    Py_buffer *iv = &b.views[b.held - 1];
    if (iv->ndim != 3 || iv->shape[0] != e_n || iv->shape[1] != m_n || iv->shape[2] > INT_MAX / 6) {
        PyErr_SetString(PyExc_ValueError, "index: expected (E, M, K), E and M the pos's, K < 2^28");
        goto done;
    }
    Py_ssize_t k_n = iv->shape[2];
    const unsigned char *valid = get(&b, o[8], "?", e_n * m_n * k_n, "valid", 0);
    const unsigned char *coop = valid ? get(&b, o[11], "?", -1, "body_cooperative", 0) : NULL;
    if (!coop) goto done;
    Py_ssize_t b_n = b.views[b.held - 1].len;
    const double *body_pos = get(&b, o[9], "d", e_n * b_n * 3, "body_pos", 0);
    const double *body_vel = body_pos ? get(&b, o[10], "d", e_n * b_n * 3, "body_vel", 0) : NULL;
    const unsigned char *mobile = body_vel ? get(&b, o[12], "?", e_n * b_n, "body_mobile", 0) : NULL;
    double *accel = mobile ? get(&b, o[13], "d", e_n * m_n * 3, "accel", 1) : NULL;
    signed char *outcome = accel ? get(&b, o[14], "b", e_n * m_n, "outcome", 1) : NULL;
    double *sigma = outcome ? get(&b, o[15], "d", e_n * m_n, "sigma", 1) : NULL;
    long long *rows = sigma ? get(&b, o[16], "q", e_n * m_n, "rows", 1) : NULL;
    if (!rows) goto done;
    if (k_n > self->object_capacity) {
        double *grown = realloc(self->objects, sizeof(double) * 9 * (size_t)k_n);
        unsigned char *flags = grown ? realloc(self->flags, 2 * (size_t)k_n) : NULL;
        if (grown) self->objects = grown;
        if (!flags) {
            PyErr_NoMemory();
            goto done;
        }
        self->flags = flags;
        self->object_capacity = (int)k_n;
    }
    int braking_path = self->shield.settings.safe_set == CS_BRAKING_PATH;
    if (braking_path && m_n > self->committed_capacity) {
        double *grown = realloc(self->committed, sizeof(double) * 3 * (size_t)m_n);
        if (!grown) {
            PyErr_NoMemory();
            goto done;
        }
        self->committed = grown;
        self->committed_capacity = m_n;
    }
    double total_us = 0.0;
    for (Py_ssize_t e = 0; e < e_n; e++) {
        /* Braking path: UAVs decide in index order, each knowing the commands of those before it. */
        for (Py_ssize_t i = 0; braking_path && i < 3 * m_n; i++) self->committed[i] = NAN;
        cs_route route;
        cs_workspace ws;
        if (n_corr[e] < 1 || n_corr[e] > c_n) {
            PyErr_SetString(PyExc_ValueError, "n_corridors out of range");
            goto done;
        }
        if (!unpack_route(self, routes + PACKED_CORRIDOR * c_n * e, (Py_ssize_t)n_corr[e], &route)) goto done;
        if (!workspace(self, &route, (int)k_n, &ws)) goto done;
        for (Py_ssize_t m = 0; m < m_n; m++) {
            Py_ssize_t u = e * m_n + m;
            if (!flying[u]) continue;
            double *obj_pos = self->objects, *obj_vel = self->objects + 3 * k_n;
            double *obj_committed = self->objects + 6 * k_n;
            unsigned char *obj_coop = self->flags, *obj_mobile = self->flags + k_n;
            int k = 0;
            for (Py_ssize_t s = 0; s < k_n; s++) {
                if (!valid[u * k_n + s]) continue;
                long long body = index[u * k_n + s];
                if (body < 0 || body >= b_n) {
                    PyErr_SetString(PyExc_ValueError, "index: a body out of range");
                    goto done;
                }
                memcpy(obj_pos + 3 * k, body_pos + 3 * (e * b_n + body), 3 * sizeof(double));
                memcpy(obj_vel + 3 * k, body_vel + 3 * (e * b_n + body), 3 * sizeof(double));
                obj_coop[k] = coop[body];
                obj_mobile[k] = mobile[e * b_n + body];
                for (int j = 0; j < 3; j++)
                    obj_committed[3 * k + j] = braking_path && body < m_n ? self->committed[3 * body + j] : NAN;
                k++;
            }
            cs_objects objects = {k, obj_pos, obj_vel, obj_coop, obj_mobile, obj_committed};
            cs_result r;
            if (corridor[u] < 0 || corridor[u] >= n_corr[e]) {
                PyErr_Format(PyExc_ValueError, "corridor[%zd, %zd] = %lld: out of range [0, %lld)", e, m,
                             corridor[u], n_corr[e]);
                goto done;
            }
            int code = cs_filter(&self->shield, &route, (int)corridor[u], pos + 3 * u, vel + 3 * u,
                                 a_nom + 3 * u, &objects, closed_form, &ws, &r);
            if (code != CS_OK) {
                raise_batch(code, e, m, pos + 3 * u, vel + 3 * u, index + u * k_n, valid + u * k_n, k_n,
                            body_pos + 3 * e * b_n, body_vel + 3 * e * b_n);
                goto done;
            }
            outcome[u] = (signed char)r.outcome;
            rows[u] = r.rows;
            sigma[u] = r.sigma;
            total_us += r.closed_form_us;
            if (r.outcome == CS_NOMINAL || r.outcome == CS_CLOSED_FORM || r.outcome == CS_RECOVERY ||
                r.outcome == CS_BLENDED || r.outcome == CS_BRAKING || r.outcome == CS_BRAKING_UNSAFE ||
                r.outcome == CS_RECOVERING) {
                memcpy(accel + 3 * u, r.accel, sizeof(r.accel));
                if (braking_path) memcpy(self->committed + 3 * m, r.flown, sizeof(r.flown));
            }
        }
    }
    out = PyFloat_FromDouble(total_us);
done:
    release(&b);
    return out;
}

static PyMethodDef shield_methods[] = {
    {"filter", (PyCFunction)shield_filter, METH_VARARGS,
     "filter(route, corridor, pos, vel, accel_nominal, obj_pos, obj_vel, cooperative, mobile, closed_form) "
     "-> (outcome, ax, ay, az, sigma, rows, closed_form_us, problem, flown, blend): cs_filter; problem (g, h, soft, "
     "is_object as bytes) for the outcomes needs_solver and closed_form_rejected, else None; flown (fx, fy, fz) "
     "the step the dynamics fly (braking path; else accel), blend cs_result.blend.  Optional "
     "arguments: the objects' committed commands (K, 3) or None (braking path), and exhaustive "
     "(cs_workspace.exhaustive: every object visited in order, the same command)."},
    {"build_problem", (PyCFunction)shield_build_problem, METH_VARARGS,
     "build_problem(route, corridor, pos, vel, accel_nominal, obj_pos, obj_vel, cooperative, mobile) -> "
     "(g, h, soft, is_object) as bytes: cs_build_problem."},
    {"closed_form", (PyCFunction)shield_closed_form, METH_VARARGS,
     "closed_form(g, h, soft, a_nominal, is_object=None) -> (ax, ay, az, sigma) or None: cs_closed_form "
     "(is_object: the rows of sensed objects, for the working set of a problem with many)."},
    {"recheck", (PyCFunction)shield_recheck, METH_VARARGS,
     "recheck(route, corridor, pos, vel, accel, obj_pos, obj_vel, cooperative) -> bool: cs_recheck."},
    {"path_safe", (PyCFunction)shield_path_safe, METH_VARARGS,
     "path_safe(route, corridor, pos, vel, accel, obj_pos, obj_vel, cooperative, mobile, committed or None, "
     "with_mobile) -> bool: cs_path_safe."},
    {"backup", (PyCFunction)shield_backup, METH_VARARGS,
     "backup(route, (x, y, z), (vx, vy, vz)) -> (ax, ay, az): cs_backup."},
    {"state_safe", (PyCFunction)shield_state_safe, METH_VARARGS,
     "state_safe(route, corridor, pos, vel, obj_pos, obj_vel, cooperative, mobile) -> bool: cs_state_safe."},
    {"inside_route", (PyCFunction)shield_inside_route, METH_VARARGS,
     "inside_route(route, corridor, points (n, 3), out (n,) bool) -> None: cs_inside_route per point."},
    {"filter_batch", (PyCFunction)shield_filter_batch, METH_VARARGS,
     "filter_batch(routes, n_corridors, pos, vel, accel_nominal, corridor, flying, index, valid, body_pos, "
     "body_vel, body_cooperative, body_mobile, closed_form, accel, outcome, sigma, rows) -> closed_form_us: "
     "cs_filter for every flying UAV (outputs written in place)."},
    {NULL, NULL, 0, NULL}};

static PyObject *shield_derived(ShieldObject *self, void *closure) {
    (void)closure;
    if (!ready(self)) return NULL;
    const cs_shield *s = &self->shield;
    PyObject *normals = PyTuple_New(s->n_accel);
    if (!normals) return NULL;
    for (int i = 0; i < s->n_accel; i++) {
        PyObject *row =
            Py_BuildValue("(ddd)", s->accel_normals[i][0], s->accel_normals[i][1], s->accel_normals[i][2]);
        if (!row) {
            Py_DECREF(normals);
            return NULL;
        }
        PyTuple_SET_ITEM(normals, i, row);
    }
    return Py_BuildValue("{s:N,s:d,s:d,s:d,s:d}", "accel_normals", normals, "accel_offset", s->accel_offset,
                         "v_cap", s->v_cap, "kappa", s->kappa, "t_stop", s->t_stop);
}

static PyGetSetDef shield_getset[] = {
    {"derived", (getter)shield_derived, NULL,
     "What cs_shield_init derived: accel_normals, accel_offset (m/s^2), v_cap (m/s), kappa (1/s), "
     "t_stop (s).",
     NULL},
    {NULL, NULL, NULL, NULL, NULL}};

static PyTypeObject ShieldType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "corridor_safe.shields._core.Shield",
    .tp_basicsize = sizeof(ShieldObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc =
        "Shield(**settings): the C shield core with its workspace; settings are the fields of cs_settings.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)shield_init,
    .tp_dealloc = (destructor)shield_dealloc,
    .tp_methods = shield_methods,
    .tp_getset = shield_getset,
};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_core",
                                    "The CPython binding of the C shield core.", -1, NULL};

PyMODINIT_FUNC PyInit__core(void) {
    if (PyType_Ready(&ShieldType) < 0) return NULL;
    if (!shield_input_error) {
        PyObject *errors = PyImport_ImportModule("corridor_safe.core.errors");
        if (!errors) return NULL;
        shield_input_error = PyObject_GetAttrString(errors, "ShieldInputError");
        Py_DECREF(errors);
        if (!shield_input_error) return NULL;
    }
    PyObject *m = PyModule_Create(&module);
    if (!m) return NULL;
    PyObject *min_ring_facet_deg = PyFloat_FromDouble(CS_MIN_RING_FACET_DEG);
    int added = min_ring_facet_deg && PyModule_AddObjectRef(m, "MIN_RING_FACET_DEG", min_ring_facet_deg) == 0;
    Py_XDECREF(min_ring_facet_deg);
    if (!added || PyModule_AddObjectRef(m, "Shield", (PyObject *)&ShieldType) < 0 ||
        PyModule_AddIntConstant(m, "PACKED_CORRIDOR", PACKED_CORRIDOR) < 0 ||
        PyModule_AddIntConstant(m, "NOMINAL", CS_NOMINAL) < 0 ||
        PyModule_AddIntConstant(m, "CLOSED_FORM", CS_CLOSED_FORM) < 0 ||
        PyModule_AddIntConstant(m, "RECOVERY", CS_RECOVERY) < 0 ||
        PyModule_AddIntConstant(m, "NEEDS_SOLVER", CS_NEEDS_SOLVER) < 0 ||
        PyModule_AddIntConstant(m, "CLOSED_FORM_REJECTED", CS_CLOSED_FORM_REJECTED) < 0 ||
        PyModule_AddIntConstant(m, "NOMINAL_NOT_FINITE", CS_NOMINAL_NOT_FINITE) < 0 ||
        PyModule_AddIntConstant(m, "BLENDED", CS_BLENDED) < 0 ||
        PyModule_AddIntConstant(m, "BRAKING", CS_BRAKING) < 0 ||
        PyModule_AddIntConstant(m, "BRAKING_UNSAFE", CS_BRAKING_UNSAFE) < 0 ||
        PyModule_AddIntConstant(m, "RECOVERING", CS_RECOVERING) < 0 ||
        PyModule_AddIntConstant(m, "LINEAR_BRAKING", CS_LINEAR_BRAKING) < 0 ||
        PyModule_AddIntConstant(m, "BRAKING_PATH", CS_BRAKING_PATH) < 0 ||
        PyModule_AddIntConstant(m, "MAX_TUBE_FACETS", CS_MAX_TUBE_FACETS) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
