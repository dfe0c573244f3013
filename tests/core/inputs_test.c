/* inputs_test: the C shield core's public entry points on inputs outside their contract (settings out of
   range, NULL pointers, corridor indices out of range, NaN and infinity, sizes that overflow).

   Build and run (C99, the standard library and libm only):
       cc -std=c99 -Wall -Wextra -Werror -pedantic -O2 -I shields/core \
          tests/core/inputs_test.c shields/core/corridor_shield.c -lm -o inputs_test
       ./inputs_test

   Prints one line per failed check, then "inputs: N checks, F failures"; exits 0 only when F is 0. */

#include <limits.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "corridor_shield.h"

#define PI 3.14159265358979323846

static int checks, failures;

static void check(int ok, const char *what) {
    checks++;
    if (!ok) {
        failures++;
        printf("FAIL %s\n", what);
    }
}

/* corridor_safe's DEFAULT_SCENARIO and ShieldConfig() (the braking-path safe set). */
static cs_settings default_settings(void) {
    cs_settings s = {1.0, 0.3, 1.5, 0.4, 6.0, 2.0, 0.1, 0.05, 1, 0.1, 14, 16, 7.5, 100.0, 1e-6, 1e-9,
                     12, 6, 6, 1e-9, 9, CS_BRAKING_PATH, 0.2, 0.05, 6, 0.0};
    return s;
}

/* The same with the linear-braking safe set (the rows of cs_build_problem). */
static cs_settings linear_settings(void) {
    cs_settings s = default_settings();
    s.safe_set = CS_LINEAR_BRAKING;
    return s;
}

/* A straight corridor of 10 m along +z, centred at the origin. */
static cs_corridor cylinder(void) {
    cs_corridor c = {CS_CYLINDER, {0.0, 0.0, 0.0}, {1, 0, 0, 0, 1, 0, 0, 0, 1}, 10.0, 0.0, 0.0, 2.0,
                     {0.0, 0.0, 5.0}};
    return c;
}

/* A full ring of radius 6 m about +z. */
static cs_corridor ring(void) {
    cs_corridor c = {CS_TORUS, {0.0, 0.0, 0.0}, {1, 0, 0, 0, 1, 0, 0, 0, 1}, 0.0, 6.0, 2.0 * PI, 2.0,
                     {0.0, 6.0, 0.0}};
    return c;
}

static int refused_naming(cs_settings s, const char *field) {
    cs_shield shield;
    const char *bad = NULL;
    return cs_shield_init(&shield, &s, &bad) == CS_ERR_SETTINGS && bad && strcmp(bad, field) == 0;
}

