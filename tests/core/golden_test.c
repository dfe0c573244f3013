/* golden_test: runs every case of a golden file (tests/core/golden_cases.txt, format in
   tests/core/make_golden.py) through the C shield core and compares it with the specification's answer.

   Build and run (C99, the standard library and libm only):
       cc -std=c99 -Wall -Wextra -Werror -pedantic -O2 -I shields/core \
          tests/core/golden_test.c shields/core/corridor_shield.c -lm -o golden_test
       ./golden_test tests/core/golden_cases.txt

   Checked per settings block: cs_shield_init accepts it and derives the same polytope and constants.
   Per route: cs_route_check accepts it.  Per case: cs_inside_route of the position, cs_state_safe, and
   cs_filter (closed form on): its outcome, its row count, every row (g, h, soft, is_object) and, for the
   nominal, closed-form and recovery outcomes, the command (accel, sigma).  Numbers agree when they differ
   by at most GOLDEN_TOL (absolute; m/s^2 for rows and commands, m/s and s for the derived constants).
   Prints one line per failure naming the case (and row), then "golden: N cases, F failures"; exits 0
   only when F is 0 (2 when the file cannot be read). */

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "corridor_shield.h"

#ifndef GOLDEN_TOL
#define GOLDEN_TOL 1e-9
#endif

#define NAME_CHARS 64
#define MAX_ROW_REPORTS 5 /* row failures printed per case; the rest are counted */

typedef struct {
    cs_shield shield;
    int n_accel;
    double derived[6]; /* accel_offset v_cap kappa t_stop row_distance tube_inner_radius */
    double *normals;   /* (n_accel, 3) */
} Block;

typedef struct {
    cs_corridor *corridors;
    cs_route route;
} Route;

static FILE *golden;
static const char *golden_path;

static void die(const char *what) {
    fprintf(stderr, "golden_test: %s: cannot read %s\n", golden_path, what);
    exit(2);
}

static double read_double(void) {
    double x;
    if (fscanf(golden, "%lf", &x) != 1) die("a number");
    return x;
}

static int read_int(void) {
    int x;
    if (fscanf(golden, "%d", &x) != 1) die("an integer");
    return x;
}

static void read_doubles(double *x, int n) {
    for (int i = 0; i < n; i++) x[i] = read_double();
}

/* Reads the next word and dies unless it is `word`. */
static void expect_word(const char *word) {
    char got[NAME_CHARS];
    if (fscanf(golden, "%63s", got) != 1 || strcmp(got, word) != 0) die(word);
}

static void read_word(char *out) {
    if (fscanf(golden, "%63s", out) != 1) die("a word");
}

static void *allocate(size_t bytes) {
    void *p = malloc(bytes ? bytes : 1);
    if (!p) {
        fprintf(stderr, "golden_test: out of memory\n");
        exit(2);
    }
    return p;
}

static void skip_comments(void) {
    int c;
    while ((c = getc(golden)) == '#')
        while ((c = getc(golden)) != '\n' && c != EOF) continue;
    if (c != EOF) ungetc(c, golden);
}

static int near(double got, double expected) { return fabs(got - expected) <= GOLDEN_TOL; }

static void read_block(Block *b, int index, int *failures) {
    cs_settings s;
    s.dt = read_double();
    s.a_max = read_double();
    s.v_max = read_double();
    s.collision_distance = read_double();
    s.sensing_radius = read_double();
    s.tube_radius = read_double();
    s.wall_margin = read_double();
    s.collision_margin = read_double();
    s.sensing_guarantee = read_int();
    s.sensing_margin = read_double();
    s.accel_faces = read_int();
    s.tube_facets = read_int();
    s.ring_facet_deg = read_double();
    s.slack_weight = read_double();
    s.accept_tol = read_double();
    s.geometry_tol = read_double();
    s.max_candidate_rows = read_int();
    s.initial_pool_rows = read_int();
    s.search_steps = read_int();
    s.closed_form_tol = read_double();
    s.in_step_samples = read_int();
    s.safe_set = read_int();
    s.body_radius = read_double();
    s.path_spacing = read_double();
    s.blend_steps = read_int();
    s.backup_turn_share = read_double();
    expect_word("derived");
    b->n_accel = read_int();
    if (b->n_accel < 0) die("the polytope's size");
    read_doubles(b->derived, 6);
    b->normals = allocate(sizeof(double) * 3 * (size_t)b->n_accel);
    read_doubles(b->normals, 3 * b->n_accel);
    const char *bad = NULL;
    if (cs_shield_init(&b->shield, &s, &bad) != CS_OK) {
        printf("FAIL settings %d: cs_shield_init refuses field %s\n", index, bad ? bad : "?");
        ++*failures;
        exit(1); /* nothing below can run without the shield */
    }
    const cs_shield *sh = &b->shield;
    const double got[6] = {sh->accel_offset, sh->v_cap,        sh->kappa,
                           sh->t_stop,       sh->row_distance, sh->tube_inner_radius};
    static const char *names[6] = {"accel_offset", "v_cap", "kappa", "t_stop", "row_distance",
                                   "tube_inner_radius"};
    int ok = sh->n_accel == b->n_accel;
    if (!ok) printf("FAIL settings %d: n_accel %d, expected %d\n", index, sh->n_accel, b->n_accel);
    for (int i = 0; i < 6; i++)
        if (!near(got[i], b->derived[i])) {
            printf("FAIL settings %d: %s %.17g, expected %.17g\n", index, names[i], got[i], b->derived[i]);
            ok = 0;
        }
    for (int i = 0; ok && i < b->n_accel; i++)
        for (int j = 0; j < 3; j++)
            if (!near(sh->accel_normals[i][j], b->normals[3 * i + j])) {
                printf("FAIL settings %d: accel normal %d[%d] %.17g, expected %.17g\n", index, i, j,
                       sh->accel_normals[i][j], b->normals[3 * i + j]);
                ok = 0;
            }
    *failures += !ok;
}

