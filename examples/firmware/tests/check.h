/* A tiny assert for plain C unit tests: count, report, go on; CHECK_EXIT() is main's status. */
#ifndef CHECK_H
#define CHECK_H

#include <math.h>
#include <stdio.h>

static int check_count, check_failed;

#define CHECK(condition)                                                              \
    do {                                                                              \
        check_count++;                                                                \
        if (!(condition)) {                                                           \
            check_failed++;                                                           \
            fprintf(stderr, "%s:%d: CHECK(%s) failed\n", __FILE__, __LINE__, #condition); \
        }                                                                             \
    } while (0)

/* |actual - expected| <= tolerance, with both values printed on failure. */
#define CHECK_NEAR(actual, expected, tolerance)                                                          \
    do {                                                                                                 \
        double check_a_ = (actual), check_e_ = (expected);                                               \
        check_count++;                                                                                   \
        if (!(fabs(check_a_ - check_e_) <= (tolerance))) {                                               \
            check_failed++;                                                                              \
            fprintf(stderr, "%s:%d: %s = %.17g, expected %s = %.17g (tolerance %g)\n", __FILE__, __LINE__, \
                    #actual, check_a_, #expected, check_e_, (double)(tolerance));                        \
        }                                                                                                \
    } while (0)

#define CHECK_EXIT(name)                                                                               \
    (fprintf(check_failed ? stderr : stdout, "%s: %d checks, %d failed\n", (name), check_count, check_failed), \
     check_failed ? 1 : 0)

#endif
