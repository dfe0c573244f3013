/* corridor_shield: the shield's rows, closed-form QP and checks (see corridor_shield.h for the contract).

   The safe set and why it is invariant (dt = 1 s): the backup B(v) = -kappa v brings a UAV to rest at
   p + T_b v, T_b = (1 - kappa dt / 2) dt / kappa, along its *stop segment* [p, p + T_b v].  The next
   position p+ = p + v dt + a dt^2 / 2 and the next stop point p+ + T_b v+ = p + (dt + T_b) v +
   (dt^2 / 2 + T_b dt) a are affine in a; the rows ask both to lie in a convex polyhedron inside the route
   and, per sensed object, beyond a plane separating the relative stop segment from the object. */

#include "corridor_shield.h"

#include <limits.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#define PI 3.14159265358979323846
#define SEGMENT_PROBES 9     /* points of the stop segment at which a torus's inner cones are probed */
#define ROUTE_LOOKAHEAD 4    /* corridors of the inside-route test: the current one and three after it */
#define HANDOVER_LOOKAHEAD 3 /* the simulator's corridors: the current one and two after it, for its breach test
                                and its hand-over (end planes passed in a step); the braking path's window */
#define ESCAPE_TURN_SHARE 0.7 /* of a_max: the turning backup least_harm also judges escapes with */
#define SENSED_BUCKETS 128 /* bound_sensed's buckets of sensed objects by key, */
#define SENSED_BUCKET 0.1  /* each this wide (m) */