static void read_route(Route *r, int index, int *failures) {
    expect_word("route");
    int n = read_int();
    if (n < 1) die("a corridor count");
    r->corridors = allocate(sizeof(cs_corridor) * (size_t)n);
    for (int k = 0; k < n; k++) {
        cs_corridor *c = &r->corridors[k];
        c->kind = read_int();
        read_doubles(c->origin, 3);
        read_doubles(c->rotation, 9);
        c->length = read_double();
        c->major_radius = read_double();
        c->angle = read_double();
        c->tube_radius = read_double();
        read_doubles(c->end_center, 3);
    }
    r->route.corridors = r->corridors;
    r->route.n_corridors = n;
    if (cs_route_check(&r->route) != CS_OK) {
        printf("FAIL route %d: cs_route_check refuses it\n", index);
        ++*failures;
    }
}

static int outcome_code(const char *name) {
    static const char *names[] = {"nominal",  "closed_form", "recovery",       "needs_solver",
                                  "closed_form_rejected", "blended", "braking", "braking_unsafe",
                                  "recovering"};
    static const int codes[] = {CS_NOMINAL, CS_CLOSED_FORM, CS_RECOVERY,       CS_NEEDS_SOLVER,
                                CS_CLOSED_FORM_REJECTED, CS_BLENDED, CS_BRAKING, CS_BRAKING_UNSAFE,
                                CS_RECOVERING};
    for (int i = 0; i < 9; i++)
        if (strcmp(name, names[i]) == 0) return codes[i];
    die("an outcome name");
    return -1;
}

static const char *outcome_name(int code) {
    switch (code) {
    case CS_NOMINAL: return "nominal";
    case CS_CLOSED_FORM: return "closed_form";
    case CS_RECOVERY: return "recovery";
    case CS_NEEDS_SOLVER: return "needs_solver";
    case CS_CLOSED_FORM_REJECTED: return "closed_form_rejected";
    case CS_NOMINAL_NOT_FINITE: return "nominal_not_finite";
    case CS_BLENDED: return "blended";
    case CS_BRAKING: return "braking";
    case CS_BRAKING_UNSAFE: return "braking_unsafe";
    case CS_RECOVERING: return "recovering";
    default: return "unknown";
    }
}

/* Compares one row of the core's problem with the expected one; prints and returns 0 on a mismatch. */
static int check_row(const char *name, int i, const cs_problem *p, const double *g, double h, int soft,
                     int object, int *reported) {
    int ok = near(p->g[3 * i], g[0]) && near(p->g[3 * i + 1], g[1]) && near(p->g[3 * i + 2], g[2]) &&
             near(p->h[i], h) && (p->soft[i] != 0) == (soft != 0) && (p->is_object[i] != 0) == (object != 0);
    if (!ok && (*reported)++ < MAX_ROW_REPORTS)
        printf("FAIL case %s row %d: g (%.17g %.17g %.17g) h %.17g soft %d object %d, expected g "
               "(%.17g %.17g %.17g) h %.17g soft %d object %d\n",
               name, i, p->g[3 * i], p->g[3 * i + 1], p->g[3 * i + 2], p->h[i], p->soft[i], p->is_object[i],
               g[0], g[1], g[2], h, soft, object);
    return ok;
}

/* Three numbers against the expected ones; prints and returns 0 on a mismatch. */
static int check3(const char *name, const char *what, const double *got, const double *expected) {
    int ok = 1;
    for (int j = 0; j < 3; j++)
        if (!near(got[j], expected[j])) {
            printf("FAIL case %s: %s[%d] %.17g, expected %.17g\n", name, what, j, got[j], expected[j]);
            ok = 0;
        }
    return ok;
}