static void settings_checks(void) {
    cs_settings s = default_settings();
    cs_shield shield;
    check(cs_shield_init(&shield, &s, NULL) == CS_OK, "defaults accepted");
    s.tube_facets = CS_MAX_TUBE_FACETS + 1;
    check(refused_naming(s, "tube_facets"), "tube_facets above CS_MAX_TUBE_FACETS refused");
    s.tube_facets = INT_MAX;
    check(refused_naming(s, "tube_facets"), "tube_facets INT_MAX refused");
    s = default_settings();
    s.ring_facet_deg = 0.99 * CS_MIN_RING_FACET_DEG;
    check(refused_naming(s, "ring_facet_deg"), "ring_facet_deg below CS_MIN_RING_FACET_DEG refused");
    s.ring_facet_deg = 1e-8;
    check(refused_naming(s, "ring_facet_deg"), "ring_facet_deg 1e-8 refused");
    s = default_settings();
    s.v_max = s.a_max * s.dt;
    check(refused_naming(s, "v_max"), "v_max = a_max dt refused naming v_max");
    s.sensing_guarantee = 0;
    check(refused_naming(s, "v_max"), "v_max = a_max dt refused without the sensing guarantee");
    s = default_settings();
    s.sensing_margin = 5.0; /* the guarantee leaves v_cap below a_max */
    check(refused_naming(s, "sensing_margin"), "a sensing-capped v_cap <= a_max dt refused naming it");

    /* The braking-path fields. */
    s = linear_settings();
    check(cs_shield_init(&shield, &s, NULL) == CS_OK, "linear braking accepted");
    s.safe_set = 2;
    check(refused_naming(s, "safe_set"), "safe_set 2 refused naming it");
    s.safe_set = -1;
    check(refused_naming(s, "safe_set"), "safe_set -1 refused naming it");
    s = default_settings();
    s.body_radius = -1e-9;
    check(refused_naming(s, "body_radius"), "body_radius < 0 refused naming it");
    s.body_radius = NAN;
    check(refused_naming(s, "body_radius"), "body_radius NaN refused naming it");
    s.body_radius = s.tube_radius - s.wall_margin; /* no room left for the body */
    check(refused_naming(s, "body_radius"), "body_radius + wall_margin = tube_radius refused naming it");
    s = default_settings();
    s.path_spacing = 0.0;
    check(refused_naming(s, "path_spacing"), "path_spacing 0 refused naming it");
    s.path_spacing = -0.05;
    check(refused_naming(s, "path_spacing"), "path_spacing < 0 refused naming it");
    s.path_spacing = s.tube_radius - s.wall_margin - s.body_radius;
    check(refused_naming(s, "path_spacing"), "path_spacing = tube_radius - wall_margin - body_radius refused");
    s.path_spacing = NAN;
    check(refused_naming(s, "path_spacing"), "path_spacing NaN refused naming it");
    s = default_settings();
    s.blend_steps = 61;
    check(refused_naming(s, "blend_steps"), "blend_steps 61 refused naming it");
    s.blend_steps = -1;
    check(refused_naming(s, "blend_steps"), "blend_steps -1 refused naming it");
    s.blend_steps = 60;
    check(cs_shield_init(&shield, &s, NULL) == CS_OK, "blend_steps 60 accepted");
    s.blend_steps = 0;
    check(cs_shield_init(&shield, &s, NULL) == CS_OK, "blend_steps 0 accepted");
    s = default_settings();
    s.backup_turn_share = 0.95;
    check(refused_naming(s, "backup_turn_share"), "backup_turn_share 0.95 refused naming it");
    s.backup_turn_share = -0.01;
    check(refused_naming(s, "backup_turn_share"), "backup_turn_share < 0 refused naming it");
    s.backup_turn_share = NAN;
    check(refused_naming(s, "backup_turn_share"), "backup_turn_share NaN refused naming it");
    s.backup_turn_share = 0.9;
    check(cs_shield_init(&shield, &s, NULL) == CS_OK, "backup_turn_share 0.9 accepted");
}

/* cs_path_safe fails closed (0) on bad arguments, as cs_recheck; cs_backup at rest gives 0 and keeps
   |accel| <= a_max.  (The header promises nothing of cs_backup on NULL pointers: not called so.) */
