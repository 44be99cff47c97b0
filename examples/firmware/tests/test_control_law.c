/*
 * The control law against the Python reference (build/vectors.h, made by
 * tests/make_vectors.py from harness.controllers.speed) and against closed forms.
 *
 * Tolerance against Python: 1e-12 relative (to max(1, |value|)).  We expect,
 * and report, bit-exact agreement: both sides run the same IEEE-754 double
 * operations in the same order (control_law.c follows base.py,
 * strategies.py and prefilter.py expression by expression), the build turns
 * off fused multiply-add contraction, and the only transcendental, the
 * pre-filter's exp(-Ts/tau), is computed once by the same libm that CPython
 * calls.  The tolerance leaves room for a libm whose exp is 1 ulp off: that
 * changes alpha by ~1e-16, and a few hundred stable samples move the outputs
 * by far less than 1e-12.
 */
#include <math.h>
#include <string.h>

#include "check.h"
#include "control_law.h"
#include "vectors.h"

#define VECTOR_TOLERANCE 1e-12

static int exact_values, compared_values;

static void compare(double c_value, double python_value, const char *what, const char *name, int k)
{
    double scale = fabs(python_value) > 1.0 ? fabs(python_value) : 1.0;
    compared_values++;
    exact_values += memcmp(&c_value, &python_value, sizeof c_value) == 0;
    check_count++;
    if (!(fabs(c_value - python_value) <= VECTOR_TOLERANCE * scale)) {
        check_failed++;
        fprintf(stderr, "%s sample %d: %s = %.17g in C, %.17g in Python\n", name, k, what, c_value, python_value);
    }
}

static control_law_config config_of(const vector_case *v)
{
    control_law_config config;
    config.strategy = v->tracking ? CONTROL_LAW_TRACKING : CONTROL_LAW_CONDITIONED;
    config.kp = v->kp;
    config.ki = v->ki;
    config.torque_limit = v->torque_limit;
    /* as main.c derives it from --period-us */
    config.period_s = (double)VECTOR_PERIOD_US / 1e6;
    config.tracking_time_constant_s = v->tracking_time_constant_s;
    config.prefilter = v->prefilter != 0;
    return config;
}

static void test_against_python(void)
{
    size_t i;
    for (i = 0; i < sizeof VECTOR_CASES / sizeof VECTOR_CASES[0]; i++) {
        const vector_case *v = &VECTOR_CASES[i];
        control_law_config config = config_of(v);
        control_law law;
        int k;

        CHECK(config.period_s == v->period_s); /* the period the Python controller ran */
        CHECK(control_law_init(&law, &config, 0) == 0);
        control_law_reset(&law, v->reset_ref);
        for (k = 0; k < VECTOR_SAMPLES; k++) {
            const vector_row *row = &v->rows[k];
            control_law_output out = control_law_update(&law, row->speed_ref, row->speed);
            compare(out.output, row->output, "output", v->name, k);
            compare(out.unsaturated_output, row->unsaturated, "unsaturated output", v->name, k);
            compare(out.integrator, row->integrator, "integrator", v->name, k);
            CHECK(out.saturated == (row->saturated != 0));
        }
    }
    printf("test_control_law: against Python: %d of %d values bit-exact (tolerance %g relative)\n", exact_values,
           compared_values, VECTOR_TOLERANCE);
}

static control_law make_law(control_law_strategy strategy, int prefilter)
{
    control_law law;
    control_law_config config = {CONTROL_LAW_CONDITIONED, 0.393, 123.0, 1.6, 1e-4, 2.244e-3, true};
    config.strategy = strategy;
    config.prefilter = prefilter != 0;
    CHECK(control_law_init(&law, &config, 0) == 0);
    return law;
}

