/* The shield's common path in C: route check, rows, nominal test, closed form, re-check of the next state.

   A compiled copy of what shields/constraints.py, shields/qp.py (solve_closed_form) and the checks of
   shields/cbf.py compute in numpy, for one UAV per call; the Python code is the reference (the tests
   compare both on thousands of recorded views) and is what runs for everything this path defers:
   a UAV outside its route, a problem the closed form does not answer, a failed re-check, a stop
   segment reaching past the corridors handed in.  Frames and units as there: global frame, metres,
   seconds.  Only plain C and the CPython buffer protocol (no numpy headers). */

#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

enum { TORUS = 1 };
enum { NOMINAL = 0, CLOSED_FORM = 1, DEFER = 2 };

/* Slots of the configuration vector built by shields/fast.py (keep in step with FAST_CONFIG_SLOTS). */
enum { C_DT, C_AMAX, C_VMAX, C_VCAP, C_KAPPA, C_TSTOP, C_AOFF, C_DCOLL, C_DSIM, C_ACCEPT, C_WSLACK, C_GTOL,
       C_MAXROWS, C_POOL0, C_SEARCH, C_CFTOL, C_NSAMPLES, C_NACCEL, C_HEADER };

/* Slots of a packed corridor shape (CorridorShape.packed). */
enum { S_KIND, S_LENGTH, S_BIGR, S_ANGLE, S_TUBER, S_STRETCH, S_ORIGIN = 6, S_ROT = 9, S_STARTC = 18,
       S_STARTT = 21, S_ENDC = 24, S_ENDT = 27, S_NWALL = 30, S_NCONE, S_NSTRAIGHT, S_HEADER };

#define MAX_SHAPES 4
#define MAX_POOL 16
#define SEGMENT_PROBES 9
#define MAX_CONES 64

typedef struct {
    int kind, n_wall, n_cone, n_straight;
    double length, big_r, angle, tube_r, stretch;
    const double *origin, *rot, *start_c, *start_t, *end_c, *end_t;
    const double *wall_g, *wall_h, *c0, *ck, *straight_g, *straight_h;
} Shape;