static void braking_path_checks(const cs_shield *shield) {
    cs_corridor c = cylinder(), broken = cylinder();
    broken.tube_radius = -1.0;
    cs_route route = {&c, 1}, malformed = {&broken, 1}, no_corridors = {NULL, 1};
    double obj_pos[3] = {1.0, 0.0, -3.0}, obj_vel[3] = {0.0, 0.0, 0.0}, committed[3] = {NAN, 0.0, 0.0};
    unsigned char coop[1] = {1}, mobile[1] = {0};
    cs_objects objects = {1, obj_pos, obj_vel, coop, mobile, committed};
    cs_objects null_pos = {1, NULL, obj_vel, coop, mobile, NULL}, negative = {-1, NULL, NULL, NULL, NULL, NULL};
    double pos[3] = {0.0, 0.0, 0.0}, vel[3] = {0.0, 0.0, 0.5}, a[3] = {0.0, 0.0, -0.1};
    double nan3[3] = {NAN, 0.0, 0.0}, inf3[3] = {0.0, INFINITY, 0.0}, big[3] = {0.0, 0.0, -0.31};

    check(cs_path_safe(shield, &route, 0, pos, vel, a, &objects, 1) == 1, "path_safe: valid call passes");
    check(cs_path_safe(shield, &route, 0, pos, vel, a, NULL, 1) == 1, "path_safe: no objects (NULL) passes");
    check(cs_path_safe(NULL, &route, 0, pos, vel, a, &objects, 1) == 0, "path_safe: NULL shield: 0");
    check(cs_path_safe(shield, NULL, 0, pos, vel, a, &objects, 1) == 0, "path_safe: NULL route: 0");
    check(cs_path_safe(shield, &no_corridors, 0, pos, vel, a, &objects, 1) == 0,
          "path_safe: NULL corridors: 0");
    check(cs_path_safe(shield, &route, 0, NULL, vel, a, &objects, 1) == 0, "path_safe: NULL position: 0");
    check(cs_path_safe(shield, &route, 0, pos, NULL, a, &objects, 1) == 0, "path_safe: NULL velocity: 0");
    check(cs_path_safe(shield, &route, 0, pos, vel, NULL, &objects, 1) == 0, "path_safe: NULL command: 0");
    check(cs_path_safe(shield, &route, 0, pos, vel, a, &null_pos, 1) == 0, "path_safe: NULL object pos: 0");
    check(cs_path_safe(shield, &route, 0, pos, vel, a, &negative, 1) == 0, "path_safe: negative count: 0");
    check(cs_path_safe(shield, &route, -1, pos, vel, a, &objects, 1) == 0, "path_safe: corridor -1: 0");
    check(cs_path_safe(shield, &route, 1, pos, vel, a, &objects, 1) == 0, "path_safe: corridor 1 of 1: 0");
    check(cs_path_safe(shield, &malformed, 0, pos, vel, a, &objects, 1) == 0, "path_safe: malformed route: 0");
    check(cs_path_safe(shield, &route, 0, nan3, vel, a, &objects, 1) == 0, "path_safe: NaN position: 0");
    check(cs_path_safe(shield, &route, 0, pos, inf3, a, &objects, 1) == 0, "path_safe: infinite velocity: 0");
    check(cs_path_safe(shield, &route, 0, pos, vel, nan3, &objects, 1) == 0, "path_safe: NaN command: 0");
    check(cs_path_safe(shield, &route, 0, pos, vel, inf3, &objects, 0) == 0, "path_safe: infinite command: 0");
    check(cs_path_safe(shield, &route, 0, pos, vel, big, &objects, 1) == 0, "path_safe: |a| > a_max: 0");
    obj_vel[0] = NAN;
    check(cs_path_safe(shield, &route, 0, pos, vel, a, &objects, 1) == 0, "path_safe: NaN object velocity: 0");
    obj_vel[0] = 0.0;
    obj_pos[2] = INFINITY;
    check(cs_path_safe(shield, &route, 0, pos, vel, a, &objects, 1) == 0, "path_safe: infinite object: 0");
    obj_pos[2] = -3.0;
    committed[0] = INFINITY; /* not a decided command: the UAV is taken to brake, as for NaN */
    check(cs_path_safe(shield, &route, 0, pos, vel, a, &objects, 1) == 1,
          "path_safe: an infinite committed command reads as not decided");

    /* A nominal with a NaN or infinity is never flown: the core brakes (cs_backup), inside the safe set
       CS_BRAKING, else CS_BRAKING_UNSAFE. */
    size_t need = cs_workspace_bytes(shield, &route, 1);
    void *memory = malloc(need);
    cs_workspace ws = {memory, need, NULL, 0};
    cs_result r;
    double brake[3];
    cs_backup(shield, &route, pos, vel, brake);
    check(cs_filter(shield, &route, 0, pos, vel, nan3, &objects, 1, &ws, &r) == CS_OK &&
              (r.outcome == CS_BRAKING || r.outcome == CS_BRAKING_UNSAFE) && r.accel[2] == brake[2] &&
              r.accel[0] == brake[0] && r.flown[2] == brake[2] && r.blend == 1.0,
          "filter (braking path): a NaN nominal brakes");
    check(cs_filter(shield, &route, 0, pos, vel, a, &null_pos, 1, &ws, &r) == CS_ERR_ARGUMENT,
          "filter (braking path): NULL object pos refused");
    free(memory);

    double accel[3] = {7.0, 7.0, 7.0}, rest[3] = {0.0, 0.0, 0.0}, fast[3] = {0.0, 1.5, 0.0};
    cs_backup(shield, &route, pos, rest, accel);
    check(accel[0] == 0.0 && accel[1] == 0.0 && accel[2] == 0.0, "backup: at rest gives 0");
    cs_backup(shield, &route, pos, fast, accel);
    check(fabs(sqrt(accel[0] * accel[0] + accel[1] * accel[1] + accel[2] * accel[2]) - 0.3) <= 1e-12 &&
              accel[1] < 0.0,
          "backup: at v_max brakes along -v at a_max");
    cs_backup(shield, &route, pos, vel, accel);
    check(accel[0] == 0.0 && accel[1] == 0.0 && fabs(accel[2] + 0.3) <= 1e-15, "backup: brakes at a_max");
    double slow[3] = {0.0, 0.0, 0.2};
    cs_backup(shield, &route, pos, slow, accel);
    check(accel[2] == -0.2 / shield->settings.dt, "backup: the last step stops exactly (-v / dt)");
}