static inline double dot(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
static double clip(double x, double lo, double hi) { return x < lo ? lo : (x > hi ? hi : x); }
static double larger(double a, double b) { return a > b ? a : b; }

/* 1 when the n numbers at x are all finite (no NaN, no infinity). */
static int all_finite(const double *x, size_t n) {
    for (size_t i = 0; i < n; i++)
        if (!isfinite(x[i])) return 0;
    return 1;
}

/* ------------------------------------------------------------------ settings */
static int bad(const char **bad_field, const char *name) {
    if (bad_field) *bad_field = name;
    return CS_ERR_SETTINGS;
}

/* Solve m x = 1 (m: three rows of normals) by Cramer's rule; 0 when |det| < 1e-9. */
static int solve_ones(double m[3][3], double x[3]) {
    double c0 = m[1][1] * m[2][2] - m[1][2] * m[2][1];
    double c1 = m[1][2] * m[2][0] - m[1][0] * m[2][2];
    double c2 = m[1][0] * m[2][1] - m[1][1] * m[2][0];
    double det = m[0][0] * c0 + m[0][1] * c1 + m[0][2] * c2;
    if (fabs(det) < 1e-9) return 0;
    double cols[3][3];
    for (int j = 0; j < 3; j++) {
        memcpy(cols, m, sizeof(cols));
        for (int i = 0; i < 3; i++) cols[i][j] = 1.0;
        double d = cols[0][0] * (cols[1][1] * cols[2][2] - cols[1][2] * cols[2][1]) -
                   cols[0][1] * (cols[1][0] * cols[2][2] - cols[1][2] * cols[2][0]) +
                   cols[0][2] * (cols[1][0] * cols[2][1] - cols[1][1] * cols[2][0]);
        x[j] = d / det;
    }
    return 1;
}

/* Unit normals of {x : N x <= 1} inside the unit ball's cube directions (14: faces and corners, 26: faces,
   edges and corners), in itertools.product((-1, 0, 1), repeat=3) order, and the polytope's circumradius. */
static double ball_polytope(int faces, double normals[26][3], int *count) {
    int n = 0;
    for (int a = -1; a <= 1; a++)
        for (int b = -1; b <= 1; b++)
            for (int c = -1; c <= 1; c++) {
                int nonzero = (a != 0) + (b != 0) + (c != 0);
                if (nonzero == 0 || (faces == 14 && nonzero == 2)) continue;
                double len = sqrt((double)(a * a + b * b + c * c));
                normals[n][0] = a / len;
                normals[n][1] = b / len;
                normals[n][2] = c / len;
                n++;
            }
    *count = n;
    double circum = 0.0;
    for (int i = 0; i < n; i++)
        for (int j = i + 1; j < n; j++)
            for (int k = j + 1; k < n; k++) {
                double m[3][3], x[3];
                memcpy(m[0], normals[i], sizeof(m[0]));
                memcpy(m[1], normals[j], sizeof(m[1]));
                memcpy(m[2], normals[k], sizeof(m[2]));
                if (!solve_ones(m, x)) continue;
                int inside = 1;
                for (int r = 0; r < n && inside; r++) inside = dot(normals[r], x) <= 1.0 + 1e-9;
                if (inside) circum = larger(circum, sqrt(dot(x, x)));
            }
    return circum;
}

int cs_shield_init(cs_shield *shield, const cs_settings *s, const char **bad_field) {
    if (!shield || !s) return CS_ERR_ARGUMENT;
    if (!(s->dt > 0.0 && isfinite(s->dt))) return bad(bad_field, "dt");
    if (!(s->a_max > 0.0 && isfinite(s->a_max))) return bad(bad_field, "a_max");
    if (!(s->v_max > 0.0 && isfinite(s->v_max))) return bad(bad_field, "v_max");
    if (!(s->collision_distance > 0.0 && isfinite(s->collision_distance)))
        return bad(bad_field, "collision_distance");
    if (!(s->sensing_radius > 0.0 && isfinite(s->sensing_radius))) return bad(bad_field, "sensing_radius");
    if (!(s->tube_radius > 0.0 && isfinite(s->tube_radius))) return bad(bad_field, "tube_radius");
    if (!(s->wall_margin >= 0.0 && s->wall_margin < s->tube_radius)) return bad(bad_field, "wall_margin");
    if (!(s->collision_margin >= 0.0 && isfinite(s->collision_margin)))
        return bad(bad_field, "collision_margin");
    if (s->sensing_guarantee != 0 && s->sensing_guarantee != 1) return bad(bad_field, "sensing_guarantee");
    if (!(s->sensing_margin >= 0.0 && isfinite(s->sensing_margin))) return bad(bad_field, "sensing_margin");
    if (s->accel_faces != 14 && s->accel_faces != 26) return bad(bad_field, "accel_faces");
    if (s->tube_facets < 3 || s->tube_facets > CS_MAX_TUBE_FACETS) return bad(bad_field, "tube_facets");
    if (!(s->ring_facet_deg >= CS_MIN_RING_FACET_DEG && s->ring_facet_deg < 90.0))
        return bad(bad_field, "ring_facet_deg");
    if (!(s->slack_weight > 0.0 && isfinite(s->slack_weight))) return bad(bad_field, "slack_weight");
    if (!(s->accept_tol >= 0.0 && isfinite(s->accept_tol))) return bad(bad_field, "accept_tol");
    if (!(s->geometry_tol >= 0.0 && isfinite(s->geometry_tol))) return bad(bad_field, "geometry_tol");
    if (s->max_candidate_rows < 1) return bad(bad_field, "max_candidate_rows");
    if (s->initial_pool_rows < 1) return bad(bad_field, "initial_pool_rows");
    if (s->search_steps < 0) return bad(bad_field, "search_steps");
    if (!(s->closed_form_tol >= 0.0 && isfinite(s->closed_form_tol)))
        return bad(bad_field, "closed_form_tol");
    if (s->in_step_samples < 2) return bad(bad_field, "in_step_samples");
    if (s->safe_set != CS_LINEAR_BRAKING && s->safe_set != CS_BRAKING_PATH) return bad(bad_field, "safe_set");
    if (!(s->body_radius >= 0.0 && s->body_radius + s->wall_margin < s->tube_radius))
        return bad(bad_field, "body_radius");
    if (!(s->path_spacing > 0.0 && s->path_spacing < s->tube_radius - s->wall_margin - s->body_radius))
        return bad(bad_field, "path_spacing");
    if (s->blend_steps < 0 || s->blend_steps > 60) return bad(bad_field, "blend_steps");
    if (!(s->backup_turn_share >= 0.0 && s->backup_turn_share <= 0.9)) return bad(bad_field, "backup_turn_share");
    memset(shield, 0, sizeof(*shield));
    shield->settings = *s;
    double circum = ball_polytope(s->accel_faces, shield->accel_normals, &shield->n_accel);
    double h_a = s->a_max / circum;
    double d = s->collision_distance + s->collision_margin, v_cap = s->v_max;
    if (s->sensing_guarantee) {
        /* An object unsensed now is farther than R_s; after one step the UAV has moved up to
           v_cap dt + a_max dt^2 / 2 and its new stop segment reaches T_b v_cap beyond that, so
           (dt + T_b) v_cap <= R_s - margin - D - a_max dt^2 / 2 keeps it >= D from the new segment.
           With kappa = h_a / v_cap, T_b = v_cap / h_a - dt / 2:  v_cap^2 / h_a + v_cap dt / 2 = reach. */
        double reach = s->sensing_radius - s->sensing_margin - d - 0.5 * s->a_max * s->dt * s->dt;
        if (!(reach > 0.0)) return bad(bad_field, "sensing_margin");
        double half = 0.5 * s->dt;
        double guaranteed = 0.5 * h_a * (-half + sqrt(half * half + 4.0 * reach / h_a));
        v_cap = s->v_max < guaranteed ? s->v_max : guaranteed;
    }
    /* The speed row's bound sqrt(v_cap^2 - a_max^2) must be real, and the row absent at rest. */
    if (!(v_cap > s->a_max * s->dt && v_cap >= s->a_max))
        return bad(bad_field, v_cap < s->v_max ? "sensing_margin" : "v_max");
    double kappa = h_a / v_cap; /* the strongest linear braking the polytope admits at v_cap */
    shield->accel_offset = h_a;
    shield->v_cap = v_cap;
    shield->kappa = kappa;
    shield->t_stop = (1.0 - 0.5 * kappa * s->dt) * s->dt / (kappa * s->dt);
    shield->row_distance = d;
    shield->tube_inner_radius = s->tube_radius - s->wall_margin;
    for (int i = 0; i < s->tube_facets; i++) { /* the signs build_shape tests, facet by facet */
        double radial = cos(2.0 * PI * (i + 0.5) / s->tube_facets);
        shield->n_outer_facets += radial > 0.0;
        shield->n_inner_facets += radial < 0.0;
    }
    return CS_OK;
}

/* ------------------------------------------------------------------ route */
static int corridor_ok(const cs_corridor *c) {
    for (int j = 0; j < 3; j++)
        if (!isfinite(c->origin[j]) || !isfinite(c->end_center[j])) return 0;
    for (int j = 0; j < 9; j++)
        if (!isfinite(c->rotation[j])) return 0;
    if (!(c->tube_radius > 0.0 && isfinite(c->tube_radius))) return 0;
    if (c->kind == CS_CYLINDER) return c->length > 0.0 && isfinite(c->length);
    if (c->kind == CS_TORUS)
        return c->angle > 0.0 && c->angle <= 2.0 * PI && c->major_radius > c->tube_radius &&
               isfinite(c->major_radius);
    return 0;
}

int cs_route_check(const cs_route *route) {
    if (!route || !route->corridors || route->n_corridors < 1) return CS_ERR_ROUTE;
    for (int k = 0; k < route->n_corridors; k++)
        if (!corridor_ok(&route->corridors[k])) return CS_ERR_ROUTE;
    return CS_OK;
}

/* Local coordinates rotation^T (p - origin). */
static void to_local(const cs_corridor *c, const double *p, double local[3]) {
    double d0 = p[0] - c->origin[0], d1 = p[1] - c->origin[1], d2 = p[2] - c->origin[2];
    const double *r = c->rotation;
    local[0] = r[0] * d0 + r[3] * d1 + r[6] * d2;
    local[1] = r[1] * d0 + r[4] * d1 + r[7] * d2;
    local[2] = r[2] * d0 + r[5] * d1 + r[8] * d2;
}

/* rotation v: a local vector in global coordinates. */
static void to_global(const cs_corridor *c, const double *v, double out[3]) {
    const double *r = c->rotation;
    for (int i = 0; i < 3; i++) out[i] = r[3 * i] * v[0] + r[3 * i + 1] * v[1] + r[3 * i + 2] * v[2];
}

/* Polar angle from a torus's start plane (rad), wrapped to [mu/2 - pi, mu/2 + pi). */
static double torus_polar(double x, double y, double mu) {
    double alpha0 = 0.5 * PI - mu;
    double m = fmod(atan2(y, x) - alpha0 - 0.5 * mu + PI, 2.0 * PI);
    if (m < 0.0) m += 2.0 * PI;
    return m - PI + 0.5 * mu;
}

int cs_span_and_wall(const cs_corridor *c, const double point[3], double *progress, double *span,
                     double *wall) {
    if (!c || !point || !progress || !span || !wall) return CS_ERR_ARGUMENT;
    double q[3];
    to_local(c, point, q);
    double rho = hypot(q[0], q[1]), centre;
    if (c->kind == CS_TORUS) {
        *progress = c->major_radius * torus_polar(q[0], q[1], c->angle);
        *span = c->major_radius * c->angle;
        centre = hypot(rho - c->major_radius, q[2]);
    } else {
        *progress = q[2] + 0.5 * c->length;
        *span = c->length;
        centre = rho;
    }
    *wall = c->tube_radius - centre;
    return CS_OK;
}

/* Point x against the route's final end plane: `along` the last corridor's end tangent from its end centre
   (m, > 0 past the plane) and the distance from the straight extension of its tube's axis (m). */
static void beyond_final_plane(const cs_route *route, const double *x, double *along, double *lateral) {
    const cs_corridor *c = &route->corridors[route->n_corridors - 1];
    double end_t[3], rel[3] = {x[0] - c->end_center[0], x[1] - c->end_center[1], x[2] - c->end_center[2]};
    if (c->kind == CS_TORUS) {
        end_t[0] = -c->rotation[0]; end_t[1] = -c->rotation[3]; end_t[2] = -c->rotation[6];
    } else {
        end_t[0] = c->rotation[2]; end_t[1] = c->rotation[5]; end_t[2] = c->rotation[8];
    }
    *along = dot(rel, end_t);
    double lat[3] = {rel[0] - *along * end_t[0], rel[1] - *along * end_t[1], rel[2] - *along * end_t[2]};
    *lateral = sqrt(dot(lat, lat));
}

int cs_inside_route(const cs_shield *shield, const cs_route *route, int corridor, const double p[3]) {
    if (!shield || !route || !route->corridors || !p || corridor < 0 || corridor >= route->n_corridors)
        return 0;
    if (!all_finite(p, 3)) return 0;
    double tol = shield->settings.geometry_tol;
    int last = route->n_corridors - 1;
    int stop = corridor + ROUTE_LOOKAHEAD - 1 < last ? corridor + ROUTE_LOOKAHEAD - 1 : last;
    for (int k = corridor; k <= stop; k++) {
        double progress, span, wall;
        cs_span_and_wall(&route->corridors[k], p, &progress, &span, &wall);
        if (wall >= -tol && progress >= -tol && progress <= span + tol) return 1;
    }
    /* arrived: past the final end plane, in the tube's extension */
    if (corridor + ROUTE_LOOKAHEAD - 1 >= last) {
        double along, lateral;
        beyond_final_plane(route, p, &along, &lateral);
        if (along > 0.0 && lateral <= route->corridors[last].tube_radius) return 1;
    }
    return 0;
}

/* ------------------------------------------------------------------ workspace */
/* The constant part of one corridor's rows (global frame): wall planes wall_g . q <= wall_h (a cylinder's
   inscribed tube polygon; a torus's outer half over angular facets), a torus's inner cones
   rho < cone_c0 + cone_k z about its ring axis, and the straight tube continuing a torus beyond its end. */
typedef struct {
    const cs_corridor *corridor;
    double stretch; /* arc length per distance on the inner side of a torus (1 for a cylinder) */
    double start_center[3], start_tangent[3];
    int n_wall, n_cone, n_straight;
    double *wall_g, *wall_h, *cone_c0, *cone_k, *straight_g, *straight_h;
} shape;

typedef struct {
    unsigned char *next, *end;
} arena;

static void *take(arena *a, size_t bytes) {
    bytes = (bytes + 7u) & ~(size_t)7u;
    if ((size_t)(a->end - a->next) < bytes) return NULL;
    void *p = a->next;
    a->next += bytes;
    return p;
}

static arena arena_of(cs_workspace *ws) {
    arena a;
    uintptr_t start = ((uintptr_t)ws->memory + 7u) & ~(uintptr_t)7u;
    a.next = (unsigned char *)start;
    a.end = (unsigned char *)ws->memory + ws->bytes;
    if (a.next > a.end) a.next = a.end;
    return a;
}

/* Facet counts of one corridor's shape. */
typedef struct {
    int n_wall, n_cone, n_straight;
} shape_counts;

static int angular_facets(const cs_shield *shield, double angle) {
    double psi = shield->settings.ring_facet_deg * PI / 180.0;
    double n = ceil(angle / (2.0 * psi)); /* <= 1800: angle <= 2 pi (cs_route_check), psi >= 0.1 deg */
    return n >= 1.0 ? (int)n : 1;
}

static shape_counts counts_of(const cs_shield *shield, const cs_corridor *c) {
    shape_counts n;
    int nf = shield->settings.tube_facets;
    if (c->kind == CS_TORUS) {
        n.n_wall = (angular_facets(shield, c->angle) + 1) * shield->n_outer_facets;
        n.n_cone = shield->n_inner_facets;
        n.n_straight = nf;
    } else {
        n.n_wall = nf;
        n.n_cone = 0;
        n.n_straight = 0;
    }
    return n;
}

/* Size arithmetic saturating at SIZE_MAX, which stands for "does not fit" (no workspace is that large). */
static size_t add_sizes(size_t a, size_t b) { return a > SIZE_MAX - b ? SIZE_MAX : a + b; }
static size_t mul_sizes(size_t a, size_t b) { return b != 0 && a > SIZE_MAX / b ? SIZE_MAX : a * b; }
static size_t bytes_of(size_t n) { return n > SIZE_MAX - 7u ? SIZE_MAX : (n + 7u) & ~(size_t)7u; }
static size_t doubles(size_t n) { return bytes_of(mul_sizes(n, sizeof(double))); }

/* Workspace of the closed form over n rows (the sigma row included in n). */
static int pool_capacity(const cs_settings *s) {
    int a = s->initial_pool_rows + 1, b = s->max_candidate_rows;
    return (a > b ? a : b) + 1;
}

static size_t closed_form_bytes(const cs_shield *shield, size_t n) {
    size_t pool = (size_t)pool_capacity(&shield->settings);
    /* A, W (4 each), excess, row_worst, cross (pool), order, pool */
    size_t four = doubles(mul_sizes(4, n)), one = doubles(n);
    size_t total = add_sizes(add_sizes(four, four), add_sizes(one, one));
    total = add_sizes(total, doubles(mul_sizes(pool, n)));
    total = add_sizes(total, bytes_of(mul_sizes(n, sizeof(int))));
    return add_sizes(total, bytes_of(pool * sizeof(int)) + 64);
}

/* Rows, before pruning, of the whole route (an upper bound for any corridor and stop segment). */
static size_t raw_rows(const cs_shield *shield, const cs_route *route, int n_objects, size_t *shape_doubles) {
    size_t rows = add_sizes(2 + (size_t)route->n_corridors, mul_sizes(2, (size_t)n_objects));
    size_t straight = 0, store = 0;
    for (int k = 0; k < route->n_corridors; k++) { /* per corridor: counts < 2^21 (the facet bounds) */
        shape_counts n = counts_of(shield, &route->corridors[k]);
        rows = add_sizes(rows, 2 * ((size_t)n.n_wall + (size_t)n.n_cone));
        if ((size_t)n.n_straight > straight) straight = n.n_straight;
        store = add_sizes(store, 4 * ((size_t)n.n_wall + (size_t)n.n_straight) + 2 * (size_t)n.n_cone);
    }
    if (shape_doubles) *shape_doubles = store;
    return add_sizes(rows, 2 * straight);
}

/* The closed form's working set (cs_closed_form): a problem of more than CF_ROUND_ROWS object rows is
   solved on every other row plus at most CF_ROUNDS rounds of up to CF_ROUND_ROWS object rows added. */
#define CF_ROUND_ROWS 48
#define CF_ROUNDS 8
#define CF_WHOLE_AFTER_DECLINE 512 /* rows up to which a decline on the working set tries every row */

/* Workspace of the working-set closed form over n problem rows: membership flags, the selection heap, the
   subproblem's rows and the closed form over them. */
static size_t working_set_bytes(const cs_shield *shield, size_t n) {
    size_t total = add_sizes(bytes_of(n), bytes_of(CF_ROUND_ROWS * sizeof(int)) + doubles(CF_ROUND_ROWS));
    total = add_sizes(total, add_sizes(doubles(mul_sizes(4, n)), mul_sizes(2, bytes_of(n))));
    return add_sizes(total, add_sizes(closed_form_bytes(shield, n + 1), 64));
}

/* Workspace of cs_closed_form over n problem rows (the sigma row added). */
static size_t closed_form_call_bytes(const cs_shield *shield, size_t n) {
    size_t whole = closed_form_bytes(shield, n + 1);
    if (n <= CF_ROUND_ROWS) return whole;
    size_t set = working_set_bytes(shield, n);
    return set > whole ? set : whole;
}

size_t cs_closed_form_bytes(const cs_shield *shield, int n_rows) {
    if (!shield || n_rows < 0) return 0;
    return closed_form_call_bytes(shield, (size_t)n_rows);
}

size_t cs_workspace_bytes(const cs_shield *shield, const cs_route *route, int max_objects) {
    if (!shield || cs_route_check(route) != CS_OK || max_objects < 0) return 0;
    size_t store, raw = raw_rows(shield, route, max_objects, &store);
    size_t rows = raw + (size_t)shield->n_accel + 1; /* problem rows are counted in int */
    if (raw > (size_t)INT_MAX - (size_t)shield->n_accel - 2) return 0;
    /* per corridor: its shape record, a stop-only flag, and six arrays each rounded up by one entry */
    size_t shapes = add_sizes(mul_sizes((size_t)route->n_corridors, sizeof(shape) + 8 + 8 * sizeof(double)),
                              doubles(store));
    shapes = add_sizes(shapes, doubles(2 * (size_t)shield->settings.tube_facets));
    size_t total = add_sizes(shapes, add_sizes(doubles(mul_sizes(4, raw)), mul_sizes(2, bytes_of(raw))));
    total = add_sizes(total, add_sizes(doubles(mul_sizes(4, rows)), mul_sizes(2, bytes_of(rows))));
    total = add_sizes(total, add_sizes(closed_form_call_bytes(shield, rows), 256));
    if (shield->settings.safe_set == CS_BRAKING_PATH) { /* bound_sensed's arrays */
        size_t n = (size_t)max_objects;
        total = add_sizes(total, add_sizes(mul_sizes(3, doubles(n)), bytes_of(mul_sizes(n, sizeof(int)))));
        total = add_sizes(total, bytes_of((SENSED_BUCKETS + 1) * sizeof(int)));
    }
    return total == SIZE_MAX ? 0 : total;
}

/* ------------------------------------------------------------------ corridor shapes */

/* cos and sin of the polygon's facet normal angles 2 pi (i + 1/2) / n, i < n (in the tube's
   cross-section). */
static void facet_directions(int n, double *cos_sin) {
    for (int i = 0; i < n; i++) {
        double ang = 2.0 * PI * (i + 0.5) / n;
        cos_sin[2 * i] = cos(ang);
        cos_sin[2 * i + 1] = sin(ang);
    }
}

/* Planes of the polygon inscribed in the tube of radius r_in along axis columns (ax, ay) through centre. */
static void tube_planes(const cs_shield *shield, const double *facets, const double *ax, const double *ay,
                        const double *centre, double *g, double *h) {
    int nf = shield->settings.tube_facets;
    double bound = shield->tube_inner_radius * cos(PI / nf);
    for (int i = 0; i < nf; i++) {
        double ca = facets[2 * i], sa = facets[2 * i + 1];
        double *gi = g + 3 * i;
        for (int j = 0; j < 3; j++) gi[j] = ca * ax[j] + sa * ay[j];
        h[i] = bound + dot(gi, centre);
    }
}

/* The shape of corridor c; ``facets``: facet_directions of the tube polygon. */
static int build_shape(const cs_shield *shield, const double *facets, const cs_corridor *c, arena *a,
                       shape *s) {
    shape_counts n = counts_of(shield, c);
    s->corridor = c;
    s->n_wall = n.n_wall;
    s->n_cone = n.n_cone;
    s->n_straight = n.n_straight;
    s->wall_g = take(a, sizeof(double) * 3 * (size_t)n.n_wall);
    s->wall_h = take(a, sizeof(double) * (size_t)n.n_wall);
    s->cone_c0 = take(a, sizeof(double) * (size_t)(n.n_cone + 1));
    s->cone_k = take(a, sizeof(double) * (size_t)(n.n_cone + 1));
    s->straight_g = take(a, sizeof(double) * 3 * (size_t)(n.n_straight + 1));
    s->straight_h = take(a, sizeof(double) * (size_t)(n.n_straight + 1));
    if (!s->wall_g || !s->wall_h || !s->cone_c0 || !s->cone_k || !s->straight_g || !s->straight_h)
        return CS_ERR_WORKSPACE;
    const double *r = c->rotation;
    double ex[3] = {r[0], r[3], r[6]}, ey[3] = {r[1], r[4], r[7]}, ez[3] = {r[2], r[5], r[8]};
    if (c->kind != CS_TORUS) {
        tube_planes(shield, facets, ex, ey, c->origin, s->wall_g, s->wall_h);
        s->stretch = 1.0;
        for (int j = 0; j < 3; j++) {
            s->start_center[j] = c->origin[j] - 0.5 * c->length * ez[j];
            s->start_tangent[j] = ez[j];
        }
        return CS_OK;
    }
    int nf = shield->settings.tube_facets;
    double b = shield->tube_inner_radius * cos(PI / nf), big_r = c->major_radius, angle = c->angle;
    double psi = shield->settings.ring_facet_deg * PI / 180.0, a0 = 0.5 * PI - angle;
    int n_ang = angular_facets(shield, angle);
    /* Outer half: al (w . (q - origin) / cos(psi) - R) + be ez . (q - origin) <= b over angular facets w
       at most 2 psi apart, both ends included (numpy.linspace's spacing). */
    double step = angle / n_ang, cos_psi = cos(psi);
    int row = 0;
    for (int wi = 0; wi <= n_ang; wi++) {
        double phi = a0 + (wi == n_ang ? angle : wi * step), cp = cos(phi), sp = sin(phi);
        double w[3] = {cp * ex[0] + sp * ey[0], cp * ex[1] + sp * ey[1], cp * ex[2] + sp * ey[2]};
        for (int i = 0; i < nf; i++) {
            double al = facets[2 * i], be = facets[2 * i + 1];
            if (!(al > 0.0)) continue;
            double *g = s->wall_g + 3 * row;
            for (int j = 0; j < 3; j++) g[j] = al / cos_psi * w[j] + be * ez[j];
            s->wall_h[row] = (b + al * big_r) + dot(g, c->origin);
            row++;
        }
    }
    /* Inner half: cones rho < c0 + k z about the ring axis. */
    int cone = 0;
    for (int i = 0; i < nf; i++) {
        double al = facets[2 * i], be = facets[2 * i + 1];
        if (!(al < 0.0)) continue;
        s->cone_c0[cone] = big_r - b / fabs(al);
        s->cone_k[cone] = be / fabs(al);
        cone++;
    }
    /* The straight tube beyond the end plane: frame (radial ey, ring axis ez, end tangent -ex). */
    tube_planes(shield, facets, ey, ez, c->end_center, s->straight_g, s->straight_h);
    s->stretch = big_r / (big_r - c->tube_radius);
    double start_local[3] = {big_r * cos(a0), big_r * sin(a0), 0.0},
           tangent_local[3] = {-sin(a0), cos(a0), 0.0};
    to_global(c, start_local, s->start_center);
    for (int j = 0; j < 3; j++) s->start_center[j] += c->origin[j];
    to_global(c, tangent_local, s->start_tangent);
    return CS_OK;
}

/* ------------------------------------------------------------------ rows */
typedef struct {
    double *g, *h;
    unsigned char *soft, *object;
    int n;
} rows;

static void add_row(rows *r, double g0, double g1, double g2, double h, unsigned char soft,
                    unsigned char object) {
    double *g = r->g + 3 * r->n;
    g[0] = g0;
    g[1] = g1;
    g[2] = g2;
    r->h[r->n] = h;
    r->soft[r->n] = soft;
    r->object[r->n] = object;
    r->n++;
}

/* Planes (g, h) held by the point q0 + c a:  (c g) . a <= h - g . q0. */
static void add_planes(rows *r, const double *g, const double *h, int n, const double *q0, double c) {
    for (int i = 0; i < n; i++) {
        const double *gi = g + 3 * i;
        add_row(r, c * gi[0], c * gi[1], c * gi[2], h[i] - dot(gi, q0), 0, 0);
    }
}

/* Rows keeping the points q0 + c a out of a torus's inner cones: each cone's tangent plane along the
   meridian of the current stop segment [seg0, seg1] closest to it (a plane that never admits a point of
   the cone, wherever it is taken). */
static void torus_inner_rows(rows *r, const shape *s, double q0[2][3], const double c[2], const double *seg0,
                             const double *seg1) {
    const cs_corridor *cor = s->corridor;
    const double *rot = cor->rotation;
    double ex[3] = {rot[0], rot[3], rot[6]}, ey[3] = {rot[1], rot[4], rot[7]},
           ez[3] = {rot[2], rot[5], rot[8]};
    double sx[SEGMENT_PROBES], sy[SEGMENT_PROBES], sz[SEGMENT_PROBES], rho[SEGMENT_PROBES];
    for (int i = 0; i < SEGMENT_PROBES; i++) {
        double f = (double)i / (SEGMENT_PROBES - 1), q[3];
        for (int j = 0; j < 3; j++) q[j] = seg0[j] + f * (seg1[j] - seg0[j]) - cor->origin[j];
        sx[i] = dot(ex, q);
        sy[i] = dot(ey, q);
        sz[i] = dot(ez, q);
        rho[i] = hypot(sx[i], sy[i]);
    }
    for (int p = 0; p < 2; p++) {
        double rel[3] = {q0[p][0] - cor->origin[0], q0[p][1] - cor->origin[1], q0[p][2] - cor->origin[2]};
        for (int f = 0; f < s->n_cone; f++) {
            int best = 0;
            double k = s->cone_k[f], low = rho[0] - k * sz[0];
            for (int i = 1; i < SEGMENT_PROBES; i++) {
                double v = rho[i] - k * sz[i];
                if (v < low) {
                    low = v;
                    best = i;
                }
            }
            double scale = rho[best] > 1e-9 ? rho[best] : 1e-9, normal[3];
            for (int j = 0; j < 3; j++) normal[j] = (sx[best] * ex[j] + sy[best] * ey[j]) / scale - k * ez[j];
            add_row(r, -c[p] * normal[0], -c[p] * normal[1], -c[p] * normal[2],
                    dot(rel, normal) - s->cone_c0[f], 0, 0);
        }
    }
}

/* Rows keeping the next position and next stop point inside the route: the intersection of the convex
   sets of every corridor the next stop segment may reach (a cylinder: its infinite tube; a torus: its
   outer facets and inner cones), and the current corridor's start plane.  A corridor entered from a torus
   bounds the next stop point only with its walls: the next stop segment lies in the torus's set, so it
   crosses the junction plane inside the end disc of radius r_in and runs from there to the stop point
   (into a cylinder both ends lie in the straight tube of radius r_in, convex; into a torus inside the
   ring's outer surface at r_in, also convex, and the inner cone rows, linear and held at both ends, hold
   along the segment).  Past the final end plane the set continues as the straight tube there.  Near a
   junction the next velocity may not point back across it (t_j . v+ >= 0). */
static int corridor_rows(const cs_shield *shield, const cs_route *route, int corridor, const double *pos,
                         const double *vel, arena *a, rows *r) {
    const cs_settings *st = &shield->settings;
    double dt = st->dt, t_stop = shield->t_stop;
    double c[2] = {0.5 * dt * dt, 0.5 * dt * dt + t_stop * dt};
    double q0[2][3], seg1[3];
    for (int j = 0; j < 3; j++) {
        q0[0][j] = pos[j] + vel[j] * dt;
        q0[1][j] = pos[j] + vel[j] * (dt + t_stop);
        seg1[j] = pos[j] + t_stop * vel[j];
    }
    double dilation = c[1] * st->a_max; /* how far one step can move the stop point */
    int n_left = route->n_corridors - corridor;
    shape *sh = take(a, sizeof(shape) * (size_t)n_left);
    unsigned char *stop_only = take(a, (size_t)n_left);
    double *facets = take(a, sizeof(double) * 2 * (size_t)st->tube_facets);
    if (!sh || !stop_only || !facets) return CS_ERR_WORKSPACE;
    facet_directions(st->tube_facets, facets);
    int spanned = 0, beyond_last = 0;
    for (;;) {
        int err = build_shape(shield, facets, &route->corridors[corridor + spanned], a, &sh[spanned]);
        if (err != CS_OK) return err;
        spanned++;
        const shape *s = &sh[spanned - 1];
        double p0, p1, span, wall;
        cs_span_and_wall(s->corridor, pos, &p0, &span, &wall);
        cs_span_and_wall(s->corridor, seg1, &p1, &span, &wall);
        /* Arc length grows faster than distance on the inner side of a torus: scale the dilation. */
        if (larger(p0, p1) + dilation * s->stretch <= span) break;
        if (spanned == n_left) {
            beyond_last = 1;
            break;
        }
    }
    stop_only[0] = 0;
    for (int k = 1; k < spanned; k++)
        stop_only[k] = sh[k - 1].corridor->kind == CS_TORUS && !stop_only[k - 1];
    int straight = beyond_last && sh[spanned - 1].corridor->kind == CS_TORUS;
    for (int p = 0; p < 2; p++) {
        for (int k = 0; k < spanned; k++)
            if (p == 1 || !stop_only[k]) add_planes(r, sh[k].wall_g, sh[k].wall_h, sh[k].n_wall, q0[p], c[p]);
        if (straight) {
            const shape *s = &sh[spanned - 1];
            add_planes(r, s->straight_g, s->straight_h, s->n_straight, q0[p], c[p]);
        }
    }
    for (int k = 0; k < spanned; k++)
        if (sh[k].corridor->kind == CS_TORUS) torus_inner_rows(r, &sh[k], q0, c, pos, seg1);
    const double *t = sh[0].start_tangent; /* start plane of the current corridor: t . (q - start) >= 0 */
    for (int p = 0; p < 2; p++) {
        double rel[3] = {q0[p][0] - sh[0].start_center[0], q0[p][1] - sh[0].start_center[1],
                         q0[p][2] - sh[0].start_center[2]};
        add_row(r, -c[p] * t[0], -c[p] * t[1], -c[p] * t[2], dot(rel, t), 0, 0);
    }
    for (int k = 1; k < spanned; k++) {
        const double *tk = sh[k].start_tangent;
        add_row(r, -dt * tk[0], -dt * tk[1], -dt * tk[2], dot(tk, vel), 0, 0);
    }
    return CS_OK;
}

/* Closest point to the origin of the segment [start, start + w]. */
static inline void closest_to_origin(const double *start, const double *w, double out[3]) {
    /* t = clip(-start . w / max(w . w, 1e-300), 0, 1), dividing only where the clip does not decide */
    double ww = dot(w, w), denom = ww > 1e-300 ? ww : 1e-300, num = -dot(start, w), t;
    if (num <= 0.0) t = 0.0;
    else if (num >= denom) t = 1.0;
    else t = num / denom;
    for (int j = 0; j < 3; j++) out[j] = start[j] + t * w[j];
}

/* Rows for sensed objects: first every object's next-position row, then its next-stop-point rows.  The
   separating plane comes from the closest point n of the relative stop segment to the object (the same
   for both UAVs of a cooperative pair); objects are assumed to follow: cooperative UAVs their own linear
   braking, static objects nothing, mobile objects their constant velocity (soft rows).  The UAV's
   deviation delta = a + kappa v covers ``share`` of the remaining margin (1/2 for a cooperative pair):
   -c n . a <= share (n . q - D) + c kappa n . v, q = rel_p + rel_v t - c kappa w (w: the UAV's own velocity
   for a mobile object, else rel_v). */
static void object_rows(const cs_shield *shield, const double *pos, const double *vel, const cs_objects *o,
                        rows *r) {
    double dt = shield->settings.dt, t_stop = shield->t_stop, kappa = shield->kappa, d = shield->row_distance;
    double c[2] = {0.5 * dt * dt, 0.5 * dt * dt + t_stop * dt}, t[2] = {dt, dt + t_stop};
    int first = r->n, k = o->count;
    for (int i = 0; i < k; i++) {
        const double *op = o->pos + 3 * i, *ov = o->vel + 3 * i;
        int mobile = o->mobile[i] != 0, coop = o->cooperative[i] != 0;
        double follow = (mobile || coop) ? 1.0 : 0.0, share = coop ? 0.5 : 1.0;
        double rp[3], rv[3], w[3], n[3], closest[3];
        for (int j = 0; j < 3; j++) {
            rp[j] = pos[j] - op[j];
            rv[j] = vel[j] - ov[j] * follow;
        }
        for (int j = 0; j < 3; j++) w[j] = (rp[j] + t_stop * rv[j]) - rp[j];
        closest_to_origin(rp, w, closest);
        double dist = sqrt(dot(closest, closest));
        if (dist <= 1e-9) { /* the segment passes through the object: away from it, else a fixed direction */
            double gap = sqrt(dot(rp, rp));
            if (gap > 1e-9) {
                for (int j = 0; j < 3; j++) n[j] = rp[j] / gap;
            } else {
                n[0] = 1.0;
                n[1] = 0.0;
                n[2] = 0.0;
            }
        } else {
            for (int j = 0; j < 3; j++) n[j] = closest[j] / dist;
        }
        double n_rel_v = dot(n, rv), n_vel = dot(n, vel), n_w = mobile ? n_vel : n_rel_v;
        /* row first + i: the next position's; first + k + i: the stop point's */
        for (int p = 0; p < 2; p++) {
            double h = share * (dot(n, rp) + t[p] * n_rel_v - c[p] * kappa * n_w - d) + c[p] * kappa * n_vel;
            r->n = first + p * k + i;
            add_row(r, -c[p] * n[0], -c[p] * n[1], -c[p] * n[2], h, (unsigned char)mobile, 1);
        }
    }
    r->n = first + 2 * k;
}

/* NULL or a count >= 0 with every array present and every position and velocity finite. */
static int objects_ok(const cs_objects *o) {
    if (!o || o->count == 0) return 1;
    if (o->count < 0 || !o->pos || !o->vel || !o->cooperative || !o->mobile) return 0;
    return all_finite(o->pos, 3 * (size_t)o->count) && all_finite(o->vel, 3 * (size_t)o->count);
}

static int build_problem(const cs_shield *shield, const cs_route *route, int corridor, const double *pos,
                         const double *vel, const double *a_nom, const cs_objects *objects, arena *a,
                         cs_problem *problem) {
    const cs_settings *st = &shield->settings;
    int n_obj = objects ? objects->count : 0;
    size_t cap = raw_rows(shield, route, n_obj, NULL);
    if (cap > (size_t)INT_MAX - (size_t)shield->n_accel - 2)
        return CS_ERR_WORKSPACE; /* as cs_workspace_bytes */
    rows raw = {take(a, sizeof(double) * 3 * cap), take(a, sizeof(double) * cap), take(a, cap), take(a, cap),
                0};
    if (!raw.g || !raw.h || !raw.soft || !raw.object) return CS_ERR_WORKSPACE;
    arena shapes = *a; /* shapes are scratch: their memory is reused below */
    int err = corridor_rows(shield, route, corridor, pos, vel, &shapes, &raw);
    if (err != CS_OK) return err;
    if (n_obj) object_rows(shield, pos, vel, objects, &raw);
    size_t n_max = (size_t)raw.n + (size_t)shield->n_accel + 1;
    problem->g = take(a, sizeof(double) * 3 * n_max);
    problem->h = take(a, sizeof(double) * n_max);
    problem->soft = take(a, n_max);
    problem->is_object = take(a, n_max);
    if (!problem->g || !problem->h || !problem->soft || !problem->is_object) return CS_ERR_WORKSPACE;
    /* Rows are tightened by twice the acceptance tolerance, so a solution accepted within it still
       satisfies the untightened rows exactly.  The input bounds first: the acceleration polytope's unit
       rows and the speed row. */
    double dt = st->dt, a_max = st->a_max, tight = 2.0 * st->accept_tol;
    int n = 0;
    for (int i = 0; i < shield->n_accel; i++, n++) {
        memcpy(problem->g + 3 * n, shield->accel_normals[i], 3 * sizeof(double));
        problem->h[n] = shield->accel_offset - tight;
        problem->soft[n] = problem->is_object[n] = 0;
    }
    /* Speed: v_hat . v+ <= sqrt(v_cap^2 - a_max^2) bounds |v+| by v_cap for every |a| <= a_max; redundant
       where |v| + a_max dt <= v_cap.  Above v_cap the row asks for a deceleration of half the guaranteed
       authority instead, which keeps it feasible and leaves room to steer. */
    double speed = sqrt(dot(vel, vel));
    if (speed + a_max * dt > shield->v_cap) {
        double v_cap = shield->v_cap;
        double bound = larger(sqrt(v_cap * v_cap - a_max * a_max) - speed, -0.5 * shield->accel_offset * dt);
        for (int j = 0; j < 3; j++) problem->g[3 * n + j] = vel[j] / speed * dt / dt;
        problem->h[n] = bound / dt - tight;
        problem->soft[n] = problem->is_object[n] = 0;
        n++;
    }
    /* Unit rows: residuals and tolerances in m/s^2.  A row no |a| <= a_max can violate is dropped; a row
       with a NaN (an overflow) is kept, so that cs_violation is NaN.  The pruning is exact.  Every row is a
       constraint on the one acceleration a held over the control period: its g and h already carry the
       step (the next position p + v dt + a dt^2 / 2, the next stop point after it, the object's own motion
       over dt and T_b), so "cannot bind within one step" is the row's own statement about a, for the real
       dt.  The answers the rows serve all lie in the a_max ball: the closed form's and the solver's satisfy
       the acceleration polytope's rows (to accept_tol, below their 2 accept_tol tightening), the polytope
       is inscribed in the ball, and the re-check refuses |a| > a_max.  Over the ball max g . a = |g| a_max,
       so a row with |g| a_max <= h (its untightened bound) holds at every answer: the feasible set, the
       optimum, the closed form's KKT certificate (the row slack, its multiplier zero) and the acceptance
       are those of the problem with the row.  (Its tightened copy h / |g| - 2 accept_tol could be missed
       by at most 2 accept_tol, which is what the tightening absorbs.) */
    for (int i = 0; i < raw.n; i++) {
        const double *g = raw.g + 3 * i;
        double norm = sqrt(dot(g, g));
        if (norm * a_max <= raw.h[i]) continue;
        double inv = 1.0 / norm;
        for (int j = 0; j < 3; j++) problem->g[3 * n + j] = g[j] * inv;
        problem->h[n] = raw.h[i] * inv - tight;
        problem->soft[n] = raw.soft[i];
        problem->is_object[n] = raw.object[i];
        n++;
    }
    problem->n_rows = n;
    memcpy(problem->a_nominal, a_nom, sizeof(problem->a_nominal));
    problem->slack_weight = st->slack_weight;
    return CS_OK;
}

/* The arguments every per-UAV entry takes: shield, route (checked whole), corridor index, objects (finite),
   and the UAV's position and velocity (finite). */
static int check_call(const cs_shield *shield, const cs_route *route, int corridor, const cs_objects *objects,
                      const double *pos, const double *vel) {
    if (!shield || !route || !route->corridors || !pos || !vel) return CS_ERR_ARGUMENT;
    if (cs_route_check(route) != CS_OK || corridor < 0 || corridor >= route->n_corridors) return CS_ERR_ROUTE;
    if (!objects_ok(objects) || !all_finite(pos, 3) || !all_finite(vel, 3)) return CS_ERR_ARGUMENT;
    return CS_OK;
}

int cs_build_problem(const cs_shield *shield, const cs_route *route, int corridor, const double pos[3],
                     const double vel[3], const double accel_nominal[3], const cs_objects *objects,
                     cs_workspace *ws, cs_problem *problem) {
    int err = check_call(shield, route, corridor, objects, pos, vel);
    if (err != CS_OK) return err;
    if (!ws || !problem || !accel_nominal || !all_finite(accel_nominal, 3)) return CS_ERR_ARGUMENT;
    arena a = arena_of(ws);
    return build_problem(shield, route, corridor, pos, vel, accel_nominal, objects, &a, problem);
}

double cs_violation(const cs_problem *problem, const double a[3], double sigma) {
    if (!problem || !a || problem->n_rows < 0) return NAN;
    if (problem->n_rows > 0 && (!problem->g || !problem->h || !problem->soft)) return NAN;
    double worst = -INFINITY;
    for (int i = 0; i < problem->n_rows; i++) {
        double lhs = dot(problem->g + 3 * i, a) - (problem->soft[i] ? sigma : 0.0);
        double v = lhs - problem->h[i];
        if (isnan(v)) return NAN; /* never read as "holds" */
        if (v > worst) worst = v;
    }
    return worst;
}

/* ------------------------------------------------------------------ closed form
   Over x = (a, sigma) the rows are A x <= b (soft rows carry -sigma, and -sigma <= 0 is one more row;
   without soft rows sigma stays 0) and the objective is (x - x0)' W (x - x0), x0 = (a_nom, 0),
   W = diag(1, 1, 1, w).  For a set S of rows taken as equalities the minimiser is x = x0 - W^-1 A_S' mu
   with (A_S W^-1 A_S') mu = A_S x0 - b_S.  If mu >= 0 and x satisfies every row, x is a KKT point of the
   full problem, hence its unique optimum: the check proves the answer, however S was guessed.  Sets of 1,
   2, 3 rows are tried in turn, drawn from the initial_pool_rows rows the nominal violates most and, for
   larger sets, the rows the previous size's candidates violate (at most max_candidate_rows in all).  Then,
   for at most search_steps steps, a local search: the row that the best dual-feasible candidate so far
   (the least violating) violates most joins its set, and the subsets of that union which keep the new row
   are tried. */
typedef struct {
    int n, pool_cap;       /* rows of A (the sigma row included), columns of cross */
    const double *A, *W;   /* (n, 4): rows, rows of A W^-1 */
    const double *ex;      /* A x0 - b */
    double *cross;         /* (n, pool_cap): a_r . W^-1 a_q for the rows q of the current pool */
} cf_state;

typedef struct {
    double worst, mu[3];
    int set[3], k, top;
} candidate;

static void fill_cross(cf_state *cf, const int *pool, int np_) {
    for (int r = 0; r < cf->n; r++) {
        const double *a = cf->A + 4 * r;
        for (int q = 0; q < np_; q++) {
            const double *w = cf->W + 4 * pool[q];
            cf->cross[(size_t)r * cf->pool_cap + q] = a[0] * w[0] + a[1] * w[1] + a[2] * w[2] + a[3] * w[3];
        }
    }
}

/* Multipliers of the set of pool positions s[0..k) by the explicit inverse of the symmetric Gram block;
   0 when it is singular (determinant <= 1e-9; the Gram rows are about unit). */
static int multipliers(const cf_state *cf, const int *pool, const int *s, int k, double *mu) {
    const double *x = cf->cross;
    size_t cap = (size_t)cf->pool_cap;
#define GRAM(i, j) x[(size_t)pool[s[i]] * cap + s[j]]
    if (k == 1) {
        double det = GRAM(0, 0);
        if (!(det > 1e-9)) return 0;
        mu[0] = cf->ex[pool[s[0]]] / det;
        return 1;
    }
    if (k == 2) {
        double a = GRAM(0, 0), b = GRAM(1, 1), d = GRAM(0, 1), det = a * b - d * d;
        if (!(det > 1e-9)) return 0;
        double r1 = cf->ex[pool[s[0]]], r2 = cf->ex[pool[s[1]]];
        mu[0] = (b * r1 - d * r2) / det;
        mu[1] = (a * r2 - d * r1) / det;
        return 1;
    }
    double a = GRAM(0, 0), b = GRAM(1, 1), c = GRAM(2, 2), d = GRAM(0, 1), e = GRAM(0, 2), f = GRAM(1, 2);
#undef GRAM
    double c11 = b * c - f * f, c12 = e * f - d * c, c13 = d * f - b * e; /* cofactors (symmetric) */
    double c22 = a * c - e * e, c23 = d * e - a * f, c33 = a * b - d * d;
    double det = a * c11 + d * c12 + e * c13;
    if (!(det > 1e-9)) return 0;
    double r1 = cf->ex[pool[s[0]]], r2 = cf->ex[pool[s[1]]], r3 = cf->ex[pool[s[2]]];
    mu[0] = (c11 * r1 + c12 * r2 + c13 * r3) / det;
    mu[1] = (c12 * r1 + c22 * r2 + c23 * r3) / det;
    mu[2] = (c13 * r1 + c23 * r2 + c33 * r3) / det;
    return 1;
}

/* Next k-subset of range(n) in lexicographic order (itertools.combinations); 0 after the last. */
static int next_subset(int *s, int k, int n) {
    int i = k - 1;
    while (i >= 0 && s[i] == n - k + i) i--;
    if (i < 0) return 0;
    s[i]++;
    for (int j = i + 1; j < k; j++) s[j] = s[j - 1] + 1;
    return 1;
}

/* Every k-subset of ``pool`` (cross filled for it) taken as equalities, in combinations order.  Returns 1
   with ``found`` set at the first KKT point (dual feasible, every residual <= tol); else updates ``best``
   with the least violating dual-feasible candidate (``need``: a pool position the set must contain, or
   -1) and, when ``row_worst`` is given, each row's largest residual over the dual-feasible candidates. */
static int candidates(const cf_state *cf, const int *pool, int np_, int k, double tol, int need,
                      candidate *best, candidate *found, double *row_worst) {
    int s[3];
    for (int i = 0; i < k; i++) s[i] = i;
    do {
        if (need >= 0) {
            int has = 0;
            for (int i = 0; i < k; i++) has |= s[i] == need;
            if (!has) continue;
        }
        double mu[3];
        if (!multipliers(cf, pool, s, k, mu)) continue;
        int dual = 1;
        for (int i = 0; i < k; i++) dual &= mu[i] >= 0.0;
        if (!dual) continue;
        double largest = -INFINITY;
        int top = 0;
        for (int r = 0; r < cf->n; r++) {
            const double *x = cf->cross + (size_t)r * cf->pool_cap;
            double res = cf->ex[r] - x[s[0]] * mu[0];
            for (int i = 1; i < k; i++) res -= x[s[i]] * mu[i];
            if (res > largest) {
                largest = res;
                top = r;
            }
            if (row_worst && res > row_worst[r]) row_worst[r] = res;
        }
        if (largest <= tol) {
            found->k = k;
            found->worst = largest;
            for (int i = 0; i < k; i++) {
                found->set[i] = pool[s[i]];
                found->mu[i] = mu[i];
            }
            return 1;
        }
        if (largest < best->worst) {
            best->worst = largest;
            best->k = k;
            best->top = top;
            for (int i = 0; i < k; i++) best->set[i] = pool[s[i]];
        }
    } while (next_subset(s, k, np_));
    return 0;
}

/* Sort indices by descending key, ties by position (a stable argsort of -key). */
static void sort_desc(int *idx, int n, const double *key) {
    for (int i = 1; i < n; i++) {
        int v = idx[i], j = i - 1;
        while (j >= 0 && key[idx[j]] < key[v]) {
            idx[j + 1] = idx[j];
            j--;
        }
        idx[j + 1] = v;
    }
}

/* The closed form on every row of a checked problem (cs_closed_form). */
static int closed_form_whole(const cs_shield *shield, const cs_problem *problem, cs_workspace *ws,
                             double accel[3], double *sigma) {
    const cs_settings *st = &shield->settings;
    int m = problem->n_rows, with_slack = 0;
    for (int i = 0; i < m; i++) with_slack |= problem->soft[i] != 0;
    int n = m + with_slack, pool_cap = pool_capacity(st);
    arena a = arena_of(ws);
    double *A = take(&a, sizeof(double) * 4 * (size_t)n), *W = take(&a, sizeof(double) * 4 * (size_t)n);
    double *ex = take(&a, sizeof(double) * (size_t)n), *row_worst = take(&a, sizeof(double) * (size_t)n);
    double *cross = take(&a, sizeof(double) * (size_t)pool_cap * (size_t)n);
    int *order = take(&a, sizeof(int) * (size_t)n), *pool = take(&a, sizeof(int) * (size_t)pool_cap);
    if (n && (!A || !W || !ex || !row_worst || !cross || !order || !pool)) return CS_ERR_WORKSPACE;
    double w_sigma = with_slack ? 1.0 / problem->slack_weight : 0.0;
    for (int i = 0; i < m; i++) {
        memcpy(A + 4 * i, problem->g + 3 * i, 3 * sizeof(double));
        A[4 * i + 3] = problem->soft[i] ? -1.0 : 0.0;
        memcpy(W + 4 * i, problem->g + 3 * i, 3 * sizeof(double));
        W[4 * i + 3] = A[4 * i + 3] * w_sigma;
    }
    if (with_slack) { /* -sigma <= 0 */
        A[4 * m] = A[4 * m + 1] = A[4 * m + 2] = 0.0;
        A[4 * m + 3] = -1.0;
        W[4 * m] = W[4 * m + 1] = W[4 * m + 2] = 0.0;
        W[4 * m + 3] = -w_sigma;
    }
    double x0[4] = {problem->a_nominal[0], problem->a_nominal[1], problem->a_nominal[2], 0.0};
    for (int i = 0; i < n; i++) {
        double bound = i < m ? problem->h[i] : 0.0;
        ex[i] =
            (A[4 * i] * x0[0] + A[4 * i + 1] * x0[1] + A[4 * i + 2] * x0[2] + A[4 * i + 3] * x0[3]) - bound;
    }
    cf_state cf = {n, pool_cap, A, W, ex, cross};
    double tol = st->closed_form_tol;
    int max_rows = st->max_candidate_rows, pool0 = st->initial_pool_rows, np_ = 0, n_viol = 0;
    for (int r = 0; r < n; r++)
        if (ex[r] > 0.0) order[n_viol++] = r;
    if (n_viol == 0) {
        memcpy(accel, problem->a_nominal, 3 * sizeof(double));
        *sigma = 0.0;
        return 1;
    }
    if (n_viol > pool0) sort_desc(order, n_viol, ex); /* the most violated rows: the likeliest to bind */
    for (int i = 0; i < n_viol && i < pool0; i++) pool[np_++] = order[i];
    candidate best = {INFINITY, {0.0, 0.0, 0.0}, {0, 0, 0}, 0, 0}, found;
    int solved = 0;
    for (int k = 1; k <= 3 && !solved; k++) {
        if (k == 2 && with_slack) { /* with soft rows active, sigma >= 0 may bind too */
            int has = 0;
            for (int i = 0; i < np_; i++) has |= pool[i] == m;
            if (!has) pool[np_++] = m;
        }
        if (np_ < k) break;
        fill_cross(&cf, pool, np_);
        for (int r = 0; r < n; r++) row_worst[r] = -INFINITY;
        if (candidates(&cf, pool, np_, k, tol, -1, &best, &found, row_worst)) {
            solved = 1;
            break;
        }
        /* Grow the pool with the rows the dual-feasible candidates violate, most violated first. */
        for (int i = 0; i < np_; i++) row_worst[pool[i]] = -INFINITY;
        int n_extra = 0;
        for (int r = 0; r < n; r++)
            if (row_worst[r] > tol) order[n_extra++] = r;
        sort_desc(order, n_extra, row_worst);
        for (int i = 0; i < n_extra && np_ < max_rows; i++) pool[np_++] = order[i];
        if (np_ > max_rows) np_ = max_rows;
    }
    for (int step = 0; step < st->search_steps && !solved; step++) {
        if (best.worst == INFINITY) return 0;
        int uni[4], nu = best.k;
        for (int i = 0; i < nu; i++) uni[i] = best.set[i];
        uni[nu++] = best.top;
        best.worst = INFINITY;
        fill_cross(&cf, uni, nu);
        for (int k = 1; k <= 3 && k <= nu && !solved; k++)
            solved = candidates(&cf, uni, nu, k, tol, nu - 1, &best, &found, NULL);
    }
    if (!solved) return 0;
    double x[4];
    for (int j = 0; j < 4; j++) {
        x[j] = x0[j];
        for (int i = 0; i < found.k; i++) x[j] -= found.mu[i] * W[4 * found.set[i] + j];
    }
    memcpy(accel, x, 3 * sizeof(double));
    *sigma = with_slack && x[3] > 0.0 ? x[3] : 0.0;
    return 1;
}

/* Row i's violation at (a, sigma): g_i . a - soft_i sigma - h_i. */
static double row_violation(const cs_problem *p, int i, const double *a, double sigma) {
    return dot(p->g + 3 * (size_t)i, a) - (p->soft[i] ? sigma : 0.0) - p->h[i];
}

/* Add to the working set `in` the (at most CF_ROUND_ROWS) object rows outside it that (a, sigma) violates
   most, by more than `tol`; returns how many were added.  One pass over the rows with a min-heap of the
   largest violations seen so far (ties: the lower index kept). */
static int add_most_violated(const cs_problem *p, unsigned char *in, const double *a, double sigma,
                             double tol, int *heap, double *key) {
    int size = 0;
    for (int i = 0; i < p->n_rows; i++) {
        if (in[i] || !p->is_object[i]) continue;
        double v = row_violation(p, i, a, sigma);
        if (!(v > tol)) continue;
        if (size == CF_ROUND_ROWS && !(v > key[0])) continue;
        int at;
        if (size < CF_ROUND_ROWS) { /* sift up from the end */
            at = size++;
            while (at > 0 && key[(at - 1) / 2] > v) {
                heap[at] = heap[(at - 1) / 2];
                key[at] = key[(at - 1) / 2];
                at = (at - 1) / 2;
            }
        } else { /* replace the smallest: sift down from the root */
            at = 0;
            for (;;) {
                int c = 2 * at + 1;
                if (c >= size) break;
                if (c + 1 < size && key[c + 1] < key[c]) c++;
                if (!(key[c] < v)) break;
                heap[at] = heap[c];
                key[at] = key[c];
                at = c;
            }
        }
        heap[at] = i;
        key[at] = v;
    }
    for (int j = 0; j < size; j++) in[heap[j]] = 1;
    return size;
}

/* Exactness of the working set.  The QP restricted to a subset W of the rows is a relaxation of the whole
   QP (the same strictly convex objective, fewer constraints).  closed_form_whole accepts a point only at
   a KKT point of W's problem (dual feasible multipliers, every row of W holding to closed_form_tol); when
   every row outside W holds there too (to the same tolerance), the multipliers extended by zeros satisfy
   the KKT conditions of the whole problem, whose optimum it therefore is: what closed_form_whole accepts
   on all rows.  Otherwise the object rows it violates most join W and the closed form runs again.  W
   always holds every row that is not an object row, and starts with the object rows the nominal violates
   most.  A decline on W (more than three rows bind, or the search fails) tries the closed form on every
   row when there are at most CF_WHOLE_AFTER_DECLINE, else declines the whole problem: the caller's solver
   takes it, as it takes any declined problem.  Cost per round: the closed form over W (the other rows
   and at most CF_ROUNDS * CF_ROUND_ROWS object rows) and one pass over every row. */
static int closed_form_working_set(const cs_shield *shield, const cs_problem *problem, cs_workspace *ws,
                                   double accel[3], double *sigma) {
    int n = problem->n_rows;
    double tol = shield->settings.closed_form_tol;
    arena a = arena_of(ws);
    unsigned char *in = take(&a, (size_t)n);
    int *heap = take(&a, CF_ROUND_ROWS * sizeof(int));
    double *key = take(&a, sizeof(double) * CF_ROUND_ROWS);
    cs_problem sub = {0,
                      take(&a, sizeof(double) * 3 * (size_t)n),
                      take(&a, sizeof(double) * (size_t)n),
                      take(&a, (size_t)n),
                      take(&a, (size_t)n),
                      {0.0, 0.0, 0.0},
                      problem->slack_weight};
    if (!in || !heap || !key || !sub.g || !sub.h || !sub.soft || !sub.is_object) return CS_ERR_WORKSPACE;
    memcpy(sub.a_nominal, problem->a_nominal, sizeof(sub.a_nominal));
    cs_workspace rest = {a.next, (size_t)(a.end - a.next), NULL, 0};
    for (int i = 0; i < n; i++) in[i] = !problem->is_object[i];
    add_most_violated(problem, in, problem->a_nominal, 0.0, 0.0, heap, key);
    for (int round = 0; round < CF_ROUNDS; round++) {
        sub.n_rows = 0;
        for (int i = 0; i < n; i++) { /* W's rows in the problem's order */
            if (!in[i]) continue;
            int k = sub.n_rows++;
            memcpy(sub.g + 3 * k, problem->g + 3 * (size_t)i, 3 * sizeof(double));
            sub.h[k] = problem->h[i];
            sub.soft[k] = problem->soft[i];
            sub.is_object[k] = problem->is_object[i];
        }
        double x[3], s = 0.0;
        int found = closed_form_whole(shield, &sub, &rest, x, &s);
        if (found == 0 && n <= CF_WHOLE_AFTER_DECLINE)
            return closed_form_whole(shield, problem, ws, accel, sigma);
        if (found != 1) return found;
        if (round == CF_ROUNDS - 1 || add_most_violated(problem, in, x, s, tol, heap, key) == 0) {
            for (int i = 0; i < n; i++) /* (the last round's answer must hold every row as well) */
                if (!in[i] && row_violation(problem, i, x, s) > tol) return 0;
            memcpy(accel, x, 3 * sizeof(double));
            *sigma = s;
            return 1;
        }
    }
    return 0;
}

int cs_closed_form(const cs_shield *shield, const cs_problem *problem, cs_workspace *ws, double accel[3],
                   double *sigma) {
    if (!shield || !problem || !ws || !accel || !sigma || problem->n_rows < 0) return CS_ERR_ARGUMENT;
    size_t rows_in = (size_t)problem->n_rows;
    if (rows_in > 0 && (!problem->g || !problem->h || !problem->soft)) return CS_ERR_ARGUMENT;
    if (!all_finite(problem->a_nominal, 3) || !all_finite(problem->h, rows_in) ||
        !all_finite(problem->g, 3 * rows_in) ||
        !(problem->slack_weight > 0.0 && isfinite(problem->slack_weight)))
        return CS_ERR_ARGUMENT;
    int object_rows = 0;
    for (int i = 0; problem->is_object && i < problem->n_rows; i++) object_rows += problem->is_object[i] != 0;
    if (object_rows <= CF_ROUND_ROWS) return closed_form_whole(shield, problem, ws, accel, sigma);
    return closed_form_working_set(shield, problem, ws, accel, sigma);
}

/* ------------------------------------------------------------------ checks */

/* [1, t, t^2 / 2] at sample i of n over one step (numpy.linspace(0, 1, n) * dt). */
static void step_powers(const cs_settings *st, int i, double spacing, double w[3]) {
    double tau = i == st->in_step_samples - 1 ? 1.0 : i * spacing, t = tau * st->dt;
    w[0] = 1.0;
    w[1] = t;
    w[2] = 0.5 * t * t;
}

int cs_recheck(const cs_shield *shield, const cs_route *route, int corridor, const double pos[3],
               const double vel[3], const double a[3], const cs_objects *objects) {
    if (check_call(shield, route, corridor, objects, pos, vel) != CS_OK || !a || !all_finite(a, 3)) return 0;
    const cs_settings *st = &shield->settings;
    double dt = st->dt, vn[3] = {vel[0] + a[0] * dt, vel[1] + a[1] * dt, vel[2] + a[2] * dt};
    if (sqrt(dot(a, a)) > st->a_max + 1e-9 || sqrt(dot(vn, vn)) > st->v_max + 1e-9) return 0;
    int ns = st->in_step_samples;
    double spacing = 1.0 / (ns - 1);
    for (int i = 1; i < ns; i++) {
        double w[3], p[3];
        step_powers(st, i, spacing, w);
        for (int j = 0; j < 3; j++) p[j] = w[0] * pos[j] + w[1] * vel[j] + w[2] * a[j];
        if (!cs_inside_route(shield, route, corridor, p)) return 0;
    }
    int n_obj = objects ? objects->count : 0;
    double d = st->collision_distance, far = d * d * (1.0 + 1e-12), near = d * d * (1.0 - 1e-12);
    for (int o = 0; o < n_obj; o++) {
        /* Relative motion: cooperative UAVs brake at least as hard as their backup, others keep going. */
        const double *op = objects->pos + 3 * o, *ov = objects->vel + 3 * o;
        double rp[3], rv[3], ra[3], prev[3] = {0.0, 0.0, 0.0};
        for (int j = 0; j < 3; j++) {
            rp[j] = pos[j] - op[j];
            rv[j] = vel[j] - ov[j];
            ra[j] = a[j] + (objects->cooperative[o] ? shield->kappa * ov[j] : 0.0);
        }
        /* Every point the test below looks at (the samples q(t) = rp + rv t + ra t^2 / 2, t in [0, dt], and
           the chords between them) is rp + rv s + ra u with s in [0, dt] and u in [0, dt^2 / 2] (a convex
           combination of two samples), so its distance is at least |rp| - |rv| dt - |ra| dt^2 / 2.  An
           object farther than that reach plus d (with a relative margin far above the rounding of these
           sums) cannot fail the test: skipped, the result unchanged. */
        double reach = d + sqrt(dot(rv, rv)) * dt + 0.5 * sqrt(dot(ra, ra)) * dt * dt;
        if (dot(rp, rp) > reach * reach * (1.0 + 1e-9)) continue;
        for (int i = 0; i < ns; i++) {
            double w[3], q[3];
            step_powers(st, i, spacing, w);
            for (int j = 0; j < 3; j++) q[j] = w[0] * rp[j] + w[1] * rv[j] + w[2] * ra[j];
            if (i > 0) { /* the closest point of the chord prev -> q */
                double chord[3] = {q[0] - prev[0], q[1] - prev[1], q[2] - prev[2]}, c[3];
                closest_to_origin(prev, chord, c);
                double squared = dot(c, c); /* |c| <= d, taking the square root only near d */
                if (squared < near || (squared <= far && sqrt(squared) <= d)) return 0;
            }
            memcpy(prev, q, sizeof(prev));
        }
    }
    return 1;
}

int cs_state_safe(const cs_shield *shield, const cs_route *route, int corridor, const double pos[3],
                  const double vel[3], const cs_objects *objects) {
    if (check_call(shield, route, corridor, objects, pos, vel) != CS_OK) return 0;
    if (shield->settings.safe_set == CS_BRAKING_PATH) {
        double brake[3];
        cs_backup(shield, route, pos, vel, brake);
        return cs_path_safe(shield, route, corridor, pos, vel, brake, objects, 0);
    }
    if (sqrt(dot(vel, vel)) > shield->v_cap + 1e-9) return 0;
    double t_stop = shield->t_stop, seg[3];
    for (int j = 0; j < 3; j++) seg[j] = (pos[j] + t_stop * vel[j]) - pos[j];
    int n = (int)ceil(sqrt(dot(seg, seg)) / 0.1) + 1;
    if (n < 9) n = 9;
    double step = 1.0 / (n - 1);
    for (int i = 0; i < n; i++) {
        double f = i == n - 1 ? 1.0 : i * step, p[3];
        for (int j = 0; j < 3; j++) p[j] = pos[j] + f * seg[j];
        if (!cs_inside_route(shield, route, corridor, p)) return 0;
    }
    int n_obj = objects ? objects->count : 0;
    for (int o = 0; o < n_obj; o++) {
        if (objects->mobile[o]) continue;
        const double *op = objects->pos + 3 * o, *ov = objects->vel + 3 * o;
        double rp[3], rv[3], w[3], closest[3];
        for (int j = 0; j < 3; j++) {
            rp[j] = pos[j] - op[j];
            rv[j] = vel[j] - (objects->cooperative[o] ? ov[j] : 0.0);
        }
        for (int j = 0; j < 3; j++) w[j] = (rp[j] + t_stop * rv[j]) - rp[j];
        closest_to_origin(rp, w, closest);
        if (sqrt(dot(closest, closest)) < shield->row_distance - 1e-9) return 0;
    }
    return 1;
}

int cs_recovery(const cs_shield *shield, const cs_route *route, int corridor, const double pos[3],
                const double vel[3], double accel[3]) {
    if (!shield || !route || !route->corridors || !pos || !vel || !accel) return CS_ERR_ARGUMENT;
    if (corridor < 0 || corridor >= route->n_corridors) return CS_ERR_ROUTE;
    if (!all_finite(pos, 3) || !all_finite(vel, 3)) return CS_ERR_ARGUMENT;
    const cs_corridor *c = &route->corridors[corridor];
    double local[3], closest[3], progress, span, wall;
    to_local(c, pos, local);
    cs_span_and_wall(c, pos, &progress, &span, &wall);
    if (c->kind == CS_TORUS) {
        double big_r = c->major_radius, mu = c->angle;
        double ang = (0.5 * PI - mu) + clip(progress / big_r, 0.0, mu);
        closest[0] = big_r * cos(ang);
        closest[1] = big_r * sin(ang);
        closest[2] = 0.0;
    } else {
        double half = 0.5 * c->length;
        closest[0] = closest[1] = 0.0;
        closest[2] = clip(local[2], -half, half);
    }
    double offset[3] = {closest[0] - local[0], closest[1] - local[1], closest[2] - local[2]}, toward[3];
    to_global(c, offset, toward);
    for (int j = 0; j < 3; j++) accel[j] = 0.3 * toward[j] - 0.8 * vel[j];
    double norm = sqrt(dot(accel, accel)), limit = shield->accel_offset;
    double scale = limit / (norm > 1e-300 ? norm : 1e-300);
    if (scale < 1.0)
        for (int j = 0; j < 3; j++) accel[j] *= scale;
    return CS_OK;
}

/* ------------------------------------------------------------------ the braking-path safe set */

#define MAX_BACKUP_STEPS 64    /* a backup not at rest by then fails the check (fail closed) */
#define PATH_CHORDS 8          /* chords per step in the distance tests */

/* The corridor the backup law steers by: the lowest index whose span holds the point inside its tube
   (within geometry_tol), or -1.  It depends on the point and the route alone, not on the corridor index
   of the call, so the law is the same function of the state at every call. */
static int law_corridor(const cs_shield *shield, const cs_route *route, const double *p) {
    double tol = shield->settings.geometry_tol;
    for (int k = 0; k < route->n_corridors; k++) {
        double progress, span, wall;
        cs_span_and_wall(&route->corridors[k], p, &progress, &span, &wall);
        if (wall >= -tol && progress >= -tol && progress <= span + tol) return k;
    }
    return -1;
}

/* cs_backup turning at most `share` of a_max along a torus (cs_backup: the settings' backup_turn_share). */
static void backup_turning(const cs_shield *shield, const cs_route *route, const double *pos, const double *vel,
                           double share, double *accel) {
    const cs_settings *st = &shield->settings;
    double speed = sqrt(dot(vel, vel)), dt = st->dt, a_max = st->a_max, u[3], bend[3] = {0.0, 0.0, 0.0};
    if (!(speed > 0.0)) {
        accel[0] = accel[1] = accel[2] = 0.0;
        return;
    }
    for (int j = 0; j < 3; j++) u[j] = vel[j] / speed;
    double turn = 0.0; /* m/s^2 along bend, perpendicular to v, toward the ring axis */
    int k = share > 0.0 ? law_corridor(shield, route, pos) : -1;
    if (k >= 0 && route->corridors[k].kind == CS_TORUS) {
        const cs_corridor *c = &route->corridors[k];
        double q[3], inward_local[3], inward[3];
        to_local(c, pos, q);
        double rho = hypot(q[0], q[1]);
        if (rho > 1e-9) {
            inward_local[0] = -q[0] / rho;
            inward_local[1] = -q[1] / rho;
            inward_local[2] = 0.0;
            to_global(c, inward_local, inward);
            double along = dot(inward, u);
            for (int j = 0; j < 3; j++) bend[j] = inward[j] - along * u[j];
            double norm = sqrt(dot(bend, bend));
            if (norm > 1e-6) {
                for (int j = 0; j < 3; j++) bend[j] /= norm;
                turn = speed * speed / rho;
                if (turn > share * a_max) turn = share * a_max;
            }
        }
    }
    double brake = sqrt(a_max * a_max - turn * turn);
    if (speed <= brake * dt) { /* the last step: to rest exactly */
        for (int j = 0; j < 3; j++) accel[j] = -vel[j] / dt;
        return;
    }
    for (int j = 0; j < 3; j++) accel[j] = -brake * u[j] + turn * bend[j];
}

void cs_backup(const cs_shield *shield, const cs_route *route, const double pos[3], const double vel[3],
               double accel[3]) {
    backup_turning(shield, route, pos, vel, shield->settings.backup_turn_share, accel);
}

/* One UAV's path: the commanded step, then cs_backup to rest (state k at the start of step k; after the
   last step the UAV rests at p[steps]). */
typedef struct {
    int steps;
    double p[MAX_BACKUP_STEPS + 1][3], v[MAX_BACKUP_STEPS + 1][3], a[MAX_BACKUP_STEPS][3];
} backup_path;

/* The path with backups turning at most `share` of a_max (backup_turning): 1 with the path filled, 0 when
   it is not at rest after MAX_BACKUP_STEPS steps. */
static int path_turning(const cs_shield *shield, const cs_route *route, const double *pos, const double *vel,
                        const double *first, double share, backup_path *path) {
    double dt = shield->settings.dt;
    memcpy(path->p[0], pos, 3 * sizeof(double));
    memcpy(path->v[0], vel, 3 * sizeof(double));
    memcpy(path->a[0], first, 3 * sizeof(double));
    for (int k = 0; k < MAX_BACKUP_STEPS; k++) {
        if (k > 0) backup_turning(shield, route, path->p[k], path->v[k], share, path->a[k]);
        for (int j = 0; j < 3; j++) {
            path->p[k + 1][j] = path->p[k][j] + path->v[k][j] * dt + 0.5 * path->a[k][j] * dt * dt;
            path->v[k + 1][j] = path->v[k][j] + path->a[k][j] * dt;
        }
        if (dot(path->v[k + 1], path->v[k + 1]) <= 1e-24) { /* at rest (the last step leaves v - v) */
            path->steps = k + 1;
            return 1;
        }
    }
    return 0;
}

/* path_turning with the settings' backup (cs_backup). */
static int path_of(const cs_shield *shield, const cs_route *route, const double *pos, const double *vel,
                   const double *first, backup_path *path) {
    return path_turning(shield, route, pos, vel, first, shield->settings.backup_turn_share, path);
}

/* Start of step k of a path (beyond its last step: at rest at its end). */
static void step_start(const backup_path *path, int k, double *p, double *v, double *a) {
    if (k < path->steps) {
        memcpy(p, path->p[k], 3 * sizeof(double));
        memcpy(v, path->v[k], 3 * sizeof(double));
        memcpy(a, path->a[k], 3 * sizeof(double));
        return;
    }
    memcpy(p, path->p[path->steps], 3 * sizeof(double));
    v[0] = v[1] = v[2] = a[0] = a[1] = a[2] = 0.0;
}

/* An upper bound of the distance from x of every point of a path, its rest point included (m): a step's arc
   lies within its sag |a| dt^2 / 8 of its chord, whose farthest point from x is one of its ends. */
static double path_reach(const backup_path *path, const double *x, double dt) {
    double reach = 0.0;
    for (int k = 0; k < path->steps; k++) {
        double r0[3], r1[3];
        for (int j = 0; j < 3; j++) {
            r0[j] = path->p[k][j] - x[j];
            r1[j] = path->p[k + 1][j] - x[j];
        }
        double far = sqrt(larger(dot(r0, r0), dot(r1, r1))) + sqrt(dot(path->a[k], path->a[k])) * dt * dt / 8.0;
        if (far > reach) reach = far;
    }
    return reach;
}

/* The largest |a| of a path's steps (m/s^2). */
static double path_accel(const backup_path *path) {
    double most = 0.0;
    for (int k = 0; k < path->steps; k++) most = larger(most, sqrt(dot(path->a[k], path->a[k])));
    return most;
}

/* How far below |x - y| - other_reach every quadratic_distance between two motions may come, when the
   first keeps within `reach` of x, the second within other_reach of y, and their accelerations sum to at
   most `accel`: the points are at least |x - y| - reach - other_reach apart, and a chord test comes at most
   twice its sag below the true distance (the margin 1e-9 m covers rounding). */
static double chord_slack(double reach, double accel, double dt) {
    double piece = dt / PATH_CHORDS;
    return reach + 2.0 * accel * piece * piece / 8.0 + 1e-9;
}

/* A lower bound of every quadratic_distance between such motions (chord_slack): lets a distance loop skip an
   object whose result cannot matter (the same result, less work). */
static double chord_distance_floor(const double *x, double reach, double accel, const double *y,
                                   double other_reach, double other_accel, double dt) {
    double gap[3] = {y[0] - x[0], y[1] - x[1], y[2] - x[2]};
    return sqrt(dot(gap, gap)) - other_reach - chord_slack(reach, accel + other_accel, dt);
}

typedef struct {
    double clearance; /* m every point of the path keeps from the tube wall */
    double spacing;   /* m, the certified spacing of the samples */
    double next;      /* m the next position keeps from the wall (-INFINITY: no more than clearance) */
} wall_rule;

/* The wall rule of the safe set: the body's radius plus the wall margin, samples at path_spacing. */
static wall_rule safe_set_rule(const cs_shield *shield) {
    wall_rule rule = {shield->settings.body_radius + shield->settings.wall_margin,
                      shield->settings.path_spacing, -INFINITY};
    return rule;
}

/* The largest wall distance of x over the corridors of the inside-route window whose span holds x (m;
   -INFINITY when none does). */
static double wall_clearance(const cs_route *route, int corridor, const double *x) {
    int last = route->n_corridors - 1;
    int stop = corridor + HANDOVER_LOOKAHEAD - 1 < last ? corridor + HANDOVER_LOOKAHEAD - 1 : last;
    double best = -INFINITY;
    for (int k = corridor; k <= stop; k++) {
        double progress, span, wall;
        cs_span_and_wall(&route->corridors[k], x, &progress, &span, &wall);
        if (progress >= 0.0 && progress <= span && wall > best) best = wall;
    }
    return best;
}

static double certified_radius(const cs_route *route, int corridor, const double *x, const wall_rule *rule) {
    double spacing = rule->spacing, clearance = rule->clearance, best = -1.0;
    int last = route->n_corridors - 1;
    int stop = corridor + HANDOVER_LOOKAHEAD - 1 < last ? corridor + HANDOVER_LOOKAHEAD - 1 : last;
    for (int k = corridor; k <= stop; k++) {
        const cs_corridor *c = &route->corridors[k];
        double progress, span, wall, q[3], planes;
        cs_span_and_wall(c, x, &progress, &span, &wall);
        if (!(progress >= 0.0 && progress <= span && wall >= clearance + spacing)) continue;
        if (c->kind == CS_TORUS) {
            to_local(c, x, q);
            double start = fabs(-q[0] * cos(c->angle) + q[1] * sin(c->angle)), end = fabs(q[0]);
            planes = start < end ? start : end;
        } else {
            planes = progress < span - progress ? progress : span - progress;
        }
        double r = wall - clearance < planes ? wall - clearance : planes;
        if (r < spacing) r = spacing;
        if (r > best) best = r;
        if (best > spacing) break; /* any certified ball will do; the first wider than spacing saves time */
    }
    if (best < 0.0 && corridor + HANDOVER_LOOKAHEAD - 1 >= last) {
        double along, lateral;
        beyond_final_plane(route, x, &along, &lateral);
        if (along >= 0.0 && lateral <= route->corridors[last].tube_radius - clearance - spacing) best = spacing;
    }
    return best;
}

/* The corridor index after a step that ends at p: the simulator's hand-over (corridor_safe.core.geometry.
   route_membership), the current index plus the end planes, at most HANDOVER_LOOKAHEAD in a row from the
   current one, that p is past; n_corridors or more once the route is complete. */
static int next_corridor(const cs_route *route, int corridor, const double *p) {
    int k = corridor;
    for (int i = 0; i < HANDOVER_LOOKAHEAD && k < route->n_corridors; i++) {
        double progress, span, wall;
        cs_span_and_wall(&route->corridors[k], p, &progress, &span, &wall);
        if (!(progress > span)) break;
        k++;
    }
    return k;
}

/* Every point of the path inside the route under `rule`, each step against the inside-route window of
   the corridor index the UAV will have during it (the hand-over after each step, as the next calls will
   see it; a path whose UAV has arrived is not followed further).  Each step is walked in time: a step's
   speed is convex in t, so at most the larger of its end speeds, and a time step of r / that speed covers
   at most r of path, the radius certified_radius certifies. */
static int path_inside_route(const cs_shield *shield, const cs_route *route, int corridor,
                             const backup_path *path, const wall_rule *rule) {
    double dt = shield->settings.dt;
    int index = corridor;
    for (int k = 0; k < path->steps; k++) {
        if (k > 0) {
            index = next_corridor(route, index, path->p[k]);
            if (index >= route->n_corridors) return 1; /* arrived: the UAV leaves the route here */
            if (k == 1 && rule->next > -INFINITY && !(wall_clearance(route, index, path->p[1]) >= rule->next))
                return 0;
        }
        double fastest = sqrt(larger(dot(path->v[k], path->v[k]), dot(path->v[k + 1], path->v[k + 1])));
        for (double t = 0.0;;) {
            double x[3];
            for (int j = 0; j < 3; j++) x[j] = path->p[k][j] + path->v[k][j] * t + 0.5 * path->a[k][j] * t * t;
            double r = certified_radius(route, index, x, rule);
            if (r < 0.0) return 0;
            if (t >= dt) break;
            t = fastest > 0.0 ? t + r / fastest : dt;
            if (t > dt) t = dt;
        }
    }
    if (path->steps == 1 && rule->next > -INFINITY) { /* (a path that is at rest after its one step) */
        int after = next_corridor(route, corridor, path->p[1]);
        if (after < route->n_corridors && !(wall_clearance(route, after, path->p[1]) >= rule->next)) return 0;
    }
    return 1;
}

/* Smallest distance between two quadratic motions over one interval: q(t) = q0 + q1 t + q2 t^2 / 2 (the
   relative position), t in [0, h], tested on `chords` chords: a chord's points are within |q2| (h /
   chords)^2 / 8 of the curve, so chord distance >= d + that bound proves curve distance >= d. */
/* A lower bound of min |q(t)| over the interval: the chords' smallest distance minus their sag. */
static double quadratic_distance(const double *q0, const double *q1, const double *q2, double h, int chords) {
    double piece = h / chords, sag = sqrt(dot(q2, q2)) * piece * piece / 8.0, prev[3], least = INFINITY;
    for (int i = 0; i <= chords; i++) {
        double t = i == chords ? h : i * piece, q[3];
        for (int j = 0; j < 3; j++) q[j] = q0[j] + q1[j] * t + 0.5 * q2[j] * t * t;
        if (i > 0) {
            double chord[3] = {q[0] - prev[0], q[1] - prev[1], q[2] - prev[2]}, c[3];
            closest_to_origin(prev, chord, c);
            double squared = dot(c, c);
            if (squared < least) least = squared;
        }
        memcpy(prev, q, sizeof(prev));
    }
    return sqrt(least) - sag;
}

/* quadratic_distance when it may come below `limit`, else INFINITY (it does not): the whole step's chord
   lies within |q2| h^2 / 8 of the curve, and the curve within the chords' sag of the chords. */
static double quadratic_distance_below(const double *q0, const double *q1, const double *q2, double h, int chords,
                                       double limit) {
    double end[3], chord[3], c[3], accel = sqrt(dot(q2, q2)), piece = h / chords;
    for (int j = 0; j < 3; j++) {
        end[j] = q0[j] + q1[j] * h + 0.5 * q2[j] * h * h;
        chord[j] = end[j] - q0[j];
    }
    closest_to_origin(q0, chord, c);
    if (sqrt(dot(c, c)) - accel * (h * h + 2.0 * piece * piece) / 8.0 - 1e-9 > limit) return INFINITY;
    return quadratic_distance(q0, q1, q2, h, chords);
}

/* |q(t)| at t for q(t) = q0 + q1 t + q2 t^2 / 2. */
static double quadratic_norm(const double *q0, const double *q1, const double *q2, double t) {
    double q[3];
    for (int j = 0; j < 3; j++) q[j] = q0[j] + q1[j] * t + 0.5 * q2[j] * t * t;
    return sqrt(dot(q, q));
}

/* min |q(t)| over [0, h], exactly: at an end or where d|q|^2/dt = 2 q . q' vanishes.  q . q' is the cubic
   c3 t^3 + c2 t^2 + c1 t + c0; its derivative's roots cut [0, h] into pieces where it is monotone, and a
   sign change on a piece is its one root, found by bisection to the last bits of t. */
static double quadratic_min_exact(const double *q0, const double *q1, const double *q2, double h) {
    double c3 = 0.5 * dot(q2, q2), c2 = 1.5 * dot(q1, q2), c1 = dot(q1, q1) + dot(q0, q2), c0 = dot(q0, q1);
    double cuts[4] = {0.0, h, h, h};
    int n = 1;
    double qa = 3.0 * c3, qb = 2.0 * c2, disc = qb * qb - 4.0 * qa * c1; /* roots of 3 c3 t^2 + 2 c2 t + c1 */
    if (qa != 0.0 && disc >= 0.0) {
        double s = sqrt(disc), r1 = (-qb - s) / (2.0 * qa), r2 = (-qb + s) / (2.0 * qa);
        if (r1 > r2) { double t = r1; r1 = r2; r2 = t; }
        if (r1 > 0.0 && r1 < h) cuts[n++] = r1;
        if (r2 > 0.0 && r2 < h && r2 > cuts[n - 1]) cuts[n++] = r2;
    } else if (qa == 0.0 && qb != 0.0) {
        double r = -c1 / qb;
        if (r > 0.0 && r < h) cuts[n++] = r;
    }
    cuts[n++] = h;
    double least = quadratic_norm(q0, q1, q2, 0.0), at_h = quadratic_norm(q0, q1, q2, h);
    if (at_h < least) least = at_h;
    for (int i = 0; i + 1 < n; i++) {
        double lo = cuts[i], hi = cuts[i + 1];
        double f_lo = ((c3 * lo + c2) * lo + c1) * lo + c0, f_hi = ((c3 * hi + c2) * hi + c1) * hi + c0;
        if (!(f_lo <= 0.0 && f_hi >= 0.0)) continue; /* a minimum of |q| needs q . q' to rise through 0 */
        for (int k = 0; k < 80 && hi - lo > 1e-15 * h; k++) {
            double mid = 0.5 * (lo + hi), f_mid = ((c3 * mid + c2) * mid + c1) * mid + c0;
            if (f_mid < 0.0) lo = mid; else hi = mid;
        }
        double at = quadratic_norm(q0, q1, q2, 0.5 * (lo + hi));
        if (at < least) least = at;
    }
    return least;
}

/* min |q(t)| >= d over [0, h]: the reach shortcut, then the chord bound, then the exact minimum (to 1e-9 m:
   the rounding of the minimum's value, far below the collision margin kept in d). */
static int quadratic_clear(const double *q0, const double *q1, const double *q2, double h, double d,
                           int chords) {
    double reach = sqrt(dot(q1, q1)) * h + 0.5 * sqrt(dot(q2, q2)) * h * h;
    if (dot(q0, q0) > (d + reach) * (d + reach) * (1.0 + 1e-9)) return 1;
    if (quadratic_distance(q0, q1, q2, h, chords) >= d) return 1;
    return quadratic_min_exact(q0, q1, q2, h) >= d - 1e-9;
}

/* The path at least d from an object moving at constant velocity ov from op (ov = 0: a static object) at
   every time, until the UAV is at rest (a static object: for ever after, at its rest point). */
static int path_clear_of_moving(const cs_shield *shield, const backup_path *path, const double *op,
                                const double *ov, double d, int horizon) {
    double dt = shield->settings.dt;
    int moving = dot(ov, ov) > 0.0;
    for (int k = 0; k <= path->steps && k < horizon; k++) {
        if (k == path->steps && moving) break; /* after rest: the object's business (it moves on) */
        double p[3], v[3], a[3], q0[3], q1[3];
        step_start(path, k, p, v, a);
        for (int j = 0; j < 3; j++) {
            q0[j] = p[j] - (op[j] + ov[j] * (k * dt));
            q1[j] = v[j] - ov[j];
        }
        if (!quadratic_clear(q0, q1, a, dt, d, PATH_CHORDS)) return 0;
    }
    return 1;
}

/* Two paths at least d apart at every time, step by step until both are at rest. */
static int paths_clear(const cs_shield *shield, const backup_path *mine, const backup_path *theirs, double d) {
    int steps = mine->steps > theirs->steps ? mine->steps : theirs->steps;
    for (int k = 0; k <= steps; k++) {
        double p0[3], v0[3], a0[3], p1[3], v1[3], a1[3], q0[3], q1[3], q2[3];
        step_start(mine, k, p0, v0, a0);
        step_start(theirs, k, p1, v1, a1);
        for (int j = 0; j < 3; j++) {
            q0[j] = p0[j] - p1[j];
            q1[j] = v0[j] - v1[j];
            q2[j] = a0[j] - a1[j];
        }
        if (!quadratic_clear(q0, q1, q2, shield->settings.dt, d, PATH_CHORDS)) return 0;
    }
    return 1;
}

/* The sensed objects of one call, with what every candidate's checks share, computed once (arrays NULL:
   each check computes what it needs, in the objects' order):
   * key[o], m: a lower bound of the distance from pos of every point where the checks follow object o
     over three steps (a static object: |o - pos|; a moving one at constant velocity: its segment
     o + [0, 3 dt] v) or along its path (a cooperative UAV: path_floor), so that a path within r of pos
     keeps at least key[o] - r from it there; accel[o], m/s^2: path_accel of a cooperative UAV's path (else
     0) and accel_max the largest; `stuck`: some cooperative UAV's backup does not come to rest;
   * order[] lists the objects by key in buckets of SENSED_BUCKET m, edge[i] being the lower edge of
     order[i]'s bucket (nondecreasing in i): a loop that needs only objects nearer than some distance to
     a path within r of pos stops at the first i whose edge[i] - r exceeds it;
   * `shortcuts` lets the checks skip objects by these bounds (and by chord_distance_floor without them)
     and stop early where the answer is settled; without it they visit every object, as the tests that
     prove the shortcuts change no command do. */
typedef struct {
    const cs_objects *objects; /* NULL: none */
    double *key, *accel, *edge;
    int *order;
    double accel_max;
    int stuck;
    int shortcuts; /* 0: no check skips an object or stops early (cs_workspace.exhaustive) */
} sensed_set;

/* Cooperative UAV o's path: its committed command (else its backup), then its backup to rest; 0 when that
   is not at rest after MAX_BACKUP_STEPS steps. */
static int their_path(const cs_shield *shield, const cs_route *route, const cs_objects *objects, int o,
                      backup_path *theirs) {
    const double *op = objects->pos + 3 * o, *ov = objects->vel + 3 * o;
    const double *committed = objects->committed ? objects->committed + 3 * o : NULL;
    double first[3];
    if (committed && all_finite(committed, 3))
        memcpy(first, committed, sizeof(first));
    else
        cs_backup(shield, route, op, ov, first);
    return path_of(shield, route, op, ov, first, theirs);
}

/* A lower bound of the distance from x of every point of a path, its rest point included (m): each step's
   chord distance minus its sag (the arc lies within |a| dt^2 / 8 of the chord). */
static double path_floor(const backup_path *path, const double *x, double dt) {
    double least = INFINITY;
    for (int k = 0; k < path->steps; k++) {
        double start[3], chord[3], c[3];
        for (int j = 0; j < 3; j++) {
            start[j] = path->p[k][j] - x[j];
            chord[j] = path->p[k + 1][j] - path->p[k][j];
        }
        closest_to_origin(start, chord, c);
        double floor_k = sqrt(dot(c, c)) - sqrt(dot(path->a[k], path->a[k])) * dt * dt / 8.0;
        if (floor_k < least) least = floor_k;
    }
    return least;
}

/* The bucket of a key: 0 below 0 m, then SENSED_BUCKET m wide from 0, the last one open above. */
static int bucket_of(double key) {
    double b = key < 0.0 ? 0.0 : 1.0 + floor(key / SENSED_BUCKET);
    return b < SENSED_BUCKETS - 1 ? (int)b : SENSED_BUCKETS - 1;
}

/* The sensed_set of `objects` around pos in the arena (its arrays NULL when the arena is too small). */
static sensed_set bound_sensed(const cs_shield *shield, const cs_route *route, const double *pos,
                               const cs_objects *objects, arena *a) {
    sensed_set set = {objects, NULL, NULL, NULL, NULL, 0.0, 0, 1};
    int n = objects ? objects->count : 0;
    if (n == 0) return set;
    size_t bytes = (size_t)n * sizeof(double);
    double *key = take(a, bytes), *accel = take(a, bytes), *edge = take(a, bytes);
    int *order = take(a, (size_t)n * sizeof(int)), *start = take(a, (SENSED_BUCKETS + 1) * sizeof(int));
    if (!key || !accel || !edge || !order || !start) return set;
    double dt = shield->settings.dt;
    memset(start, 0, (SENSED_BUCKETS + 1) * sizeof(int));
    for (int o = 0; o < n; o++) {
        const double *op = objects->pos + 3 * o, *ov = objects->vel + 3 * o;
        double gap[3] = {op[0] - pos[0], op[1] - pos[1], op[2] - pos[2]};
        accel[o] = 0.0;
        if (objects->cooperative[o]) {
            backup_path theirs;
            if (their_path(shield, route, objects, o, &theirs)) {
                key[o] = path_floor(&theirs, pos, dt);
                accel[o] = path_accel(&theirs);
                set.accel_max = larger(set.accel_max, accel[o]);
            } else {
                set.stuck = 1;
                key[o] = -INFINITY;
            }
        } else if (objects->mobile[o]) {
            double sweep[3] = {3.0 * dt * ov[0], 3.0 * dt * ov[1], 3.0 * dt * ov[2]}, c[3];
            closest_to_origin(gap, sweep, c);
            key[o] = sqrt(dot(c, c));
        } else {
            key[o] = sqrt(dot(gap, gap));
        }
        start[bucket_of(key[o]) + 1]++; /* (counts, shifted by one) */
    }
    for (int b = 0; b < SENSED_BUCKETS; b++) start[b + 1] += start[b];
    for (int o = 0; o < n; o++) { /* start[b]: the next free position of bucket b */
        int bucket = bucket_of(key[o]), at = start[bucket]++;
        order[at] = o;
        edge[at] = bucket == 0 ? -INFINITY : (bucket - 1) * SENSED_BUCKET;
    }
    set.key = key;
    set.accel = accel;
    set.edge = edge;
    set.order = order;
    return set;
}

/* The object at position i of the sensed set's order. */
static inline int sensed_at(const sensed_set *sensed, int i) { return sensed->order ? sensed->order[i] : i; }

static int path_safe(const cs_shield *shield, const cs_route *route, int corridor, const double pos[3],
                     const double vel[3], const double a[3], const sensed_set *sensed, int mobile_steps,
                     const wall_rule *rule) {
    const cs_objects *objects = sensed->objects;
    if (!all_finite(a, 3)) return 0;
    const cs_settings *st = &shield->settings;
    double dt = st->dt, d = shield->row_distance, zero[3] = {0.0, 0.0, 0.0};
    double next_v[3] = {vel[0] + a[0] * dt, vel[1] + a[1] * dt, vel[2] + a[2] * dt};
    if (sqrt(dot(a, a)) > st->a_max + 1e-9 || sqrt(dot(next_v, next_v)) > st->v_max + 1e-9) return 0;
    backup_path mine;
    if (!path_of(shield, route, pos, vel, a, &mine)) return 0;
    /* Every point of my path lies within mine_reach of pos (path_reach). */
    double mine_reach = path_reach(&mine, pos, dt), mine_accel = path_accel(&mine);
    /* An object unsensed now is farther than R_s from pos: a path within R_s - margin - D of pos keeps at
       least D from it. */
    if (st->sensing_guarantee && mine_reach > st->sensing_radius - st->sensing_margin - d) return 0;
    if (!path_inside_route(shield, route, corridor, &mine, rule)) return 0;
    if (sensed->stuck) return 0;
    mine_reach += sqrt(dot(vel, vel)) * dt * 1e-12 + 1e-9; /* (rounding) */
    int n_obj = objects ? objects->count : 0;
    for (int i = 0; i < n_obj; i++) { /* nearest first: a conflict, where there is one, ends it soonest */
        int o = sensed_at(sensed, i);
        const double *op = objects->pos + 3 * o, *ov = objects->vel + 3 * o;
        if (objects->cooperative[o]) { /* another UAV of this route (their_path) */
            if (sensed->key && sensed->key[o] - chord_slack(mine_reach, mine_accel + sensed->accel[o], dt) >= d)
                continue; /* every step's chord test passes */
            backup_path theirs;
            if (!their_path(shield, route, objects, o, &theirs)) return 0;
            if (!sensed->key && sensed->shortcuts &&
                chord_distance_floor(pos, mine_reach, mine_accel, op, path_reach(&theirs, op, dt),
                                                     path_accel(&theirs), dt) >= d)
                continue;
            if (!paths_clear(shield, &mine, &theirs, d)) return 0;
        } else if (objects->mobile[o]) {
            /* moving at most |ov| T over the T = min(steps, horizon) steps the test follows it */
            int steps = mine.steps < mobile_steps ? mine.steps : mobile_steps;
            if (sensed->shortcuts &&
                chord_distance_floor(pos, mine_reach, mine_accel, op, sqrt(dot(ov, ov)) * steps * dt, 0.0, dt) >= d)
                continue;
            if (!path_clear_of_moving(shield, &mine, op, ov, d, mobile_steps)) return 0;
        } else {
            double gap[3] = {op[0] - pos[0], op[1] - pos[1], op[2] - pos[2]};
            if (sqrt(dot(gap, gap)) > mine_reach + d) continue; /* a static object beyond my path's reach plus D */
            if (!path_clear_of_moving(shield, &mine, op, zero, d, MAX_BACKUP_STEPS + 1)) return 0;
        }
    }
    return 1;
}

int cs_path_safe(const cs_shield *shield, const cs_route *route, int corridor, const double pos[3],
                 const double vel[3], const double a[3], const cs_objects *objects, int with_mobile) {
    if (check_call(shield, route, corridor, objects, pos, vel) != CS_OK || !a) return 0;
    wall_rule rule = safe_set_rule(shield);
    sensed_set unbounded = {objects, NULL, NULL, NULL, NULL, 0.0, 0, 1};
    return path_safe(shield, route, corridor, pos, vel, a, &unbounded, with_mobile ? MAX_BACKUP_STEPS + 1 : 0,
                     &rule);
}

/* The smallest distance (m, a lower bound) from the path of command a to the moving non-cooperative
   objects at constant velocity over the step and the next two (INFINITY without any; -INFINITY when the
   backup does not come to rest); once it is at most `give_up`, some value at most that (the caller
   keeps only a clearance above give_up). */
static double moving_clearance(const cs_shield *shield, const cs_route *route, const double *pos,
                               const double *vel, const double *a, const sensed_set *sensed, double give_up) {
    const cs_objects *objects = sensed->objects;
    backup_path mine;
    if (!path_of(shield, route, pos, vel, a, &mine)) return -INFINITY;
    double dt = shield->settings.dt, least = INFINITY;
    double mine_reach = path_reach(&mine, pos, dt), mine_accel = path_accel(&mine);
    double slack = chord_slack(mine_reach, mine_accel, dt);
    int n = objects ? objects->count : 0;
    for (int i = 0; i < n && (least > give_up || !sensed->shortcuts); i++) {
        if (sensed->edge && sensed->edge[i] - slack > least) break; /* the rest keep farther */
        int o = sensed_at(sensed, i);
        if (!objects->mobile[o] || objects->cooperative[o]) continue;
        const double *op = objects->pos + 3 * o, *ov = objects->vel + 3 * o;
        /* followed over three steps: skip it when that cannot come below the least yet */
        if (sensed->shortcuts && (sensed->key ? sensed->key[o] - slack
                                              : chord_distance_floor(pos, mine_reach, mine_accel, op,
                                                                     3.0 * sqrt(dot(ov, ov)) * dt, 0.0, dt)) > least)
            continue;
        for (int k = 0; k < 3; k++) {
            double p[3], v[3], q0[3], q1[3], acc[3];
            step_start(&mine, k, p, v, acc);
            for (int j = 0; j < 3; j++) {
                q0[j] = p[j] - (op[j] + ov[j] * (k * dt));
                q1[j] = v[j] - ov[j];
            }
            double gap = quadratic_distance_below(q0, q1, acc, dt, PATH_CHORDS, sensed->shortcuts ? least : INFINITY);
            if (gap < least) least = gap;
        }
    }
    return least;
}

/* The flown step of command a: clipped onto the a_max ball, then v+ clipped to v_max along its direction
   (corridor_safe.core.kinematics.integrate). */
static void flown_step(const cs_settings *st, const double *vel, const double *a, double *flown) {
    double norm = sqrt(dot(a, a)), scale = norm > st->a_max ? st->a_max / norm : 1.0, next_v[3];
    for (int j = 0; j < 3; j++) next_v[j] = vel[j] + a[j] * scale * st->dt;
    double speed = sqrt(dot(next_v, next_v)), shrink = speed > st->v_max ? st->v_max / speed : 1.0;
    for (int j = 0; j < 3; j++) flown[j] = (next_v[j] * shrink - vel[j]) / st->dt;
}

/* A moving object threatens every command the horizons allow: of the flown nominal, its blends toward
   the target at 1/4, 1/2 and 3/4, the target and the a_max polytope's directions, those whose path passes
   `rule` ignoring moving objects, the one farthest from the moving objects over three steps (ties: the
   earlier).  Returns 1 with the result set (the nominal: CS_NOMINAL when it needed no projection), else 0. */
static int evade(const cs_shield *shield, const cs_route *route, int corridor, const double *pos,
                 const double *vel, const double *start, const double *target, const sensed_set *sensed,
                 const wall_rule *rule, int found_outcome, int nominal_outcome, cs_result *result) {
    const cs_settings *st = &shield->settings;
    double candidates[31][3], best_gap = -INFINITY;
    int n = 0, best = -1;
    memcpy(candidates[n++], start, 3 * sizeof(double));
    for (int q = 1; q <= 3; q++, n++)
        for (int j = 0; j < 3; j++) candidates[n][j] = start[j] + 0.25 * q * (target[j] - start[j]);
    memcpy(candidates[n++], target, 3 * sizeof(double));
    for (int i = 0; i < shield->n_accel; i++, n++) {
        double direction[3];
        for (int j = 0; j < 3; j++) direction[j] = st->a_max * shield->accel_normals[i][j];
        flown_step(st, vel, direction, candidates[n]);
    }
    for (int i = 0; i < n; i++) {
        if (!path_safe(shield, route, corridor, pos, vel, candidates[i], sensed, 0, rule)) continue;
        double gap = moving_clearance(shield, route, pos, vel, candidates[i], sensed, best_gap + 1e-9);
        if (gap > best_gap + 1e-9) {
            best_gap = gap;
            best = i;
        }
    }
    if (best < 0) return 0;
    memcpy(result->accel, candidates[best], 3 * sizeof(double));
    memcpy(result->flown, candidates[best], 3 * sizeof(double));
    result->blend = best == 0 ? 0.0 : (best <= 4 ? 0.25 * best : 1.0);
    result->outcome = best == 0 ? nominal_outcome : found_outcome;
    return 1;
}

/* The nominal (projected on the a_max ball) when its path is safe under `rule`, else the blend start +
   lambda (target - start) with the smallest lambda bisection finds whose path is safe; first with moving
   non-cooperative objects kept clear at constant velocity, then (when there are any) without them.
   Returns 1 with result->accel and outcome set, 0 when none passes (or the nominal is not finite). */
static int first_safe_blend(const cs_shield *shield, const cs_route *route, int corridor, const double *pos,
                            const double *vel, const double *a_nom, const double *target,
                            const sensed_set *sensed, const wall_rule *rule, int found_outcome,
                            int target_outcome, cs_result *result) {
    const cs_objects *objects = sensed->objects;
    const cs_settings *st = &shield->settings;
    if (!all_finite(a_nom, 3)) return 0;
    int has_mobile = 0;
    for (int o = 0; objects && o < objects->count; o++)
        has_mobile |= objects->mobile[o] && !objects->cooperative[o];
    /* The step the dynamics fly for the nominal: clipped onto the a_max ball, then v+ clipped to v_max
       along its direction (corridor_safe.core.kinematics.integrate); within both balls, as the blends. */
    double norm = sqrt(dot(a_nom, a_nom)), scale = norm > st->a_max ? st->a_max / norm : 1.0, start[3];
    flown_step(st, vel, a_nom, start);
    int projected = norm > st->a_max * (1.0 + 1e-12); /* (beyond the rounding of a_max itself) */
    /* Moving objects clear until rest; else the evasion that keeps farthest from them over three steps
       (shorter horizons chose braking in front of an oncoming object); only then not at all. */
    static const int horizons[] = {MAX_BACKUP_STEPS + 1, 0};
    for (int h = has_mobile ? 0 : 1; h < 2; h++) {
        int tier = horizons[h];
        if (tier == 0 && has_mobile &&
            evade(shield, route, corridor, pos, vel, start, target, sensed, rule, found_outcome,
                  found_outcome == CS_BLENDED && !projected ? CS_NOMINAL : found_outcome, result)) {
            if (result->outcome == CS_NOMINAL || (result->blend == 0.0 && !projected))
                memcpy(result->accel, a_nom, 3 * sizeof(double)); /* the nominal as given */
            return 1;
        }
        if (path_safe(shield, route, corridor, pos, vel, start, sensed, tier, rule)) {
            /* the nominal itself (the dynamics clip its speed), or its projection onto the a_max ball */
            for (int j = 0; j < 3; j++) result->accel[j] = projected ? a_nom[j] * scale : a_nom[j];
            memcpy(result->flown, start, sizeof(start));
            result->outcome = found_outcome == CS_BLENDED && !projected ? CS_NOMINAL : found_outcome;
            return 1;
        }
        double lo = 0.0, hi = 1.0, best[3];
        int found = 0;
        for (int i = 0; i < st->blend_steps; i++) {
            double mid = 0.5 * (lo + hi), a[3];
            for (int j = 0; j < 3; j++) a[j] = start[j] + mid * (target[j] - start[j]);
            if (path_safe(shield, route, corridor, pos, vel, a, sensed, tier, rule)) {
                hi = mid;
                memcpy(best, a, sizeof(best));
                found = 1;
            } else {
                lo = mid;
            }
        }
        if (found) {
            memcpy(result->accel, best, sizeof(best));
            memcpy(result->flown, best, sizeof(best));
            result->blend = hi;
            result->outcome = found_outcome;
            return 1;
        }
        if (tier > 0 && path_safe(shield, route, corridor, pos, vel, target, sensed, tier, rule)) {
            memcpy(result->accel, target, 3 * sizeof(double));
            memcpy(result->flown, target, 3 * sizeof(double));
            result->blend = 1.0;
            result->outcome = target_outcome;
            return 1; /* the target keeps clear of the moving objects too: prefer it to ignoring them */
        }
    }
    return 0;
}

/* wall_clearance, and past the final end plane the final extension's (m; -INFINITY outside both). */
static double wall_or_final(const cs_route *route, int corridor, const double *x) {
    double wall = wall_clearance(route, corridor, x), along, lateral;
    int last = route->n_corridors - 1;
    if (isfinite(wall) || corridor + HANDOVER_LOOKAHEAD - 1 < last) return wall;
    beyond_final_plane(route, x, &along, &lateral);
    return along >= 0.0 ? route->corridors[last].tube_radius - lateral : wall;
}

/* How a candidate's path fares, for a state outside the safe set where no path passes (least_harm), each
   measure clipped at 0: harm[0] the smallest distance to a sensed object minus two body radii (moving
   non-cooperative ones over two steps at constant velocity, cooperative UAVs along their committed step
   and backup), harm[1] how much deeper than now the body goes through the wall (in-step), harm[2] that
   distance minus D, harm[3] the smallest wall_or_final minus the body radius and wall margin from the next
   position on (8 samples a step), the path's backups turning at most `share` of a_max (backup_turning).
   All -INFINITY for a path whose backup (or a cooperative UAV's) does not come to rest.  Once harm[0] is
   sure to fall more than 1e-9 below give_up, it returns with that harm[0] and the rest -INFINITY:
   least_harm keeps only a candidate whose harm[0] is not below the best's. */
static void harm_of(const cs_shield *shield, const cs_route *route, int corridor, const double *pos,
                    const double *vel, const double *a, double share, const sensed_set *sensed, double wall_now,
                    double give_up, double harm[4]) {
    const cs_objects *objects = sensed->objects;
    const cs_settings *st = &shield->settings;
    double dt = st->dt, d = shield->row_distance;
    backup_path mine;
    harm[0] = harm[1] = harm[2] = harm[3] = -INFINITY;
    if (!path_turning(shield, route, pos, vel, a, share, &mine) || sensed->stuck) return;
    /* Only distances below max(D, 2 body radii) matter (the measures are clipped at 0): an object whose
       every chord test keeps at least the smaller of that and the least yet is skipped. */
    double enough = larger(d, 2.0 * st->body_radius), least = INFINITY;
    double mine_reach = path_reach(&mine, pos, dt), mine_accel = path_accel(&mine);
    double slack = chord_slack(mine_reach, mine_accel + sensed->accel_max, dt);
    int n = objects ? objects->count : 0;
    for (int i = 0; i < n; i++) {
        double limit = least < enough ? least : enough;
        if (sensed->edge && sensed->edge[i] - slack > limit) break; /* the rest keep farther */
        int o = sensed_at(sensed, i);
        const double *op = objects->pos + 3 * o, *ov = objects->vel + 3 * o;
        backup_path theirs;
        int coop = objects->cooperative[o], mobile = objects->mobile[o] && !coop;
        if (sensed->key && sensed->key[o] - chord_slack(mine_reach, mine_accel + sensed->accel[o], dt) > limit)
            continue;
        if (coop && !their_path(shield, route, objects, o, &theirs)) return;
        int steps = coop && theirs.steps > mine.steps ? theirs.steps : mine.steps;
        if (mobile && steps > 2) steps = 2;
        if (!sensed->key && sensed->shortcuts) { /* without the index: the same skip by reach */
            double their_reach = coop     ? path_reach(&theirs, op, dt)
                                 : mobile ? sqrt(dot(ov, ov)) * (steps + 1) * dt /* followed over steps 0..steps */
                                          : 0.0;
            double their_accel = coop ? path_accel(&theirs) : 0.0;
            if (chord_distance_floor(pos, mine_reach, mine_accel, op, their_reach, their_accel, dt) > limit) continue;
        }
        for (int k = 0; k <= steps; k++) {
            double p0[3], v0[3], a0[3], p1[3], v1[3], a1[3], q0[3], q1[3], q2[3];
            step_start(&mine, k, p0, v0, a0);
            if (coop) {
                step_start(&theirs, k, p1, v1, a1);
            } else {
                for (int j = 0; j < 3; j++) {
                    p1[j] = op[j] + (mobile ? ov[j] * (k * dt) : 0.0);
                    v1[j] = mobile ? ov[j] : 0.0;
                    a1[j] = 0.0;
                }
            }
            for (int j = 0; j < 3; j++) {
                q0[j] = p0[j] - p1[j];
                q1[j] = v0[j] - v1[j];
                q2[j] = a0[j] - a1[j];
            }
            double gap = quadratic_distance_below(q0, q1, q2, dt, PATH_CHORDS,
                                                  sensed->shortcuts ? (least < enough ? least : enough) : INFINITY);
            if (gap < least) least = gap;
        }
        if (sensed->shortcuts && least - 2.0 * st->body_radius < give_up - 1e-9) { /* worse than the best: out */
            harm[0] = least - 2.0 * st->body_radius;
            return;
        }
    }
    double clearance = st->body_radius + st->wall_margin, worst = INFINITY, in_step = INFINITY;
    for (int k = 0; k < mine.steps; k++) {
        for (int i = 1; i <= 8; i++) {
            double t = i * dt / 8.0, x[3];
            for (int j = 0; j < 3; j++) x[j] = mine.p[k][j] + mine.v[k][j] * t + 0.5 * mine.a[k][j] * t * t;
            double wall = wall_or_final(route, corridor, x);
            if (wall < in_step) in_step = wall;
            if ((k > 0 || i == 8) && wall < worst) worst = wall; /* from the next position on: where it goes */
        }
    }
    /* How much deeper than now (wall_now: wall_or_final of pos) the body goes through the wall or out of
       the route, in-step positions included (0 where the wall distance is not defined now: outside every
       corridor span of the window). */
    double limit = wall_now < st->body_radius ? wall_now : st->body_radius;
    harm[0] = least - 2.0 * st->body_radius; /* a collision: centres nearer than two body radii */
    harm[1] = isfinite(wall_now) ? in_step - limit : 0.0;
    harm[2] = least - d;
    harm[3] = worst - clearance;
    for (int q = 0; q < 4; q++)
        if (harm[q] > 0.0) harm[q] = 0.0;
}

/* Outside the safe set with no path that passes: of the flown nominal, cs_recovery's command, the backup,
   the backup turning up to ESCAPE_TURN_SHARE and the a_max ball's polytope directions (each as the dynamics
   fly it; cs_recovery's first with recovery_first), the one whose path (harm_of, each measure clipped at 0,
   compared in this order) comes least deep into a collision (centres nearer than two body radii), then
   takes the body least deeper through the wall than it is now (in-step), then keeps sensed objects clear
   best (up to D), then the wall (up to the clearance); ties go to the earlier candidate. Each candidate's
   path is judged with the settings' backup after its step and, when that turns less, with a backup turning
   up to ESCAPE_TURN_SHARE of a_max along a torus, the better of the two counting: straight braking alone
   cannot keep a UAV handed over at v_max onto the outer lane of a tight torus inside, a command toward the
   ring axis now and then can, and each later call chooses again.
   Sets accel, flown and outcome (CS_BRAKING_UNSAFE when it is the backup, else CS_RECOVERING). */
static void least_harm(const cs_shield *shield, const cs_route *route, int corridor, const double *pos,
                       const double *vel, const double *a_nom, const sensed_set *sensed, int recovery_first,
                       cs_result *result) {
    const cs_settings *st = &shield->settings;
    double candidates[30][3];
    int n = 0, backup_index;
    if (recovery_first && cs_recovery(shield, route, corridor, pos, vel, candidates[n]) == CS_OK) n++;
    if (all_finite(a_nom, 3)) memcpy(candidates[n++], a_nom, 3 * sizeof(double));
    if (!recovery_first && cs_recovery(shield, route, corridor, pos, vel, candidates[n]) == CS_OK) n++;
    backup_index = n;
    cs_backup(shield, route, pos, vel, candidates[n++]);
    if (st->backup_turn_share < ESCAPE_TURN_SHARE)
        backup_turning(shield, route, pos, vel, ESCAPE_TURN_SHARE, candidates[n++]);
    for (int i = 0; i < shield->n_accel; i++, n++)
        for (int j = 0; j < 3; j++) candidates[n][j] = st->a_max * shield->accel_normals[i][j];
    int best = backup_index;
    double least[4] = {-INFINITY, -INFINITY, -INFINITY, -INFINITY}, flown[30][3];
    double wall_now = wall_or_final(route, corridor, pos); /* (the same for every candidate) */
    for (int i = 0; i < n; i++) {
        /* the command within the a_max ball, and the step the dynamics fly for it (that step can exceed
           a_max only when the UAV is already beyond v_max: the speed clip then brakes it harder) */
        double norm = sqrt(dot(candidates[i], candidates[i])), scale = norm > st->a_max ? st->a_max / norm : 1.0;
        for (int j = 0; j < 3; j++) candidates[i][j] *= scale;
        flown_step(st, vel, candidates[i], flown[i]);
        double shares[2] = {st->backup_turn_share, ESCAPE_TURN_SHARE};
        for (int s = 0; s < (st->backup_turn_share < ESCAPE_TURN_SHARE ? 2 : 1); s++) {
            double harm[4];
            harm_of(shield, route, corridor, pos, vel, flown[i], shares[s], sensed, wall_now, least[0], harm);
            int q = 0;
            while (q < 3 && fabs(harm[q] - least[q]) <= 1e-9) q++; /* the first measure that differs */
            if (harm[q] > least[q] + 1e-9) {
                best = i;
                memcpy(least, harm, sizeof(least));
            }
        }
    }
    memcpy(result->accel, candidates[best], 3 * sizeof(double));
    memcpy(result->flown, flown[best], 3 * sizeof(double));
    result->blend = best == backup_index ? 1.0 : 0.0;
    result->outcome = best == backup_index ? CS_BRAKING_UNSAFE : CS_RECOVERING;
}

/* Around an obstacle: the blends of the flown nominal toward each a_max polytope direction at 1/4, 1/2 and
   1, the one nearest the nominal whose path passes - keeping moving objects clear over two steps when any
   does, else ignoring them - when it changes the nominal's step by less than `within` (m/s^2).  Returns 1
   with the result set (CS_BLENDED), else 0. */
static int steer_around(const cs_shield *shield, const cs_route *route, int corridor, const double *pos,
                        const double *vel, const double *a_nom, const sensed_set *sensed,
                        const wall_rule *rule, double within, cs_result *result) {
    const cs_settings *st = &shield->settings;
    if (!all_finite(a_nom, 3)) return 0;
    double start[3], best[2][3], best_change[2] = {within, within}; /* [0]: moving objects clear too */
    int found[2] = {0, 0};
    flown_step(st, vel, a_nom, start);
    for (int i = 0; i < shield->n_accel; i++) {
        for (int q = 0; q < 3; q++) { /* nearest the nominal first: the first that passes is this direction's */
            double share = 0.25 * (1 << q), a[3], change[3];
            for (int j = 0; j < 3; j++) {
                a[j] = start[j] + share * (st->a_max * shield->accel_normals[i][j] - start[j]);
                change[j] = a[j] - start[j];
            }
            double size = sqrt(dot(change, change));
            if (size >= best_change[0]) break; /* (best_change[1] <= best_change[0]) */
            if (!path_safe(shield, route, corridor, pos, vel, a, sensed, 0, rule)) continue;
            int clear = path_safe(shield, route, corridor, pos, vel, a, sensed, 2, rule);
            for (int k = clear ? 0 : 1; k < 2; k++) {
                if (size < best_change[k]) {
                    memcpy(best[k], a, sizeof(a));
                    best_change[k] = size;
                    found[k] = 1;
                }
            }
            break;
        }
    }
    int k = found[0] ? 0 : 1;
    if (!found[k]) return 0;
    memcpy(result->accel, best[k], sizeof(best[k]));
    memcpy(result->flown, best[k], sizeof(best[k]));
    result->blend = 1.0;
    result->outcome = CS_BLENDED;
    return 1;
}

/* The braking-path filter (cs_filter with safe_set CS_BRAKING_PATH): the nominal (projected on the a_max
   ball) when its path is safe, else the blend a_nom + lambda (b - a_nom) toward the braking command b with
   the smallest lambda bisection finds whose path is safe, else b.  First with moving non-cooperative
   objects kept clear at constant velocity, then (when there are any) without them. */
static void braking_path_filter(const cs_shield *shield, const cs_route *route, int corridor,
                                const double *pos, const double *vel, const double *a_nom,
                                const sensed_set *sensed, cs_result *result) {
    double brake[3];
    cs_backup(shield, route, pos, vel, brake);
    wall_rule rule = safe_set_rule(shield);
    memcpy(result->flown, brake, sizeof(brake)); /* the backup's, unless a search below finds better */
    if (first_safe_blend(shield, route, corridor, pos, vel, a_nom, brake, sensed, &rule, CS_BLENDED, CS_BRAKING,
                         result)) {
        const cs_settings *st = &shield->settings;
        if (result->outcome != CS_BLENDED || result->blend < 0.75 || sqrt(dot(vel, vel)) > st->a_max * st->dt)
            return;
        /* Nearly stopped and mostly braking: a nominal that presses into an obstacle may pass it by steering
           instead, rather than wait behind it. */
        double flown_nominal[3], change[3];
        flown_step(st, vel, a_nom, flown_nominal);
        for (int j = 0; j < 3; j++) change[j] = result->flown[j] - flown_nominal[j];
        cs_result around = *result;
        if (steer_around(shield, route, corridor, pos, vel, a_nom, sensed, &rule, sqrt(dot(change, change)),
                         &around))
            *result = around;
        return;
    }
    /* A nominal that no braking makes safe pushes toward the wall: blend it toward the centre line instead
       (cs_recovery's command), which keeps a UAV at rest from waiting there for ever. */
    double toward[3];
    int steer = cs_recovery(shield, route, corridor, pos, vel, toward) == CS_OK;
    if (steer && first_safe_blend(shield, route, corridor, pos, vel, a_nom, toward, sensed, &rule, CS_BLENDED,
                                  CS_BLENDED, result))
        return;
    if (steer_around(shield, route, corridor, pos, vel, a_nom, sensed, &rule, INFINITY, result)) return;
    memcpy(result->accel, brake, sizeof(brake));
    memcpy(result->flown, brake, sizeof(brake));
    result->blend = 1.0;
    if (path_safe(shield, route, corridor, pos, vel, brake, sensed, 0, &rule)) {
        result->outcome = CS_BRAKING;
        return;
    }
    /* Outside the safe set.  Where the wall is nearer than the rule keeps (a UAV released against it, or
       handed over drifting toward it): the same search toward cs_recovery's command, with the wall kept no
       nearer than it is now, never nearer at the next position, and certified on samples 10x as dense;
       every sensed object, the speed bounds and the sensing reach as in the safe set. */
    double now = wall_clearance(route, corridor, pos);
    if (isfinite(now) && now < rule.clearance + rule.spacing) {
        wall_rule relaxed = {now - 0.1 * rule.spacing, 0.1 * rule.spacing, now};
        if (steer &&
            first_safe_blend(shield, route, corridor, pos, vel, a_nom, toward, sensed, &relaxed, CS_RECOVERING,
                             CS_RECOVERING, result))
            return;
    }
    least_harm(shield, route, corridor, pos, vel, a_nom, sensed, 0, result);
}

/* ------------------------------------------------------------------ the common path */
int cs_filter(const cs_shield *shield, const cs_route *route, int corridor, const double pos[3],
              const double vel[3], const double accel_nominal[3], const cs_objects *objects,
              int use_closed_form, cs_workspace *ws, cs_result *result) {
    int err = check_call(shield, route, corridor, objects, pos, vel);
    if (err != CS_OK) return err;
    if (!ws || !result || !accel_nominal) return CS_ERR_ARGUMENT;
    memset(result, 0, sizeof(*result));
    arena a = arena_of(ws);
    sensed_set sensed = {objects, NULL, NULL, NULL, NULL, 0.0, 0, !ws->exhaustive};
    if (shield->settings.safe_set == CS_BRAKING_PATH && !ws->exhaustive)
        sensed = bound_sensed(shield, route, pos, objects, &a);
    if (!cs_inside_route(shield, route, corridor, pos)) {
        if (shield->settings.safe_set == CS_BRAKING_PATH) { /* back, keeping sensed objects clear */
            least_harm(shield, route, corridor, pos, vel, accel_nominal, &sensed, 1, result);
            result->outcome = CS_RECOVERY;
            return CS_OK;
        }
        result->outcome = CS_RECOVERY;
        err = cs_recovery(shield, route, corridor, pos, vel, result->accel);
        memcpy(result->flown, result->accel, sizeof(result->flown));
        return err;
    }
    if (shield->settings.safe_set == CS_BRAKING_PATH) {
        braking_path_filter(shield, route, corridor, pos, vel, accel_nominal, &sensed, result);
        return CS_OK;
    }
    if (!all_finite(accel_nominal, 3)) { /* nothing to filter: the caller brakes (steps 6-7) */
        result->outcome = CS_NOMINAL_NOT_FINITE;
        return CS_OK;
    }
    err = build_problem(shield, route, corridor, pos, vel, accel_nominal, objects, &a, &result->problem);
    if (err != CS_OK) return err;
    cs_problem *problem = &result->problem;
    result->rows = problem->n_rows;
    double worst = cs_violation(problem, accel_nominal, 0.0);
    if (!isfinite(worst)) return CS_ERR_ARGUMENT; /* a row overflowed: inputs too large to shield */
    if (worst <= 0.0) {
        result->outcome = CS_NOMINAL;
        memcpy(result->accel, accel_nominal, sizeof(result->accel));
        return CS_OK;
    }
    if (!use_closed_form) {
        result->outcome = CS_NEEDS_SOLVER;
        return CS_OK;
    }
    cs_workspace rest = {a.next, (size_t)(a.end - a.next), NULL, 0};
    double t0 = ws->clock_us ? ws->clock_us() : 0.0, sigma = 0.0;
    int found = cs_closed_form(shield, problem, &rest, result->accel, &sigma);
    if (ws->clock_us) result->closed_form_us = ws->clock_us() - t0;
    if (found < 0) return found;
    if (!found) {
        result->outcome = CS_NEEDS_SOLVER;
        memset(result->accel, 0, sizeof(result->accel));
        return CS_OK;
    }
    result->sigma = sigma;
    result->outcome = cs_recheck(shield, route, corridor, pos, vel, result->accel, objects)
                          ? CS_CLOSED_FORM
                          : CS_CLOSED_FORM_REJECTED;
    return CS_OK;
}