static inline double dot(const double *a, const double *b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

static int parse_shape(const double *d, Py_ssize_t n, Shape *s) {
    if (n < S_HEADER) return -1;
    s->kind = (int)d[S_KIND];
    s->length = d[S_LENGTH]; s->big_r = d[S_BIGR]; s->angle = d[S_ANGLE]; s->tube_r = d[S_TUBER];
    s->stretch = d[S_STRETCH];
    s->origin = d + S_ORIGIN; s->rot = d + S_ROT; s->start_c = d + S_STARTC; s->start_t = d + S_STARTT;
    s->end_c = d + S_ENDC; s->end_t = d + S_ENDT;
    s->n_wall = (int)d[S_NWALL]; s->n_cone = (int)d[S_NCONE]; s->n_straight = (int)d[S_NSTRAIGHT];
    if (s->n_cone > MAX_CONES || s->n_wall < 0 || s->n_straight < 0) return -1;
    if (n != S_HEADER + 4 * s->n_wall + 2 * s->n_cone + 4 * s->n_straight) return -1;
    const double *p = d + S_HEADER;
    s->wall_g = p; p += 3 * s->n_wall;
    s->wall_h = p; p += s->n_wall;
    s->c0 = p; p += s->n_cone;
    s->ck = p; p += s->n_cone;
    s->straight_g = p; p += 3 * s->n_straight;
    s->straight_h = p;
    return 0;
}

/* Local coordinates rotation^T (p - origin): rotation's columns are the frame's axes. */
static inline void to_local(const Shape *s, const double *p, double *x, double *y, double *z) {
    double d0 = p[0] - s->origin[0], d1 = p[1] - s->origin[1], d2 = p[2] - s->origin[2];
    const double *r = s->rot;
    *x = r[0] * d0 + r[3] * d1 + r[6] * d2;
    *y = r[1] * d0 + r[4] * d1 + r[7] * d2;
    *z = r[2] * d0 + r[5] * d1 + r[8] * d2;
}

/* geometry.span_and_wall_one for one point: progress along the centre line from the start plane, the
   span length, and the distance inside the tube wall. */
static void span_and_wall(const Shape *s, const double *p, double *progress, double *span, double *wall) {
    double x, y, z;
    to_local(s, p, &x, &y, &z);
    double rho = hypot(x, y), centre;
    if (s->kind == TORUS) {
        double mu = s->angle, alpha0 = 0.5 * M_PI - mu;
        double m = fmod(atan2(y, x) - alpha0 - 0.5 * mu + M_PI, 2.0 * M_PI);
        if (m < 0.0) m += 2.0 * M_PI;  /* numpy's mod: the sign of the divisor */
        *progress = s->big_r * (m - M_PI + 0.5 * mu);
        *span = s->big_r * mu;
        centre = hypot(rho - s->big_r, z);
    } else {
        *progress = z + 0.5 * s->length;
        *span = s->length;
        centre = rho;
    }
    *wall = s->tube_r - centre;
}

/* CBFShield._inside_route for one point: inside one of the shapes handed in, or (when the last of them
   is the route's final corridor) past its end plane inside the straight extension of its tube. */
static int inside_route(const Shape *sh, int n_sh, int final_in, const double *p, double tol) {
    for (int k = 0; k < n_sh; k++) {
        double progress, span, wall;
        span_and_wall(&sh[k], p, &progress, &span, &wall);
        if (wall >= -tol && progress >= -tol && progress <= span + tol) return 1;
    }
    if (final_in) {
        const Shape *s = &sh[n_sh - 1];
        double rel[3] = {p[0] - s->end_c[0], p[1] - s->end_c[1], p[2] - s->end_c[2]};
        double along = dot(rel, s->end_t);
        double lat[3] = {rel[0] - along * s->end_t[0], rel[1] - along * s->end_t[1], rel[2] - along * s->end_t[2]};
        if (along > 0.0 && sqrt(dot(lat, lat)) <= s->tube_r) return 1;
    }
    return 0;
}

/* Raw rows g . a <= h before pruning. */
typedef struct { double *g, *h; char *soft, *object; int n, cap; } Rows;

static inline void add_row(Rows *r, double g0, double g1, double g2, double h, char soft, char object) {
    double *g = r->g + 3 * r->n;
    g[0] = g0; g[1] = g1; g[2] = g2;
    r->h[r->n] = h; r->soft[r->n] = soft; r->object[r->n] = object;
    r->n++;
}

/* Planes (g, h) held by point q0 + c a:  (c g) . a <= h - g . q0. */
static void add_planes(Rows *r, const double *g, const double *h, int n, const double *q0, double c) {
    for (int i = 0; i < n; i++) {
        const double *gi = g + 3 * i;
        add_row(r, c * gi[0], c * gi[1], c * gi[2], h[i] - dot(gi, q0), 0, 0);
    }
}

/* constraints._torus_inner_rows */
static void torus_inner_rows(Rows *r, const Shape *s, const double q0[2][3], const double c[2], const double *seg0,
                             const double *seg1) {
    double sx[SEGMENT_PROBES], sy[SEGMENT_PROBES], sz[SEGMENT_PROBES], rho[SEGMENT_PROBES];
    const double *rot = s->rot;
    double ex[3] = {rot[0], rot[3], rot[6]}, ey[3] = {rot[1], rot[4], rot[7]}, ez[3] = {rot[2], rot[5], rot[8]};
    for (int i = 0; i < SEGMENT_PROBES; i++) {
        double f = (double)i / (SEGMENT_PROBES - 1), q[3];
        for (int j = 0; j < 3; j++) q[j] = seg0[j] + f * (seg1[j] - seg0[j]) - s->origin[j];
        sx[i] = dot(ex, q); sy[i] = dot(ey, q); sz[i] = dot(ez, q);
        rho[i] = hypot(sx[i], sy[i]);
    }
    double normals[MAX_CONES][3];
    int nf = s->n_cone;
    for (int f = 0; f < nf; f++) {
        int best = 0;
        double k = s->ck[f], low = rho[0] - k * sz[0];
        for (int i = 1; i < SEGMENT_PROBES; i++) {
            double v = rho[i] - k * sz[i];
            if (v < low) { low = v; best = i; }
        }
        double scale = rho[best] > 1e-9 ? rho[best] : 1e-9;
        for (int j = 0; j < 3; j++) normals[f][j] = (sx[best] * ex[j] + sy[best] * ey[j]) / scale - k * ez[j];
    }
    for (int p = 0; p < 2; p++) {
        double rel[3] = {q0[p][0] - s->origin[0], q0[p][1] - s->origin[1], q0[p][2] - s->origin[2]};
        for (int f = 0; f < nf; f++)
            add_row(r, -c[p] * normals[f][0], -c[p] * normals[f][1], -c[p] * normals[f][2],
                    dot(rel, normals[f]) - s->c0[f], 0, 0);
    }
}

/* constraints.corridor_rows.  Returns 0, or -1 when the stop segment reaches past the shapes handed in. */
static int corridor_rows(Rows *r, const double *cfg, const Shape *sh, int n_sh, int final_in, const double *pos,
                         const double *vel) {
    double dt = cfg[C_DT], t_stop = cfg[C_TSTOP];
    double c[2] = {0.5 * dt * dt, 0.5 * dt * dt + t_stop * dt};
    double q0[2][3], seg1[3];
    for (int j = 0; j < 3; j++) {
        q0[0][j] = pos[j] + vel[j] * dt;
        q0[1][j] = pos[j] + vel[j] * (dt + t_stop);
        seg1[j] = pos[j] + t_stop * vel[j];
    }
    double dilation = c[1] * cfg[C_AMAX];
    int spanned = 1, beyond_last = 0;
    for (;;) {
        const Shape *s = &sh[spanned - 1];
        double p0, p1, span, wall;
        span_and_wall(s, pos, &p0, &span, &wall);
        span_and_wall(s, seg1, &p1, &span, &wall);
        if ((p0 > p1 ? p0 : p1) + dilation * s->stretch <= span) break;
        if (spanned == n_sh) {
            if (final_in) { beyond_last = 1; break; }
            return -1;
        }
        spanned++;
    }
    int stop_only[MAX_SHAPES + 1];
    stop_only[0] = 0;
    for (int k = 1; k < spanned; k++) stop_only[k] = sh[k - 1].kind == TORUS && !stop_only[k - 1];
    int straight = beyond_last && sh[spanned - 1].kind == TORUS;
    for (int p = 0; p < 2; p++) {
        for (int k = 0; k < spanned; k++)
            if (p == 1 || !stop_only[k]) add_planes(r, sh[k].wall_g, sh[k].wall_h, sh[k].n_wall, q0[p], c[p]);
        if (straight) {
            const Shape *s = &sh[spanned - 1];
            add_planes(r, s->straight_g, s->straight_h, s->n_straight, q0[p], c[p]);
        }
    }
    for (int k = 0; k < spanned; k++)
        if (sh[k].kind == TORUS) torus_inner_rows(r, &sh[k], q0, c, pos, seg1);
    const double *t = sh[0].start_t;
    for (int p = 0; p < 2; p++) {
        double rel[3] = {q0[p][0] - sh[0].start_c[0], q0[p][1] - sh[0].start_c[1], q0[p][2] - sh[0].start_c[2]};
        add_row(r, -c[p] * t[0], -c[p] * t[1], -c[p] * t[2], dot(rel, t), 0, 0);
    }
    for (int k = 1; k < spanned; k++) {
        const double *tk = sh[k].start_t;
        add_row(r, -dt * tk[0], -dt * tk[1], -dt * tk[2], dot(tk, vel), 0, 0);
    }
    return 0;
}

/* constraints.object_rows: first every object's next-position row, then its next-stop-point rows. */
static void object_rows(Rows *r, const double *cfg, const double *pos, const double *vel, const double *obj_pos,
                        const double *obj_vel, const char *coop, const char *mobile, int n_obj) {
    double dt = cfg[C_DT], t_stop = cfg[C_TSTOP], kappa = cfg[C_KAPPA], d = cfg[C_DCOLL];
    double c[2] = {0.5 * dt * dt, 0.5 * dt * dt + t_stop * dt}, t[2] = {dt, dt + t_stop};
    for (int p = 0; p < 2; p++) {
        for (int i = 0; i < n_obj; i++) {
            const double *op = obj_pos + 3 * i, *ov = obj_vel + 3 * i;
            double follow = (mobile[i] || coop[i]) ? 1.0 : 0.0, share = coop[i] ? 0.5 : 1.0;
            double rp[3], rv[3], w[3], n[3];
            for (int j = 0; j < 3; j++) {
                rp[j] = pos[j] - op[j];
                rv[j] = vel[j] - ov[j] * follow;
            }
            for (int j = 0; j < 3; j++) w[j] = (rp[j] + t_stop * rv[j]) - rp[j];  /* end - start, as in numpy */
            double ww = dot(w, w), s = -dot(rp, w) / (ww > 1e-300 ? ww : 1e-300);
            s = s < 0.0 ? 0.0 : (s > 1.0 ? 1.0 : s);
            double closest[3] = {rp[0] + s * w[0], rp[1] + s * w[1], rp[2] + s * w[2]};
            double dist = sqrt(dot(closest, closest));
            if (dist <= 1e-9) {  /* the segment passes through the object: away from it, else a fixed direction */
                double gap = sqrt(dot(rp, rp));
                if (gap > 1e-9) { n[0] = rp[0] / gap; n[1] = rp[1] / gap; n[2] = rp[2] / gap; }
                else { n[0] = 1.0; n[1] = 0.0; n[2] = 0.0; }
            } else {
                for (int j = 0; j < 3; j++) n[j] = closest[j] / dist;
            }
            double n_rel_v = dot(n, rv), n_vel = dot(n, vel), n_w = mobile[i] ? n_vel : n_rel_v;
            double h = share * (dot(n, rp) + t[p] * n_rel_v - c[p] * kappa * n_w - d) + c[p] * kappa * n_vel;
            add_row(r, -c[p] * n[0], -c[p] * n[1], -c[p] * n[2], h, mobile[i], 1);
        }
    }
}

/* ------------------------------------------------------------------ closed form (qp.solve_closed_form) */
typedef struct {
    int n;                /* rows of A (the problem's rows, plus the sigma >= 0 row with slack) */
    const double *A, *W;  /* (n, 4): rows, rows of A W^-1 */
    const double *ex;     /* A x0 - b */
    double *cross;        /* (n, MAX_POOL): a_r . W^-1 a_q for the rows q of the current pool */
} CF;

typedef struct { double worst, mu[3]; int set[3], k, top; } Best;

static void fill_cross(CF *cf, const int *pool, int np_) {
    for (int r = 0; r < cf->n; r++) {
        const double *a = cf->A + 4 * r;
        for (int q = 0; q < np_; q++) {
            const double *w = cf->W + 4 * pool[q];
            cf->cross[r * MAX_POOL + q] = a[0] * w[0] + a[1] * w[1] + a[2] * w[2] + a[3] * w[3];
        }
    }
}

/* Multipliers of the set of pool positions s[0..k) (qp._multipliers); returns 0 when the Gram block is
   singular (determinant <= 1e-9). */
static int multipliers(const CF *cf, const int *pool, const int *s, int k, double *mu) {
    const double *x = cf->cross;
#define G(i, j) x[pool[s[i]] * MAX_POOL + s[j]]
    if (k == 1) {
        double det = G(0, 0);
        if (!(det > 1e-9)) return 0;
        mu[0] = cf->ex[pool[s[0]]] / det;
        return 1;
    }
    if (k == 2) {
        double a = G(0, 0), b = G(1, 1), d = G(0, 1), det = a * b - d * d;
        if (!(det > 1e-9)) return 0;
        double r1 = cf->ex[pool[s[0]]], r2 = cf->ex[pool[s[1]]];
        mu[0] = (b * r1 - d * r2) / det;
        mu[1] = (a * r2 - d * r1) / det;
        return 1;
    }
    double a = G(0, 0), b = G(1, 1), c = G(2, 2), d = G(0, 1), e = G(0, 2), f = G(1, 2);
#undef G
    double c11 = b * c - f * f, c12 = e * f - d * c, c13 = d * f - b * e;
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
static int candidates(const CF *cf, const int *pool, int np_, int k, double tol, int need, Best *best,
                      Best *found, double *row_worst) {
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
            const double *x = cf->cross + r * MAX_POOL;
            double res = cf->ex[r] - x[s[0]] * mu[0];
            for (int i = 1; i < k; i++) res -= x[s[i]] * mu[i];
            if (res > largest) { largest = res; top = r; }
            if (row_worst && res > row_worst[r]) row_worst[r] = res;
        }
        if (largest <= tol) {
            found->k = k;
            found->worst = largest;
            for (int i = 0; i < k; i++) { found->set[i] = pool[s[i]]; found->mu[i] = mu[i]; }
            return 1;
        }
        if (largest < best->worst) {
            best->worst = largest; best->k = k; best->top = top;
            for (int i = 0; i < k; i++) best->set[i] = pool[s[i]];
        }
    } while (next_subset(s, k, np_));
    return 0;
}