static void workspace_checks(const cs_shield *shield) {
    /* (the linear-braking shield: cs_build_problem's rows) */
    cs_corridor c = cylinder(), r = ring();
    cs_route route = {&c, 1}, full_ring = {&r, 1};
    check(cs_workspace_bytes(NULL, &route, 0) == 0, "workspace: NULL shield gives 0");
    check(cs_workspace_bytes(shield, &route, -1) == 0, "workspace: negative max_objects gives 0");
    check(cs_workspace_bytes(shield, &route, INT_MAX) == 0, "workspace: rows beyond INT_MAX give 0");
    check(cs_workspace_bytes(shield, &route, 1000) > 0, "workspace: 1000 objects fit");
    cs_settings s = linear_settings();
    s.tube_facets = CS_MAX_TUBE_FACETS;
    s.ring_facet_deg = CS_MIN_RING_FACET_DEG;
    cs_shield finest;
    check(cs_shield_init(&finest, &s, NULL) == CS_OK, "the finest facets accepted");
    size_t need = cs_workspace_bytes(&finest, &full_ring, 0);
    check(need > 0, "workspace: a full ring at the finest facets is sized");
    void *memory = malloc(need);
    cs_workspace ws = {memory, need, NULL, 0};
    cs_problem problem;
    double pos[3] = {0.0, 6.0, 0.0}, vel[3] = {0.5, 0.0, 0.0}, zero[3] = {0.0, 0.0, 0.0};
    check(cs_build_problem(&finest, &full_ring, 0, pos, vel, zero, NULL, &ws, &problem) == CS_OK,
          "a full ring at the finest facets builds its rows");
    free(memory);
}

