/* corridor_shield: the CBF-QP safety shield of corridor_safe for one UAV, in plain C99 + libm.

   No Python, no global state, no allocation: every function reads its inputs, writes its outputs and,
   where it needs scratch memory, uses a caller-provided workspace whose size cs_workspace_bytes() gives.
   There is no fixed cap on facets, cones, corridors or objects.

   Frames and units.  Everything is in the global frame, SI units: positions m, velocities m/s,
   accelerations m/s^2, times s, angles rad (ring_facet_deg: degrees).  A corridor's rotation holds its
   standard local frame's axes as the COLUMNS of a row-major 3x3 matrix (local -> global: p = R x + origin):
   a cylinder's axis is local +z, its centre at the origin, spanning z in [-length/2, length/2]; a torus's
   ring axis is local +z, the ring centre at the origin, the arc spanning polar angle [pi/2 - angle, pi/2],
   flown counter-clockwise, its end-plane centre on local +y.

   The shield (see corridor_safe/shields/cbf.py for the orchestration in Python):
   1. a UAV outside its route (cs_inside_route) gets cs_recovery's acceleration (status "recovery");
   2. rows g . a <= h keep the next position and next stop point of the linear-braking backup
      B(v) = -kappa v inside a convex subset of the route and away from sensed objects (cs_build_problem);
   3. the nominal command is flown when it satisfies every row ("nominal"); a nominal command with a NaN
      or infinity satisfies none: steps 6-7 without a QP (CS_NOMINAL_NOT_FINITE);
   4. else the closed-form optimum with at most three binding rows (cs_closed_form), re-checked on the true
      next state (cs_recheck) ("solved_closed_form");
   5. else (CS_NEEDS_SOLVER) a QP solver of the caller's choosing on the same rows, its answer accepted
      only when every row holds to accept_tol and cs_recheck passes;
   6. else, when cs_state_safe: linear braking a = -kappa v ("backup_braking");
   7. else the rows again with every object row soft (cs_closed_form, then the solver), re-checked without
      objects ("relaxed"); else the bounded brake -v/|v| min(accel_offset, |v|/dt) ("backup_emergency").
   cs_filter runs steps 1-4 in one call.  Steps 5-7 need a QP solver and are the caller's (the Python
   package uses OSQP and corridor_safe.core.kinematics for the two brakes).  Those are the steps of the
   linear-braking safe set (safe_set CS_LINEAR_BRAKING).

   The braking-path safe set (safe_set CS_BRAKING_PATH, corridor_safe's default) decides every UAV in
   cs_filter, without a QP: the safe set is the states whose backup path (cs_backup flown to rest) passes
   cs_path_safe, checked on the true geometry; a command is flown only when its path - the step at it,
   then the backup to rest - passes.  Flying the backup keeps a state in the set (its next backup path
   is the tail of this one), so the backup is always available where the set was entered.
   1. outside the route: of cs_recovery's command, the nominal, the backup and the a_max polytope's
      directions, the one whose path keeps sensed objects clearest, then nears the wall least
      (CS_RECOVERY);
   2. the nominal's flown step (clipped onto the a_max ball and to v_max as the dynamics clip it) passes:
      the nominal (CS_NOMINAL; beyond the a_max ball its projection onto it, CS_BLENDED with blend 0); a
      NaN or infinity in the nominal is no command: steps 4-6;
   3. else the smallest blend found (bisection) of that step toward the backup, then toward cs_recovery's
      command, then toward the a_max polytope's directions (the one nearest the nominal), whose path passes
      (CS_BLENDED; moving non-cooperative objects kept clear until rest, then over two steps, one, then the
      evasion farthest from them; a nearly stopped UAV that would mostly brake also tries the directions);
   4. else the backup when its own path passes (CS_BRAKING: the state is in the safe set);
   5. else, nearer the wall than the rule keeps: the same searches with the wall kept no nearer than now
      (CS_RECOVERING);
   6. else the least harmful of the candidates of step 1 (CS_RECOVERING, or CS_BRAKING_UNSAFE when it is
      the backup).
   Every UAV commits to result.flown; cooperative UAVs decide in a fixed order, each passing the steps
   committed before it (cs_objects.committed), the later ones assumed to fly their backup.  A NaN or infinity in the
   state (position, velocity, sensed objects) is the caller's error, never a command: CS_ERR_ARGUMENT. */