/* x = x0 - W^-1 A_S' mu at a KKT point. */
static void kkt_point(const CF *cf, const double *x0, const Best *found, double *x) {
    for (int j = 0; j < 4; j++) {
        x[j] = x0[j];
        for (int i = 0; i < found->k; i++) x[j] -= found->mu[i] * cf->W[4 * found->set[i] + j];
    }
}

/* Sort pool positions by descending key, ties by index (np.argsort of -key). */
static void sort_desc(int *idx, int n, const double *key) {
    for (int i = 1; i < n; i++) {
        int v = idx[i], j = i - 1;
        while (j >= 0 && key[idx[j]] < key[v]) { idx[j + 1] = idx[j]; j--; }
        idx[j + 1] = v;
    }
}

/* Returns 1 with x (4) set at the optimum, 0 when the closed form declines. */
static int closed_form(CF *cf, const double *cfg, const double *x0, int with_slack, int sigma_row, double *x,
                       double *row_worst, int *order) {
    int n = cf->n, max_rows = (int)cfg[C_MAXROWS], pool0 = (int)cfg[C_POOL0];
    if (max_rows > MAX_POOL - 1) max_rows = MAX_POOL - 1;  /* room for the sigma row; never past pool[] */
    if (pool0 > max_rows) pool0 = max_rows;
    double tol = cfg[C_CFTOL];
    int pool[MAX_POOL], np_ = 0, n_viol = 0;
    for (int r = 0; r < n; r++)
        if (cf->ex[r] > 0.0) order[n_viol++] = r;
    if (n_viol == 0) { memcpy(x, x0, 4 * sizeof(double)); return 1; }
    if (n_viol > pool0) sort_desc(order, n_viol, cf->ex);
    for (int i = 0; i < n_viol && i < pool0; i++) pool[np_++] = order[i];
    Best best = {INFINITY, {0.0, 0.0, 0.0}, {0, 0, 0}, 0, 0}, found;
    for (int k = 1; k <= 3; k++) {
        if (k == 2 && with_slack) {
            int has = 0;
            for (int i = 0; i < np_; i++) has |= pool[i] == sigma_row;
            if (!has && np_ < MAX_POOL) pool[np_++] = sigma_row;
        }
        if (np_ < k) break;
        fill_cross(cf, pool, np_);
        for (int r = 0; r < n; r++) row_worst[r] = -INFINITY;
        if (candidates(cf, pool, np_, k, tol, -1, &best, &found, row_worst)) { kkt_point(cf, x0, &found, x); return 1; }
        for (int i = 0; i < np_; i++) row_worst[pool[i]] = -INFINITY;
        int n_extra = 0;
        for (int r = 0; r < n; r++)
            if (row_worst[r] > tol) order[n_extra++] = r;
        sort_desc(order, n_extra, row_worst);
        for (int i = 0; i < n_extra && np_ < max_rows; i++) pool[np_++] = order[i];
        if (np_ > max_rows) np_ = max_rows;  /* (as the pool's concatenation is cut in qp.py) */
    }
    for (int step = 0; step < (int)cfg[C_SEARCH]; step++) {
        if (best.worst == INFINITY) return 0;
        int uni[4], nu = best.k;
        for (int i = 0; i < nu; i++) uni[i] = best.set[i];
        uni[nu++] = best.top;
        best.worst = INFINITY;
        fill_cross(cf, uni, nu);
        for (int k = 1; k <= 3 && k <= nu; k++)
            if (candidates(cf, uni, nu, k, tol, nu - 1, &best, &found, NULL)) { kkt_point(cf, x0, &found, x); return 1; }
    }
    return 0;
}