/* u = Kp e + I before the saturation, u_sat = clip(u), e the pre-filtered error. */
static void test_pi_law(void)
{
    int s, k;
    for (s = 0; s < 2; s++) {
        control_law law = make_law(s ? CONTROL_LAW_TRACKING : CONTROL_LAW_CONDITIONED, 1);
        control_law_reset(&law, 0.0);
        for (k = 0; k < 300; k++) {
            double speed = 0.35 * k;
            double integrator = law.integrator;
            control_law_output out = control_law_update(&law, 100.0, speed);
            double error = law.prefilter_output - speed;
            double expected = out.unsaturated_output > 1.6 ? 1.6 : out.unsaturated_output < -1.6 ? -1.6
                                                                                                 : out.unsaturated_output;
            CHECK(out.integrator == integrator);
            CHECK(out.unsaturated_output == 0.393 * error + integrator);
            CHECK(out.output == expected);
            CHECK(out.saturated == (fabs(out.unsaturated_output) > 1.6));
            if (s == 0) {
                /* eq (12): held while saturated, else forward Euler of Ki e */
                CHECK(law.integrator == (out.saturated ? integrator : integrator + 1e-4 * 123.0 * error));
            } else {
                /* eq (13), T_t = 2.244 ms */
                CHECK_NEAR(law.integrator,
                           integrator + 1e-4 * (123.0 * error - (out.unsaturated_output - out.output) / 2.244e-3),
                           1e-15);
            }
        }
    }
}

/* Eq (10): the pre-filter's step response is 1 - exp(-k Ts / tau) at the k-th sample. */
static void test_prefilter_step(void)
{
    control_law law = make_law(CONTROL_LAW_CONDITIONED, 1);
    double tau = 0.393 / 123.0;
    int k;
    control_law_reset(&law, 0.0);
    for (k = 1; k <= 2000; k++) {
        control_law_update(&law, 1.0, 0.0);
        /* each sample rounds once or twice: 2000 samples stay within 1e-13 */
        CHECK_NEAR(law.prefilter_output, 1.0 - exp(-k * 1e-4 / tau), 1e-13);
    }
    /* after a reset the filter starts at the reference: no step, no error */
    control_law_reset(&law, 100.0);
    CHECK(law.integrator == 0.0);
    CHECK(control_law_update(&law, 100.0, 100.0).output == 0.0);
    CHECK(law.prefilter_output == 100.0);
    /* off: the reference passes through */
    law = make_law(CONTROL_LAW_CONDITIONED, 0);
    control_law_reset(&law, 0.0);
    CHECK(control_law_update(&law, 100.0, 99.0).unsaturated_output == 0.393 * 1.0);
}

/* T_t left out (0) is 1/Ki, the literal reading of eq (13). */
static void test_default_tracking_time_constant(void)
{
    control_law law;
    control_law_config config = {CONTROL_LAW_TRACKING, 0.393, 123.0, 1.6, 1e-4, 0.0, true};
    CHECK(control_law_init(&law, &config, 0) == 0);
    CHECK(law.config.tracking_time_constant_s == 1.0 / 123.0);
}

static void test_bad_configuration(void)
{
    control_law law;
    const char *why = 0;
    control_law_config good = {CONTROL_LAW_CONDITIONED, 0.393, 123.0, 1.6, 1e-4, 0.0, true};
    control_law_config bad = good;
    bad.kp = 0.0;
    CHECK(control_law_init(&law, &bad, &why) == -1 && why && strstr(why, "kp"));
    bad = good;
    bad.ki = NAN;
    CHECK(control_law_init(&law, &bad, &why) == -1 && strstr(why, "ki"));
    bad = good;
    bad.torque_limit = -1.6;
    CHECK(control_law_init(&law, &bad, &why) == -1 && strstr(why, "torque"));
    bad = good;
    bad.period_s = INFINITY;
    CHECK(control_law_init(&law, &bad, &why) == -1 && strstr(why, "period"));
    bad = good;
    bad.tracking_time_constant_s = INFINITY;
    CHECK(control_law_init(&law, &bad, &why) == -1 && strstr(why, "tracking"));
}

int main(void)
{
    test_against_python();
    test_pi_law();
    test_prefilter_step();
    test_default_tracking_time_constant();
    test_bad_configuration();
    return CHECK_EXIT("test_control_law");
}
