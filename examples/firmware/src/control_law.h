/*
 * The speed loop's control law: the pre-filter of Espina et al. eq (10) in
 * front of a discrete PI whose output is saturated to +-e_sat (the torque
 * limit), with the conditioned (eq (12)) or the tracking (eq (13))
 * anti-windup.  Pure C99, no I/O: one controller sample per call.
 *
 * It mirrors harness/controllers/speed/ (base.py, strategies.py, prefilter.py) in
 * double precision, operation for operation, so that the same inputs give the
 * same outputs bit for bit (tests/test_control_law.c checks it against
 * vectors made by the Python reference).
 */
#ifndef CONTROL_LAW_H
#define CONTROL_LAW_H

#include <stdbool.h>

typedef enum {
    CONTROL_LAW_CONDITIONED, /* eq (12): the integrator holds while u != u_sat */
    CONTROL_LAW_TRACKING     /* eq (13): back-calculation, dI/dt = Ki e - (u - u_sat)/T_t */
} control_law_strategy;

typedef struct {
    control_law_strategy strategy;
    double kp;                  /* N.m s/rad */
    double ki;                  /* N.m/rad */
    double torque_limit;        /* e_sat, N.m */
    double period_s;            /* Ts */
    double tracking_time_constant_s; /* T_t; <= 0 means the default 1/Ki */
    bool prefilter;             /* eq (10) on (the bench's default) or off */
} control_law_config;

typedef struct {
    control_law_config config;  /* with T_t resolved */
    double prefilter_alpha;     /* 1 - exp(-Ts/tau), tau = Kp/Ki */
    double prefilter_output;    /* y[k-1] of eq (10) */
    double integrator;          /* I[k] */
} control_law;

/* One sample: what goes on the bus (Command and ControllerTelemetry). */
typedef struct {
    double output;              /* u_sat: the torque reference, N.m */
    double unsaturated_output;  /* u = Kp e + I, N.m */
    double integrator;          /* the I[k] that produced this output, N.m */
    bool saturated;             /* u_sat != u */
} control_law_output;

/* Checks the configuration (gains, limit, period and T_t finite and > 0) and
 * resets the law to a zero reference.  Returns 0, or -1 with *why set to a
 * short static description of the first bad value. */
int control_law_init(control_law *law, const control_law_config *config, const char **why);

/* Integrator to 0 and the pre-filter's output to speed_ref_rad_s (the bench's
 * START and RESET: the pre-filter starts at the newest reference). */
void control_law_reset(control_law *law, double speed_ref_rad_s);

/* One sample: output for the error now, then advance the integrator. */
control_law_output control_law_update(control_law *law, double speed_ref_rad_s, double speed_rad_s);

#endif