/* ------------------------------------------------------------------ re-check (CBFShield._recheck) */
static int recheck(const double *cfg, const Shape *sh, int n_sh, int final_in, const double *pos, const double *vel,
                   const double *a, const double *obj_pos, const double *obj_vel, const char *coop, int n_obj) {
    double dt = cfg[C_DT], vn[3] = {vel[0] + a[0] * dt, vel[1] + a[1] * dt, vel[2] + a[2] * dt};
    if (sqrt(dot(a, a)) > cfg[C_AMAX] + 1e-9 || sqrt(dot(vn, vn)) > cfg[C_VMAX] + 1e-9) return 0;
    int ns = (int)cfg[C_NSAMPLES];
    const double *powers = cfg + C_HEADER + 3 * (int)cfg[C_NACCEL];
    for (int i = 1; i < ns; i++) {
        const double *w = powers + 3 * i;
        double p[3];
        for (int j = 0; j < 3; j++) p[j] = w[0] * pos[j] + w[1] * vel[j] + w[2] * a[j];
        if (!inside_route(sh, n_sh, final_in, p, cfg[C_GTOL])) return 0;
    }
    double d = cfg[C_DSIM], kappa = cfg[C_KAPPA];
    for (int o = 0; o < n_obj; o++) {
        double rp[3], rv[3], ra[3], prev[3];
        for (int j = 0; j < 3; j++) {
            rp[j] = pos[j] - obj_pos[3 * o + j];
            rv[j] = vel[j] - obj_vel[3 * o + j];
            ra[j] = a[j] + (coop[o] ? kappa * obj_vel[3 * o + j] : 0.0);
        }
        for (int i = 0; i < ns; i++) {
            const double *w = powers + 3 * i;
            double q[3];
            for (int j = 0; j < 3; j++) q[j] = w[0] * rp[j] + w[1] * rv[j] + w[2] * ra[j];
            if (i > 0) {  /* kinematics.segment_min_distance over the chord prev -> q */
                double seg[3] = {q[0] - prev[0], q[1] - prev[1], q[2] - prev[2]};
                double ww = dot(seg, seg), t = -dot(prev, seg) / (ww > 1e-300 ? ww : 1e-300);
                t = t < 0.0 ? 0.0 : (t > 1.0 ? 1.0 : t);
                double c[3] = {prev[0] + t * seg[0], prev[1] + t * seg[1], prev[2] + t * seg[2]};
                if (sqrt(dot(c, c)) <= d) return 0;
            }
            memcpy(prev, q, sizeof(prev));
        }
    }
    return 1;
}