#ifndef CORRIDOR_SHIELD_H
#define CORRIDOR_SHIELD_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {
#endif

/* ------------------------------------------------------------------ codes */
enum cs_error {
    CS_OK = 0,
    CS_ERR_SETTINGS = -1,  /* a settings field is out of range (cs_shield_init names it) */
    CS_ERR_ROUTE = -2,     /* a corridor of the route is malformed, or the corridor index is out of range */
    CS_ERR_WORKSPACE = -3, /* the workspace is smaller than cs_workspace_bytes() asks for */
    CS_ERR_ARGUMENT = -4   /* a NULL pointer, a negative count, a NaN or infinity among the inputs, or
                              inputs so large that a row overflows to NaN or infinity */
};

/* Bounds of the facet settings: they keep every facet count, row count and workspace size far inside
   int and size_t (a torus of 2 pi has at most 1801 angular facets of 512 outer tube facets). */
#define CS_MAX_TUBE_FACETS 1024
#define CS_MIN_RING_FACET_DEG 0.1

/* Outcomes of cs_filter (steps 1-4 above). */
enum cs_outcome {
    CS_NOMINAL = 0,              /* accel = the nominal command (braking path: its flown step passed) */
    CS_CLOSED_FORM = 1,          /* accel (and sigma) = the closed-form optimum, re-checked */
    CS_RECOVERY = 2,             /* outside the route: accel = cs_recovery's command (braking path: step 1) */
    CS_NEEDS_SOLVER = 3,         /* the closed form declined: result.problem holds the rows for a solver */
    CS_CLOSED_FORM_REJECTED = 4, /* the closed-form optimum failed cs_recheck: go to step 6 (no solver) */
    CS_NOMINAL_NOT_FINITE = 5,   /* inside the route, but the nominal command holds a NaN or infinity:
                                    nothing to filter, no rows built; go to step 6, and outside the safe
                                    set to the bounded brake of step 7 (there is no command to relax) */
    /* The braking-path safe set (safe_set CS_BRAKING_PATH) decides every UAV in cs_filter: */
    CS_BLENDED = 6,              /* accel = f + blend (b - f), f the nominal's flown step, b cs_backup or
                                    cs_recovery's command: the first blend found whose path passes */
    CS_BRAKING = 7,              /* accel = cs_backup; the backup path of the current state passes
                                    cs_path_safe (the state is in the safe set) */
    CS_BRAKING_UNSAFE = 8,       /* accel = cs_backup; the current state is outside the safe set */
    CS_RECOVERING = 9            /* outside the safe set: accel = the nominal or its blend toward
                                    cs_recovery, whose path keeps the wall no nearer than now and every
                                    sensed object clear, else the least harmful candidate (step 6) */
};

/* The safe sets (cs_settings.safe_set). */
enum cs_safe_set {
    CS_LINEAR_BRAKING = 0, /* rows keeping the linear-braking stop point inside the route (steps 2-7) */
    CS_BRAKING_PATH = 1    /* the path of one step at a then cs_backup to rest, checked (cs_path_safe) */
};

enum cs_corridor_kind { CS_CYLINDER = 0, CS_TORUS = 1 };

/* ------------------------------------------------------------------ inputs */