static void filter_checks(const cs_shield *shield) {
    cs_corridor c = cylinder(), broken = cylinder();
    broken.origin[1] = NAN;
    cs_route route = {&c, 1}, malformed = {&broken, 1};
    double obj_pos[3] = {1.0, 0.0, 1.0}, obj_vel[3] = {0.0, 0.0, 0.0};
    unsigned char coop[1] = {0}, mobile[1] = {0};
    cs_objects objects = {1, obj_pos, obj_vel, coop, mobile, NULL};
    size_t need = cs_workspace_bytes(shield, &route, 1);
    void *memory = malloc(need);
    cs_workspace ws = {memory, need, NULL, 0};
    cs_result r;
    double pos[3] = {0.0, 0.0, 0.0}, vel[3] = {0.0, 0.0, 0.5}, a[3] = {0.0, 0.0, 0.1};
    double nan_a[3] = {NAN, 0.0, 0.0}, inf_a[3] = {0.0, INFINITY, 0.0}, outside[3] = {5.0, 0.0, 0.0};

    check(cs_filter(shield, &route, 0, pos, vel, a, &objects, 1, &ws, &r) == CS_OK, "filter: valid call");
    check(cs_filter(shield, &route, 0, pos, nan_a, a, &objects, 1, &ws, &r) == CS_ERR_ARGUMENT,
          "filter: NaN velocity refused");
    check(cs_filter(shield, &route, 0, inf_a, vel, a, &objects, 1, &ws, &r) == CS_ERR_ARGUMENT,
          "filter: infinite position refused");
    obj_vel[2] = NAN;
    check(cs_filter(shield, &route, 0, pos, vel, a, &objects, 1, &ws, &r) == CS_ERR_ARGUMENT,
          "filter: NaN object velocity refused");
    obj_vel[2] = 0.0;
    obj_pos[0] = -INFINITY;
    check(cs_filter(shield, &route, 0, pos, vel, a, &objects, 1, &ws, &r) == CS_ERR_ARGUMENT,
          "filter: infinite object position refused");
    obj_pos[0] = 1.0;
    check(cs_filter(shield, &route, 0, pos, vel, nan_a, &objects, 1, &ws, &r) == CS_OK &&
              r.outcome == CS_NOMINAL_NOT_FINITE && r.rows == 0,
          "filter: NaN nominal is CS_NOMINAL_NOT_FINITE");
    check(cs_filter(shield, &route, 0, pos, vel, inf_a, &objects, 0, &ws, &r) == CS_OK &&
              r.outcome == CS_NOMINAL_NOT_FINITE,
          "filter: infinite nominal is CS_NOMINAL_NOT_FINITE without the closed form too");
    check(cs_filter(shield, &route, 0, outside, vel, nan_a, &objects, 1, &ws, &r) == CS_OK &&
              r.outcome == CS_RECOVERY,
          "filter: NaN nominal outside the route recovers");
    check(cs_filter(shield, &route, -1, pos, vel, a, &objects, 1, &ws, &r) == CS_ERR_ROUTE,
          "filter: corridor -1 refused");
    check(cs_filter(shield, &route, 1, pos, vel, a, &objects, 1, &ws, &r) == CS_ERR_ROUTE,
          "filter: corridor n_corridors refused");
    check(cs_filter(shield, &malformed, 0, pos, vel, a, NULL, 1, &ws, &r) == CS_ERR_ROUTE,
          "filter: a route with a NaN refused");
    double huge[3] = {1e308, 1e308, 0.0};
    check(cs_filter(shield, &route, 0, pos, huge, a, NULL, 1, &ws, &r) == CS_ERR_ARGUMENT,
          "filter: a velocity whose rows overflow refused");

    cs_problem problem;
    check(cs_build_problem(shield, &route, 0, pos, vel, nan_a, &objects, &ws, &problem) == CS_ERR_ARGUMENT,
          "build_problem: NaN nominal refused");
    check(cs_build_problem(shield, &route, 0, pos, huge, a, NULL, &ws, &problem) == CS_OK,
          "build_problem: overflowing rows are built");
    int kept_nan = 0;
    for (int i = 0; i < problem.n_rows; i++) kept_nan |= isnan(problem.h[i]);
    check(kept_nan, "build_problem: a row whose bound is NaN is kept");
    check(isnan(cs_violation(&problem, a, 0.0)), "violation: NaN with a NaN row");

    check(cs_build_problem(shield, &route, 0, pos, vel, a, &objects, &ws, &problem) == CS_OK,
          "build_problem: valid call");
    double worst = cs_violation(&problem, a, 0.0);
    check(isfinite(worst), "violation: finite rows give a finite violation");
    double saved = problem.h[problem.n_rows - 1];
    problem.h[problem.n_rows - 1] = NAN; /* after rows that hold and rows that do not */
    check(isnan(cs_violation(&problem, a, 0.0)), "violation: a NaN last row propagates");
    problem.h[problem.n_rows - 1] = saved;
    problem.h[0] = NAN;
    check(isnan(cs_violation(&problem, a, 0.0)), "violation: a NaN first row propagates");
    check(isnan(cs_violation(&problem, nan_a, 0.0)), "violation: a NaN command propagates");
    check(isnan(cs_violation(NULL, a, 0.0)) && isnan(cs_violation(&problem, NULL, 0.0)),
          "violation: NULL arguments give NaN");

    double accel[3], sigma;
    cs_workspace rest = {memory, need, NULL, 0};
    check(cs_closed_form(shield, &problem, &rest, accel, &sigma) == CS_ERR_ARGUMENT,
          "closed form: a NaN row refused");
    problem.h[0] = saved;
    problem.a_nominal[1] = INFINITY;
    check(cs_closed_form(shield, &problem, &rest, accel, &sigma) == CS_ERR_ARGUMENT,
          "closed form: an infinite nominal refused");
    problem.a_nominal[1] = 0.0;
    problem.slack_weight = 0.0;
    check(cs_closed_form(shield, &problem, &rest, accel, &sigma) == CS_ERR_ARGUMENT,
          "closed form: slack_weight 0 refused");
    cs_problem empty_arrays = {2, NULL, NULL, NULL, NULL, {0.0, 0.0, 0.0}, 100.0};
    check(cs_closed_form(shield, &empty_arrays, &rest, accel, &sigma) == CS_ERR_ARGUMENT,
          "closed form: NULL rows with n_rows > 0 refused");
    check(isnan(cs_violation(&empty_arrays, a, 0.0)), "violation: NULL rows with n_rows > 0 give NaN");

    check(cs_recheck(shield, &route, 0, pos, vel, a, &objects) == 1, "recheck: valid call passes");
    check(cs_recheck(shield, &route, 0, pos, vel, nan_a, &objects) == 0, "recheck: NaN command fails closed");
    check(cs_recheck(shield, &route, 0, NULL, vel, a, &objects) == 0, "recheck: NULL position fails closed");
    check(cs_recheck(shield, &route, 0, pos, vel, NULL, &objects) == 0, "recheck: NULL command fails closed");
    check(cs_recheck(shield, &route, 2, pos, vel, a, &objects) == 0, "recheck: corridor 2 of 1 fails closed");
    check(cs_recheck(shield, &route, 0, pos, nan_a, a, NULL) == 0, "recheck: NaN velocity fails closed");
    check(cs_state_safe(shield, &route, 0, pos, vel, &objects) == 1, "state_safe: valid call passes");
    check(cs_state_safe(shield, &route, 0, pos, nan_a, &objects) == 0, "state_safe: NaN velocity: 0");
    check(cs_state_safe(shield, &route, 0, pos, NULL, &objects) == 0, "state_safe: NULL velocity: 0");
    check(cs_state_safe(shield, &route, -1, pos, vel, &objects) == 0, "state_safe: corridor -1 fails closed");
    obj_pos[1] = NAN;
    check(cs_state_safe(shield, &route, 0, pos, vel, &objects) == 0, "state_safe: NaN object fails closed");
    check(cs_recheck(shield, &route, 0, pos, vel, a, &objects) == 0, "recheck: NaN object fails closed");
    free(memory);
}