/* ------------------------------------------------------------------ entry point */
static int get_buffer(PyObject *obj, Py_buffer *view, const char *format, Py_ssize_t itemsize, const char *name) {
    if (PyObject_GetBuffer(obj, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return -1;
    if (view->itemsize != itemsize || !view->format || strcmp(view->format, format) != 0) {
        PyErr_Format(PyExc_TypeError, "%s: expected a contiguous array of format '%s', got '%s'", name, format,
                     view->format ? view->format : "?");
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

static PyObject *fast_filter(PyObject *self, PyObject *args) {
    PyObject *cfg_o, *shapes_o, *pos_o, *vel_o, *anom_o, *op_o, *ov_o, *coop_o, *mob_o;
    int final_in;
    if (!PyArg_ParseTuple(args, "OO!pOOOOOOO", &cfg_o, &PyTuple_Type, &shapes_o, &final_in, &pos_o, &vel_o, &anom_o,
                          &op_o, &ov_o, &coop_o, &mob_o))
        return NULL;
    Py_buffer bufs[9 + MAX_SHAPES];
    int held = 0, n_sh = (int)PyTuple_GET_SIZE(shapes_o);
    PyObject *result = NULL;
    double *mem = NULL;
    Shape sh[MAX_SHAPES];
    if (n_sh < 1 || n_sh > MAX_SHAPES) { PyErr_SetString(PyExc_ValueError, "1 to 4 corridor shapes"); return NULL; }
    PyObject *doubles[] = {cfg_o, pos_o, vel_o, anom_o, op_o, ov_o};
    const char *names[] = {"config", "pos", "vel", "accel_nominal", "obj_pos", "obj_vel"};
    for (int i = 0; i < 6; i++, held++)
        if (get_buffer(doubles[i], &bufs[held], "d", 8, names[i]) < 0) goto done;
    if (get_buffer(coop_o, &bufs[held], "?", 1, "cooperative") < 0) goto done;
    held++;
    if (get_buffer(mob_o, &bufs[held], "?", 1, "mobile") < 0) goto done;
    held++;
    for (int k = 0; k < n_sh; k++, held++) {
        if (get_buffer(PyTuple_GET_ITEM(shapes_o, k), &bufs[held], "d", 8, "shape") < 0) goto done;
        if (parse_shape(bufs[held].buf, bufs[held].len / 8, &sh[k]) < 0) {
            held++;
            PyErr_SetString(PyExc_ValueError, "malformed packed corridor shape");
            goto done;
        }
    }
    const double *cfg = bufs[0].buf, *pos = bufs[1].buf, *vel = bufs[2].buf, *a_nom = bufs[3].buf;
    const double *obj_pos = bufs[4].buf, *obj_vel = bufs[5].buf;
    const char *coop = bufs[6].buf, *mobile = bufs[7].buf;
    int n_obj = (int)(bufs[6].len);
    if (bufs[1].len != 24 || bufs[2].len != 24 || bufs[3].len != 24 || bufs[4].len != 24 * n_obj ||
        bufs[5].len != 24 * n_obj || bufs[7].len != n_obj) {
        PyErr_SetString(PyExc_ValueError, "inconsistent array lengths");
        goto done;
    }
    /* The header, then the acceleration normals (3 each) and the in-step sample powers (3 each). */
    Py_ssize_t n_cfg = bufs[0].len / 8;
    if (n_cfg < C_HEADER || !(cfg[C_NACCEL] >= 0 && cfg[C_NACCEL] <= 1e4) ||
        !(cfg[C_NSAMPLES] >= 0 && cfg[C_NSAMPLES] <= 1e4) || n_cfg != C_HEADER + 3 * ((Py_ssize_t)cfg[C_NACCEL] + (Py_ssize_t)cfg[C_NSAMPLES])) {
        PyErr_SetString(PyExc_ValueError, "configuration vector of the wrong length (see compiled_config)");
        goto done;
    }
    int code = DEFER, n_rows = 0;
    double a[3] = {0.0, 0.0, 0.0}, sigma = 0.0, solve_us = 0.0;
    if (!inside_route(sh, n_sh, final_in, pos, cfg[C_GTOL])) goto answer;

    int cap = 2 * n_obj + 8 + n_sh;
    for (int k = 0; k < n_sh; k++) cap += 2 * (sh[k].n_wall + sh[k].n_cone + sh[k].n_straight);
    int n_accel = (int)cfg[C_NACCEL], full = cap + n_accel + 2;  /* + the speed row and the sigma row */
    mem = malloc(sizeof(double) * (4 * (size_t)cap + 14 * (size_t)full + MAX_POOL * (size_t)full) + 3 * (size_t)full);
    if (!mem) { PyErr_NoMemory(); goto done; }
    Rows raw = {mem, mem + 3 * cap, NULL, NULL, 0, cap};
    double *A = raw.h + cap, *W = A + 4 * full, *ex = W + 4 * full, *bnd = ex + full, *row_worst = bnd + full;
    double *cross = row_worst + full;
    int *order = (int *)(cross + MAX_POOL * full);
    raw.soft = (char *)(order + full);
    raw.object = raw.soft + cap;
    char *soft = raw.object + cap;
    if (corridor_rows(&raw, cfg, sh, n_sh, final_in, pos, vel) < 0) goto answer;
    if (n_obj) object_rows(&raw, cfg, pos, vel, obj_pos, obj_vel, coop, mobile, n_obj);

    /* CBFShield.build_problem: the acceleration polytope, the speed row, then the unit rows that some
       |a| <= a_max can violate; every bound tightened by twice the acceptance tolerance. */
    double dt = cfg[C_DT], a_max = cfg[C_AMAX], tight = 2.0 * cfg[C_ACCEPT];
    const double *normals = cfg + C_HEADER;
    int n = 0, any_soft = 0;
    for (int i = 0; i < n_accel; i++, n++) {
        memcpy(A + 4 * n, normals + 3 * i, 3 * sizeof(double));
        bnd[n] = cfg[C_AOFF] - tight; soft[n] = 0;
    }
    double speed = sqrt(dot(vel, vel));
    if (speed + a_max * dt > cfg[C_VCAP]) {
        double vcap = cfg[C_VCAP], bound = sqrt(vcap * vcap - a_max * a_max) - speed, floor = -0.5 * cfg[C_AOFF] * dt;
        bound = bound > floor ? bound : floor;
        for (int j = 0; j < 3; j++) A[4 * n + j] = vel[j] / speed * dt / dt;  /* as speed_row(), then / dt */
        bnd[n] = bound / dt - tight; soft[n] = 0; n++;
    }
    for (int i = 0; i < raw.n; i++) {
        const double *g = raw.g + 3 * i;
        double norm = sqrt(dot(g, g));
        if (!(norm * a_max > raw.h[i])) continue;
        double inv = 1.0 / norm;
        for (int j = 0; j < 3; j++) A[4 * n + j] = g[j] * inv;
        bnd[n] = raw.h[i] * inv - tight;
        soft[n] = raw.soft[i];
        any_soft |= soft[n];
        n++;
    }
    n_rows = n;
    int nominal = 1;
    for (int i = 0; i < n && nominal; i++) nominal = dot(A + 4 * i, a_nom) - bnd[i] <= 0.0;
    if (nominal) { code = NOMINAL; memcpy(a, a_nom, sizeof(a)); goto answer; }

    double w_sigma = any_soft ? 1.0 / cfg[C_WSLACK] : 0.0;
    for (int i = 0; i < n; i++) {
        A[4 * i + 3] = soft[i] ? -1.0 : 0.0;
        for (int j = 0; j < 3; j++) W[4 * i + j] = A[4 * i + j];
        W[4 * i + 3] = A[4 * i + 3] * w_sigma;
    }
    int rows_cf = n;
    if (any_soft) {  /* -sigma <= 0 */
        A[4 * n] = A[4 * n + 1] = A[4 * n + 2] = 0.0; A[4 * n + 3] = -1.0;
        W[4 * n] = W[4 * n + 1] = W[4 * n + 2] = 0.0; W[4 * n + 3] = -w_sigma;
        bnd[n] = 0.0; rows_cf++;
    }
    double x0[4] = {a_nom[0], a_nom[1], a_nom[2], 0.0}, x[4];
    for (int i = 0; i < rows_cf; i++) ex[i] = (A[4 * i] * x0[0] + A[4 * i + 1] * x0[1] + A[4 * i + 2] * x0[2] +
                                              A[4 * i + 3] * x0[3]) - bnd[i];
    CF cf = {rows_cf, A, W, ex, cross};
    struct timespec t0, t1;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    int solved = closed_form(&cf, cfg, x0, any_soft, n, x, row_worst, order);
    clock_gettime(CLOCK_MONOTONIC, &t1);
    solve_us = (t1.tv_sec - t0.tv_sec) * 1e6 + (t1.tv_nsec - t0.tv_nsec) * 1e-3;
    if (!solved) goto answer;
    memcpy(a, x, sizeof(a));
    sigma = any_soft && x[3] > 0.0 ? x[3] : 0.0;
    if (recheck(cfg, sh, n_sh, final_in, pos, vel, a, obj_pos, obj_vel, coop, n_obj)) code = CLOSED_FORM;

answer:
    result = Py_BuildValue("iddddid", code, a[0], a[1], a[2], sigma, n_rows, solve_us);
done:
    free(mem);
    for (int i = 0; i < held; i++) PyBuffer_Release(&bufs[i]);
    return result;
}

static PyMethodDef methods[] = {
    {"filter", fast_filter, METH_VARARGS,
     "filter(config, shapes, final_in, pos, vel, accel_nominal, obj_pos, obj_vel, cooperative, mobile) -> "
     "(code, ax, ay, az, sigma, rows, closed_form_us): code 0 nominal, 1 closed form (re-checked), 2 deferred to Python."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "_fast", "The shield's common path, compiled.", -1, methods};

PyMODINIT_FUNC PyInit__fast(void) { return PyModule_Create(&module); }