/* Settings, all named (defaults are corridor_safe's DEFAULT_SCENARIO and ShieldConfig()). */
typedef struct cs_settings {
    /* The scenario. */
    double dt;                 /* s, control period (> 0) */
    double a_max;              /* m/s^2, acceleration ball radius (> 0) */
    double v_max;              /* m/s, speed bound (> 0) */
    double collision_distance; /* m, centre distance at which two bodies collide (> 0; re-check) */
    double sensing_radius;     /* m (> 0) */
    double tube_radius;        /* m, nominal tube radius of the corridors (the rows' walls) */
    /* The shield (ShieldConfig). */
    double wall_margin;        /* m kept from the tube wall (>= 0, < tube_radius) */
    double collision_margin;   /* m added to collision_distance for the rows and the safe set (>= 0) */
    int sensing_guarantee;     /* 1: cap the speed so that the next stop segment + D fits the sensing
                                  radius */
    double sensing_margin;     /* m of the sensing radius not relied upon (>= 0) */
    int accel_faces;           /* faces of the polytope inside the |a| <= a_max ball: 14 or 26 */
    int tube_facets;           /* facets of the polygon inscribed in the tube cross-section, in
                                  [3, CS_MAX_TUBE_FACETS] */
    double ring_facet_deg;     /* deg, half-spacing of the angular facets bounding a torus ring, in
                                  [CS_MIN_RING_FACET_DEG, 90) */
    double slack_weight;       /* cost of the slack of the soft rows (> 0) */
    double accept_tol;         /* m/s^2: rows must hold to this after a solve; rows tightened by 2x (>= 0) */
    /* Numerics of the route test and the closed form. */
    double geometry_tol;       /* m, tolerance of the inside-route test (>= 0; corridor_safe: 1e-9) */
    int max_candidate_rows;    /* rows the closed form combines into active sets (>= 1; 12) */
    int initial_pool_rows;     /* of them, rows the nominal violates most (>= 1; 6) */
    int search_steps;          /* local-search steps of the closed form (>= 0; 6) */
    double closed_form_tol;    /* m/s^2, largest row residual the closed form accepts (>= 0; 1e-9) */
    int in_step_samples;       /* positions per step the re-check tests, both ends included (>= 2; 9) */
    /* The braking-path safe set. */
    int safe_set;              /* enum cs_safe_set */
    double body_radius;        /* m, the UAV's body radius: the braking path keeps body_radius +
                                  wall_margin from the tube wall (>= 0; with wall_margin < tube_radius) */
    double path_spacing;       /* m, the certified spacing of the route test along a path (> 0, below
                                  tube_radius - body_radius - wall_margin; corridor_safe: 0.05) */
    int blend_steps;           /* bisection steps of the blend toward braking (>= 0, <= 60; 6) */
    double backup_turn_share;  /* of a_max, the most cs_backup spends turning along a torus (in [0, 0.9];
                                  0: straight braking; corridor_safe: 0) */
} cs_settings;

/* One corridor of a route (global frame). */
typedef struct cs_corridor {
    int kind;              /* CS_CYLINDER or CS_TORUS */
    double origin[3];      /* m: a cylinder's centre, a torus's ring centre */
    double rotation[9];    /* row-major 3x3, columns = the local frame's axes (orthonormal) */
    double length;         /* m, a cylinder's full length (unused for a torus) */
    double major_radius;   /* m, a torus's ring radius (unused for a cylinder) */
    double angle;          /* rad, a torus's arc angle in (0, 2 pi] (unused for a cylinder) */
    double tube_radius;    /* m, this corridor's tube radius (membership tests) */
    double end_center[3];  /* m, centre of the end plane */
} cs_corridor;

typedef struct cs_route {
    const cs_corridor *corridors; /* in flight order */
    int n_corridors;              /* >= 1 */
} cs_route;

/* Sensed objects (K may be 0, then the pointers may be NULL). */
typedef struct cs_objects {
    int count;                        /* K */
    const double *pos;                /* (K, 3) m */
    const double *vel;                /* (K, 3) m/s */
    const unsigned char *cooperative; /* (K,) 1: a UAV running this shield */
    const unsigned char *mobile;      /* (K,) 1: a moving non-cooperative object (soft rows) */
    const double *committed;          /* (K, 3) m/s^2 or NULL: the command a cooperative UAV has committed
                                         to for this step (braking path; a row with a NaN: not yet decided,
                                         it brakes along its braking path or commits after this one) */
} cs_objects;

/* ------------------------------------------------------------------ derived state */