static int check_flag(const char *name, const char *what, int got, int expected) {
    if ((got != 0) == (expected != 0)) return 1;
    printf("FAIL case %s: %s %d, expected %d\n", name, what, got, expected);
    return 0;
}

/* The braking-path answers of one case (the "path" line): the flown step, the blend (NaN: none defined for
   the outcome), cs_path_safe of the nominal with and without moving objects and of the flown step without
   them, and cs_backup of the state. */
static int check_braking_path(const char *name, const cs_shield *shield, const cs_route *route, int corridor,
                              const double *pos, const double *vel, const double *a_nom,
                              const cs_objects *objects, const cs_result *result, int outcome_ok) {
    double flown[3], blend, backup[3], got_backup[3];
    expect_word("path");
    read_doubles(flown, 3);
    blend = read_double();
    int nominal_safe = read_int(), nominal_safe_static = read_int(), flown_safe = read_int();
    read_doubles(backup, 3);
    int ok = 1;
    if (outcome_ok) {
        ok &= check3(name, "flown", result->flown, flown);
        if (!isnan(blend) && !near(result->blend, blend)) {
            printf("FAIL case %s: blend %.17g, expected %.17g\n", name, result->blend, blend);
            ok = 0;
        }
    }
    ok &= check_flag(name, "cs_path_safe(nominal, with_mobile 1)",
                     cs_path_safe(shield, route, corridor, pos, vel, a_nom, objects, 1), nominal_safe);
    ok &= check_flag(name, "cs_path_safe(nominal, with_mobile 0)",
                     cs_path_safe(shield, route, corridor, pos, vel, a_nom, objects, 0), nominal_safe_static);
    ok &= check_flag(name, "cs_path_safe(expected flown, with_mobile 0)",
                     cs_path_safe(shield, route, corridor, pos, vel, flown, objects, 0), flown_safe);
    cs_backup(shield, route, pos, vel, got_backup);
    ok &= check3(name, "cs_backup", got_backup, backup);
    return ok;
}