static void geometry_checks(const cs_shield *shield) {
    cs_corridor c = cylinder();
    cs_route route = {&c, 1};
    double centre[3] = {0.0, 0.0, 0.0}, nan_point[3] = {0.0, NAN, 0.0};
    check(cs_inside_route(shield, &route, 0, centre) == 1, "inside_route: the centre is inside");
    check(cs_inside_route(shield, &route, -1, centre) == 0, "inside_route: corridor -1 gives 0");
    check(cs_inside_route(shield, &route, 1, centre) == 0, "inside_route: corridor n_corridors gives 0");
    check(cs_inside_route(NULL, &route, 0, centre) == 0 && cs_inside_route(shield, NULL, 0, centre) == 0 &&
              cs_inside_route(shield, &route, 0, NULL) == 0,
          "inside_route: NULL arguments give 0");
    check(cs_inside_route(shield, &route, 0, nan_point) == 0, "inside_route: a NaN point gives 0");

    double progress = -1.0, span = -1.0, wall = -1.0;
    check(cs_span_and_wall(&c, centre, &progress, &span, &wall) == CS_OK && wall == 2.0 && span == 10.0,
          "span_and_wall: valid call");
    check(cs_span_and_wall(NULL, centre, &progress, &span, &wall) == CS_ERR_ARGUMENT &&
              cs_span_and_wall(&c, centre, NULL, &span, &wall) == CS_ERR_ARGUMENT,
          "span_and_wall: NULL arguments refused");

    double vel[3] = {0.0, 0.0, 0.0}, accel[3] = {7.0, 7.0, 7.0};
    check(cs_recovery(shield, &route, 3, centre, vel, accel) == CS_ERR_ROUTE && accel[0] == 7.0,
          "recovery: corridor out of range refused, accel untouched");
    check(cs_recovery(shield, &route, 0, nan_point, vel, accel) == CS_ERR_ARGUMENT && accel[0] == 7.0,
          "recovery: NaN position refused, accel untouched");
    check(cs_recovery(shield, &route, 0, centre, vel, NULL) == CS_ERR_ARGUMENT, "recovery: NULL accel");
    check(cs_recovery(shield, &route, 0, centre, vel, accel) == CS_OK && accel[0] == 0.0,
          "recovery: valid call at rest on the centre line gives 0");
}

int main(void) {
    cs_settings s = linear_settings(), b = default_settings();
    cs_shield shield, braking;
    if (cs_shield_init(&shield, &s, NULL) != CS_OK || cs_shield_init(&braking, &b, NULL) != CS_OK) {
        printf("FAIL default settings refused\n");
        return 1;
    }
    settings_checks();
    workspace_checks(&shield);
    filter_checks(&shield);
    geometry_checks(&shield);
    braking_path_checks(&braking);
    printf("inputs: %d checks, %d failures\n", checks, failures);
    return failures == 0 ? 0 : 1;
}