/* Settings plus what init derives from them once.  Read-only after cs_shield_init. */
typedef struct cs_shield {
    cs_settings settings;
    double accel_normals[26][3]; /* unit normals of the acceleration polytope N a <= accel_offset */
    int n_accel;                 /* accel_faces */
    double accel_offset;         /* m/s^2, h_a: the polytope's inradius (every |a| <= h_a is admissible) */
    double v_cap;                /* m/s, speed of the safe set */
    double kappa;                /* 1/s, braking gain of the backup B(v) = -kappa v */
    double t_stop;               /* s, T_b: the stop point is p + T_b v */
    double row_distance;         /* m, D = collision_distance + collision_margin */
    double tube_inner_radius;    /* m, tube_radius - wall_margin */
    int n_outer_facets;          /* tube facets whose normal points away from a torus's ring axis */
    int n_inner_facets;          /* tube facets whose normal points toward it (the inner cones) */
} cs_shield;

/* Validate the settings and derive the rest.  Returns CS_OK, or CS_ERR_SETTINGS with *bad_field (when
   bad_field is not NULL) set to the name of the first field out of range (a static string).  Besides each
   field's range, the speed of the safe set must exceed a_max dt and reach a_max (the speed row's bound is
   sqrt(v_cap^2 - a_max^2), and at rest the row must be absent): else the field named is "v_max" when v_cap
   is v_max, "sensing_margin" when the sensing guarantee capped it. */
int cs_shield_init(cs_shield *shield, const cs_settings *settings, const char **bad_field);

/* Check a route: kinds, finite numbers, positive radii and lengths, torus angle in (0, 2 pi], torus
   major radius above its tube radius.  CS_OK or CS_ERR_ROUTE. */
int cs_route_check(const cs_route *route);

/* ------------------------------------------------------------------ workspace */
typedef struct cs_workspace {
    void *memory;  /* at least cs_workspace_bytes() bytes, aligned for double (malloc's alignment) */
    size_t bytes;
    /* Optional clock, microseconds, any origin: when set, cs_filter reports the closed form's time. */
    double (*clock_us)(void);
    /* 1: the braking-path checks visit every sensed object in the order given, without the index by
       distance that lets them skip objects which cannot change the answer (the same command, slower: for
       the tests that prove it).  0 (a zeroed or three-field initializer): the index. */
    int exhaustive;
} cs_workspace;

/* Bytes of workspace any call with this shield, a route of this route's corridors (or any of them) and at
   most max_objects objects needs.  0 for a NULL argument, a malformed route, a negative max_objects, or
   a route and object count whose rows exceed INT_MAX or whose size overflows size_t. */
size_t cs_workspace_bytes(const cs_shield *shield, const cs_route *route, int max_objects);

/* ------------------------------------------------------------------ the QP */

/* The pruned, unit-normalised, tightened rows of one UAV: g a - soft sigma <= h (sigma >= 0 the slack,
   minimise |a - a_nominal|^2 + slack_weight sigma^2).  Order: the acceleration polytope, the speed row
   (when present), then the corridor and object rows that some |a| <= a_max can violate.  The arrays
   point into the workspace (valid until its next use). */
typedef struct cs_problem {
    int n_rows;
    double *g;                /* (n_rows, 3), unit rows */
    double *h;                /* (n_rows,) m/s^2 */
    unsigned char *soft;      /* (n_rows,) 1: the row carries the slack (mobile objects) */
    unsigned char *is_object; /* (n_rows,) 1: an object row (made soft when relaxing) */
    double a_nominal[3];      /* m/s^2 */
    double slack_weight;
} cs_problem;

/* Rows of a UAV at pos (m), vel (m/s) in corridor `corridor` (0-based) of `route`, sensed `objects`,
   nominal command accel_nominal (m/s^2).  Returns CS_OK or an error (CS_ERR_ARGUMENT for a NaN or infinity
   in pos, vel, accel_nominal or the objects' pos and vel, CS_ERR_ROUTE for a malformed route).  A row whose
   bound overflows (absurdly large finite inputs) is kept, never pruned: cs_violation is then NaN. */
int cs_build_problem(const cs_shield *shield, const cs_route *route, int corridor, const double pos[3],
                     const double vel[3], const double accel_nominal[3], const cs_objects *objects,
                     cs_workspace *ws, cs_problem *problem);

/* Largest row violation max_i (g_i a - soft_i sigma - h_i) (-INFINITY without rows; <= 0: all hold).  NaN
   when a row, a or sigma holds a NaN (NaN propagates: it never reads as "holds"), and for a NULL problem or
   a, a negative n_rows, or NULL row arrays with n_rows > 0. */