/* Reads and runs one case; returns 1 when it passes. */
static int run_case(const Block *blocks, int n_blocks, const Route *routes, int n_routes) {
    char name[NAME_CHARS], status[NAME_CHARS], outcome[NAME_CHARS];
    expect_word("case");
    read_word(name);
    int b = read_int(), r = read_int(), corridor = read_int();
    if (b < 0 || b >= n_blocks || r < 0 || r >= n_routes) die("a case's settings and route indices");
    double pos[3], vel[3], a_nom[3];
    read_doubles(pos, 3);
    read_doubles(vel, 3);
    read_doubles(a_nom, 3);
    expect_word("objects");
    int k = read_int(), with_committed = read_int();
    if (k < 0) die("an object count");
    double *obj_pos = allocate(sizeof(double) * 3 * (size_t)k);
    double *obj_vel = allocate(sizeof(double) * 3 * (size_t)k);
    double *committed = allocate(sizeof(double) * 3 * (size_t)k);
    unsigned char *coop = allocate((size_t)k), *mobile = allocate((size_t)k);
    for (int i = 0; i < k; i++) {
        read_doubles(obj_pos + 3 * i, 3);
        read_doubles(obj_vel + 3 * i, 3);
        coop[i] = (unsigned char)read_int();
        mobile[i] = (unsigned char)read_int();
        if (with_committed) read_doubles(committed + 3 * i, 3);
    }
    expect_word("expect");
    read_word(outcome);
    read_word(status);
    int inside = read_int(), state_safe = read_int(), rows = read_int();
    double command[4];
    read_doubles(command, 4);
    int expected_outcome = outcome_code(outcome);
    const Block *block = &blocks[b];
    const cs_shield *shield = &block->shield;
    int braking_path = shield->settings.safe_set == CS_BRAKING_PATH;
    int listed = expected_outcome == CS_RECOVERY || braking_path ? 0 : rows - block->n_accel;
    if (listed < 0) die("a case's row count");
    double *row_g = allocate(sizeof(double) * 3 * (size_t)listed);
    double *row_h = allocate(sizeof(double) * (size_t)listed);
    int *row_flags = allocate(sizeof(int) * 2 * (size_t)listed);
    for (int i = 0; i < listed; i++) {
        read_doubles(row_g + 3 * i, 3);
        row_h[i] = read_double();
        row_flags[2 * i] = read_int();
        row_flags[2 * i + 1] = read_int();
    }

    const cs_route *route = &routes[r].route;
    cs_objects objects = {k, obj_pos, obj_vel, coop, mobile, with_committed ? committed : NULL};
    cs_workspace ws = {NULL, cs_workspace_bytes(shield, route, k), NULL, 0};
    ws.memory = allocate(ws.bytes);
    int ok = 1;
    int got_inside = cs_inside_route(shield, route, corridor, pos);
    if (got_inside != inside) {
        printf("FAIL case %s: cs_inside_route %d, expected %d\n", name, got_inside, inside);
        ok = 0;
    }
    int got_safe = cs_state_safe(shield, route, corridor, pos, vel, &objects);
    if (got_safe != state_safe) {
        printf("FAIL case %s: cs_state_safe %d, expected %d\n", name, got_safe, state_safe);
        ok = 0;
    }
    cs_result result;
    int code = cs_filter(shield, route, corridor, pos, vel, a_nom, &objects, 1, &ws, &result);
    int outcome_ok = code == CS_OK && result.outcome == expected_outcome;
    if (code != CS_OK) {
        printf("FAIL case %s: cs_filter returns error %d\n", name, code);
        ok = 0;
    } else {
        if (result.outcome != expected_outcome) {
            printf("FAIL case %s: outcome %s, expected %s (status %s)\n", name, outcome_name(result.outcome),
                   outcome, status);
            ok = 0;
        }
        if (result.rows != rows) {
            printf("FAIL case %s: %d rows, expected %d\n", name, result.rows, rows);
            ok = 0;
        }
        int with_command = braking_path || expected_outcome == CS_NOMINAL ||
                           expected_outcome == CS_CLOSED_FORM || expected_outcome == CS_RECOVERY;
        if (with_command && outcome_ok) {
            const double got[4] = {result.accel[0], result.accel[1], result.accel[2], result.sigma};
            for (int j = 0; j < 4; j++)
                if (!near(got[j], command[j])) {
                    printf("FAIL case %s: command[%d] %.17g, expected %.17g\n", name, j, got[j], command[j]);
                    ok = 0;
                }
        }
        const cs_problem *p = &result.problem;
        if (!braking_path && expected_outcome != CS_RECOVERY && result.outcome != CS_RECOVERY) {
            if (p->n_rows != rows) {
                printf("FAIL case %s: the problem holds %d rows, expected %d\n", name, p->n_rows, rows);
                ok = 0;
            } else {
                int reported = 0;
                double polytope_h = block->derived[0] - 2.0 * shield->settings.accept_tol;
                for (int i = 0; i < block->n_accel; i++)
                    ok &= check_row(name, i, p, block->normals + 3 * i, polytope_h, 0, 0, &reported);
                for (int i = 0; i < listed; i++)
                    ok &= check_row(name, block->n_accel + i, p, row_g + 3 * i, row_h[i], row_flags[2 * i],
                                    row_flags[2 * i + 1], &reported);
                if (reported > MAX_ROW_REPORTS)
                    printf("FAIL case %s: %d more rows differ\n", name, reported - MAX_ROW_REPORTS);
            }
        }
    }
    if (braking_path)
        ok &= check_braking_path(name, shield, route, corridor, pos, vel, a_nom, &objects, &result, outcome_ok);
    free(row_g);
    free(row_h);
    free(row_flags);
    free(ws.memory);
    free(obj_pos);
    free(obj_vel);
    free(committed);
    free(coop);
    free(mobile);
    return ok;
}

int main(int argc, char **argv) {
    if (argc != 2) {
        fprintf(stderr, "usage: %s GOLDEN_FILE\n", argv[0]);
        return 2;
    }
    golden_path = argv[1];
    golden = fopen(golden_path, "r");
    if (!golden) die("the file");
    skip_comments();
    expect_word("corridor_shield_golden");
    if (read_int() != 2) die("format version 2");
    int failures = 0;
    expect_word("settings");
    int n_blocks = read_int();
    if (n_blocks < 1) die("a settings count");
    Block *blocks = allocate(sizeof(Block) * (size_t)n_blocks);
    for (int i = 0; i < n_blocks; i++) read_block(&blocks[i], i, &failures);
    expect_word("routes");
    int n_routes = read_int();
    if (n_routes < 1) die("a route count");
    Route *routes = allocate(sizeof(Route) * (size_t)n_routes);
    for (int i = 0; i < n_routes; i++) read_route(&routes[i], i, &failures);
    expect_word("cases");
    int n_cases = read_int();
    if (n_cases < 0) die("a case count");
    for (int i = 0; i < n_cases; i++) failures += !run_case(blocks, n_blocks, routes, n_routes);
    fclose(golden);
    for (int i = 0; i < n_blocks; i++) free(blocks[i].normals);
    for (int i = 0; i < n_routes; i++) free(routes[i].corridors);
    free(blocks);
    free(routes);
    printf("golden: %d cases, %d failures\n", n_cases, failures);
    return failures ? 1 : 0;
}
