/*
 * Notation (Espina et al.): e the speed error (rad/s), u = Kp e + I the
 * unsaturated output, u_sat = min(max(u, -e_sat), e_sat) (N.m), Ts the period.
 * The integrator is forward Euler: u[k] = Kp e[k] + I[k],
 * I[k+1] = I[k] + Ts (dI/dt at k).
 *
 * Every expression below is written in the order of the Python reference
 * (harness/controllers/speed/), because floating-point arithmetic is not
 * associative: Ts * Ki * e is (Ts * Ki) * e, as in Python.  Build with
 * -ffp-contract=off so that no fused multiply-add changes a rounding.
 */
#include "control_law.h"

#include <math.h>

static bool positive_finite(double value)
{
    return isfinite(value) && value > 0.0;
}

int control_law_init(control_law *law, const control_law_config *config, const char **why)
{
    const char *bad = 0;
    if (!positive_finite(config->kp)) {
        bad = "kp must be a finite number > 0";
    } else if (!positive_finite(config->ki)) {
        bad = "ki must be a finite number > 0";
    } else if (!positive_finite(config->torque_limit)) {
        bad = "torque limit must be a finite number > 0";
    } else if (!positive_finite(config->period_s)) {
        bad = "period must be a finite number > 0";
    } else if (config->strategy != CONTROL_LAW_CONDITIONED && config->strategy != CONTROL_LAW_TRACKING) {
        bad = "unknown strategy";
    } else if (config->tracking_time_constant_s > 0.0 && !isfinite(config->tracking_time_constant_s)) {
        bad = "tracking time constant must be a finite number > 0";
    }
    if (bad) {
        if (why) {
            *why = bad;
        }
        return -1;
    }
    law->config = *config;
    /* Eq (13) read literally feeds u - u_sat back with unit gain: T_t = 1/Ki. */
    if (!(config->tracking_time_constant_s > 0.0)) {
        law->config.tracking_time_constant_s = 1.0 / config->ki;
    }
    /* Eq (10): F(s) = 1 / (tau s + 1), tau = Kp/Ki, which cancels the zero of
     * the closed speed loop (eq (9)).  Exact for a reference held between
     * samples: y[k] = y[k-1] + (1 - exp(-Ts/tau)) (r[k] - y[k-1]). */
    {
        double tau = config->kp / config->ki;
        law->prefilter_alpha = 1.0 - exp(-config->period_s / tau);
    }
    control_law_reset(law, 0.0);
    return 0;
}

void control_law_reset(control_law *law, double speed_ref_rad_s)
{
    law->integrator = 0.0;
    law->prefilter_output = speed_ref_rad_s;
}

static double prefilter_update(control_law *law, double reference)
{
    if (!law->config.prefilter) {
        law->prefilter_output = reference;
    } else {
        law->prefilter_output += law->prefilter_alpha * (reference - law->prefilter_output);
    }
    return law->prefilter_output;
}

control_law_output control_law_update(control_law *law, double speed_ref_rad_s, double speed_rad_s)
{
    const control_law_config *c = &law->config;
    double error = prefilter_update(law, speed_ref_rad_s) - speed_rad_s;
    double integrator = law->integrator;
    double unsaturated = c->kp * error + integrator;
    double limit = c->torque_limit;
    double output = unsaturated < -limit ? -limit : unsaturated; /* max(u, -e_sat) */
    control_law_output out;

    output = output > limit ? limit : output;                    /* min(., e_sat) */
    if (c->strategy == CONTROL_LAW_CONDITIONED) {
        /* Eq (12), conditioned integration: hold I while the output is
         * saturated (u != u_sat), else integrate Ki e. */
        if (unsaturated != output) {
            law->integrator = integrator;
        } else {
            law->integrator = integrator + c->period_s * c->ki * error;
        }
    } else {
        /* Eq (13), tracking: dI/dt = Ki e - (u - u_sat) / T_t. */
        double rate = c->ki * error - (unsaturated - output) / c->tracking_time_constant_s;
        law->integrator = integrator + c->period_s * rate;
    }
    out.output = output;
    out.unsaturated_output = unsaturated;
    out.integrator = integrator;
    out.saturated = output != unsaturated;
    return out;
}