double cs_violation(const cs_problem *problem, const double a[3], double sigma);

/* The exact optimum when at most three rows bind at it (proved by the KKT conditions), else declined.
   Returns 1 with accel (m/s^2) and *sigma set, 0 when declined, or an error code (< 0: CS_ERR_ARGUMENT for
   NULL pointers, a negative n_rows, NULL g, h or soft with n_rows > 0, a NaN or infinity in g, h or
   a_nominal, or a slack_weight not finite and > 0; CS_ERR_WORKSPACE).  Its workspace
   needs cs_closed_form_bytes(shield, problem->n_rows) bytes (cs_filter passes it what remains of its own).
   A problem with more than 48 object rows (is_object set) is taken on a working set: every other row and
   the object rows the nominal violates most, then in at most 8 rounds the object rows (up to 48 a round)
   each answer violates; an answer on the working set that holds every row (to closed_form_tol) is the
   whole problem's optimum, since the working set's problem is a relaxation of it.  A decline on the
   working set tries every row of a problem of at most 512 rows and declines a larger one (bounded cost:
   at most 384 object rows in the closed form, and one pass over every row a round). */
size_t cs_closed_form_bytes(const cs_shield *shield, int n_rows);

int cs_closed_form(const cs_shield *shield, const cs_problem *problem, cs_workspace *ws, double accel[3],
                   double *sigma);

/* ------------------------------------------------------------------ route and safety checks */

/* The simulator's membership formulas for one global point in one corridor: progress along the centre
   line from the start plane (m; a torus's wrapped around the arc), the span length (m), and the distance
   inside the tube wall (m, > 0 inside).  Returns CS_OK, or CS_ERR_ARGUMENT (outputs untouched) for a NULL
   pointer.  Precondition (not checked): the corridor passes cs_route_check. */
int cs_span_and_wall(const cs_corridor *corridor, const double point[3], double *progress, double *span,
                     double *wall);

/* 1 when the global point lies in corridor `corridor` or one of the three after it (within geometry_tol),
   or past the route's final end plane inside the straight extension of the last tube; else 0, also for a
   NULL pointer, a corridor index outside [0, n_corridors) or a point with a NaN or infinity (fail
   closed).  Precondition (not checked): the route passes cs_route_check. */
int cs_inside_route(const cs_shield *shield, const cs_route *route, int corridor, const double point[3]);

/* 1 when acceleration a (m/s^2) from (pos, vel) passes the re-check of the true next state: |a| <= a_max
   and |v + a dt| <= v_max (each + 1e-9), the in-step samples after the start inside the route, and the
   in-step relative motion to every object farther than collision_distance (cooperative objects assumed
   to brake at least as hard as -kappa v, the others at constant velocity).  Pass no objects for the
   relaxed re-check.  0 (fail closed) also for bad arguments: a NULL pointer, a corridor index out of
   range, a malformed route or objects, a NaN or infinity in pos, vel, a or the objects' pos and vel. */
int cs_recheck(const cs_shield *shield, const cs_route *route, int corridor, const double pos[3],
               const double vel[3], const double a[3], const cs_objects *objects);

/* 1 when (pos, vel) is in the safe set on the true geometry.  Braking path: cs_path_safe of cs_backup
   (moving non-cooperative objects ignored).  Linear braking: |v| <= v_cap (+ 1e-9), the stop segment
   [p, p + T_b v] inside the route (sampled every 0.1 m, at least 9 points), and the relative stop segment
   to every static object and cooperative UAV at least D from it (- 1e-9); mobile objects are ignored.  0
   (fail closed) also for bad arguments, as cs_recheck. */
int cs_state_safe(const cs_shield *shield, const cs_route *route, int corridor, const double pos[3],
                  const double vel[3], const cs_objects *objects);

/* A bounded acceleration (m/s^2, |.| <= accel_offset) back toward the closest centre-line point of the
   current corridor, damping velocity: clip(0.3 (closest - p) - 0.8 v, accel_offset).  Returns CS_OK, or
   (accel untouched) CS_ERR_ARGUMENT for a NULL pointer or a NaN or infinity in pos or vel, CS_ERR_ROUTE
   for a corridor index out of range.  Precondition (not checked): the route passes cs_route_check. */
int cs_recovery(const cs_shield *shield, const cs_route *route, int corridor, const double pos[3],
                const double vel[3], double accel[3]);

/* ------------------------------------------------------------------ the braking-path safe set */

/* The backup law (m/s^2, |accel| <= a_max): a function of the state and the route alone.  At rest 0.
   In a torus (the lowest-index corridor whose span holds pos inside its tube), it turns toward the ring
   axis, perpendicular to v, by min(|v|^2 / rho, backup_turn_share a_max) (rho: the distance from the
   ring axis), and
   brakes along -v with the rest of the a_max ball; elsewhere it brakes along -v at a_max.  Its last step
   stops the UAV exactly (-v / dt, once |v| <= the braking share times dt); its speed falls every step. */
void cs_backup(const cs_shield *shield, const cs_route *route, const double pos[3], const double vel[3],
               double accel[3]);

/* 1 when acceleration a (m/s^2), held for one step from (pos, vel), then cs_backup to rest, is safe:
   |a| <= a_max and |v + a dt| <= v_max (each + 1e-9); with sensing_guarantee, the whole path within
   sensing_radius - sensing_margin - D of pos (D = collision_distance + collision_margin); every point of
   the path inside the route at least body_radius + wall_margin from the tube wall - each step in the
   simulator's corridors (the one it will be handed over to after the step before, and the two after it,
   or past the final end plane in the last tube's straight extension; not followed past arrival) -
   certified on samples spaced by their wall clearance (at least path_spacing); the path at least D
   from every static object, and at every time from every cooperative UAV's own path on this route (its
   committed command, else cs_backup, then cs_backup to rest); with with_mobile, also from every moving
   non-cooperative object at constant velocity until rest.  Distances within a step are tested on chords
   with their sag bound, so they hold at every time.  0 (fail closed) also for bad arguments, as
   cs_recheck.  Precondition (not checked): settings.path_spacing set as cs_shield_init validates. */
int cs_path_safe(const cs_shield *shield, const cs_route *route, int corridor, const double pos[3],
                 const double vel[3], const double a[3], const cs_objects *objects, int with_mobile);

/* ------------------------------------------------------------------ the common path */
typedef struct cs_result {
    int outcome;        /* enum cs_outcome */
    double accel[3];    /* m/s^2 (NOMINAL, CLOSED_FORM, RECOVERY) */
    double sigma;       /* slack of the closed form (>= 0) */
    int rows;           /* rows of the problem (0 for RECOVERY) */
    double closed_form_us; /* time in cs_closed_form when ws->clock_us is set, else 0 */
    double blend;       /* BLENDED: lambda of the blend; BRAKING, BRAKING_UNSAFE: 1 */
    double flown[3];    /* braking path: the step the dynamics fly for accel - the nominal clipped onto the
                           a_max ball and then to |v + a dt| <= v_max (corridor_safe.core.kinematics.
                           integrate), else accel; what the UAV commits to (cs_objects.committed) */
    cs_problem problem; /* the rows (not for RECOVERY), in the workspace */
} cs_result;

/* Steps 1-4 for one UAV (braking path: every step).  use_closed_form 0 skips step 4 (CS_NEEDS_SOLVER
   whenever the nominal fails; unused by the braking path).
   Returns CS_OK with *result filled, or an error code: CS_ERR_ARGUMENT for NULL pointers, a NaN or
   infinity in pos, vel or the objects' pos and vel, or rows that overflow; CS_ERR_ROUTE for a malformed
   route or corridor index.  A nominal command with a NaN or infinity is no error: CS_NOMINAL_NOT_FINITE
   (or CS_RECOVERY outside the route); braking path: steps 4-6 above. */
int cs_filter(const cs_shield *shield, const cs_route *route, int corridor, const double pos[3],
              const double vel[3], const double accel_nominal[3], const cs_objects *objects,
              int use_closed_form, cs_workspace *ws, cs_result *result);

#ifdef __cplusplus
}
#endif

#endif /* CORRIDOR_SHIELD_H */
