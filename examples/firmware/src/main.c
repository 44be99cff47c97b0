/*
 * hil_speed_controller: the speed-controller firmware on a Linux SocketCAN
 * interface (vcan0 next to the bench, can0 on a drive ECU).  It answers the
 * bench as the Python reference controller does (node.c, control_law.c).
 *
 * Exit status: 0 after SIGTERM/SIGINT (or STOP with --exit-on-stop),
 * 1 if the interface cannot be opened or read, 2 for a bad command line.
 */
#define _DEFAULT_SOURCE /* sigaction, if_nametoindex, ssize_t with -std=c99 */

#include <errno.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <time.h>
#include <unistd.h>

#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>

#include "control_law.h"
#include "hil_bench.h"
#include "node.h"

#define PROGRAM "hil_speed_controller"

static const char USAGE[] =
    "usage: " PROGRAM " --interface IFACE [--strategy conditioned|tracking] [--kp KP] [--ki KI]\n"
    "       [--torque-limit NM] [--period-us US] [--tracking-time-constant S] [--no-prefilter] [--exit-on-stop]\n"
    "       [--feedback-timeout-ms MS]\n"
    "\n"
    "  --interface IFACE            SocketCAN interface (vcan0, can0); required\n"
    "  --strategy NAME              anti-windup: conditioned (eq (12), default) or tracking (eq (13))\n"
    "  --kp KP                      proportional gain, N.m s/rad (0.393)\n"
    "  --ki KI                      integral gain, N.m/rad (123)\n"
    "  --torque-limit NM            output saturation e_sat, N.m (1.6)\n"
    "  --period-us US               control period in us, 1..65535; START must carry it (100)\n"
    "  --tracking-time-constant S   T_t of eq (13) in s (default 1/Ki)\n"
    "  --no-prefilter               no reference pre-filter of eq (10)\n"
    "  --exit-on-stop               exit 0 after acknowledging the bench's STOP\n"
    "  --feedback-timeout-ms MS     no Feedback for this long while RUNNING: FAULT, zero torque until START\n"
    "                               or RESET (5000, the bench's answer timeout; 0: no watchdog)\n";

static volatile sig_atomic_t stop_signal = 0;

static void on_signal(int signal_number)
{
    stop_signal = signal_number;
}

static int bad_usage(const char *option, const char *what)
{
    fprintf(stderr, PROGRAM ": %s%s%s (see --help)\n", option ? option : "", option ? ": " : "", what);
    return 2;
}

static int parse_double(const char *text, double *value)
{
    char *end;
    errno = 0;
    *value = strtod(text, &end);
    return end != text && *end == '\0' && errno == 0 && isfinite(*value) ? 0 : -1;
}

typedef struct {
    const char *interface;
    control_law_config law;
    unsigned period_us;
    unsigned long feedback_timeout_ms; /* 0: no feedback watchdog */
    int exit_on_stop;
} options;

/* Returns -1 when all is well, else the exit status (0 for --help). */
static int parse_options(int argc, char **argv, options *opt)
{
    int i;
    opt->interface = 0;
    opt->law.strategy = CONTROL_LAW_CONDITIONED;
    opt->law.kp = 0.393;
    opt->law.ki = 123.0;
    opt->law.torque_limit = 1.6;
    opt->law.tracking_time_constant_s = 0.0; /* 1/Ki */
    opt->law.prefilter = true;
    opt->period_us = 100;
    opt->feedback_timeout_ms = 5000;
    opt->exit_on_stop = 0;

    for (i = 1; i < argc; i++) {
        const char *arg = argv[i];
        const char *equals = strchr(arg, '=');
        size_t length = equals ? (size_t)(equals - arg) : strlen(arg);
        char name[32]; /* the option's name, without "=value" */
        const char *value = equals ? equals + 1 : 0;
        double number = 0.0;

        if (strncmp(arg, "--", 2) != 0 && strcmp(arg, "-h") != 0) {
            return bad_usage(arg, "unexpected argument");
        }
        if (length >= sizeof name) {
            return bad_usage(arg, "unknown option");
        }
        memcpy(name, arg, length);
        name[length] = '\0';
        if (strcmp(name, "--help") == 0 || strcmp(name, "-h") == 0) {
            fputs(USAGE, stdout);
            return 0;
        }
        if (strcmp(name, "--no-prefilter") == 0 || strcmp(name, "--exit-on-stop") == 0) {
            if (value) {
                return bad_usage(name, "takes no value");
            }
            if (strcmp(name, "--no-prefilter") == 0) {
                opt->law.prefilter = false;
            } else {
                opt->exit_on_stop = 1;
            }
            continue;
        }
        if (strcmp(name, "--interface") && strcmp(name, "--strategy") && strcmp(name, "--kp") &&
            strcmp(name, "--ki") && strcmp(name, "--torque-limit") && strcmp(name, "--period-us") &&
            strcmp(name, "--tracking-time-constant") && strcmp(name, "--feedback-timeout-ms")) {
            return bad_usage(name, "unknown option");
        }
        if (!value && i + 1 < argc && strncmp(argv[i + 1], "--", 2) != 0) {
            value = argv[++i];
        }
        if (!value) {
            return bad_usage(name, "needs a value");
        }
        if (strcmp(name, "--interface") == 0) {
            if (*value == '\0' || strlen(value) >= IFNAMSIZ) {
                return bad_usage(name, "expected an interface name of 1 to 15 characters");
            }
            opt->interface = value;
        } else if (strcmp(name, "--strategy") == 0) {
            if (strcmp(value, "conditioned") == 0) {
                opt->law.strategy = CONTROL_LAW_CONDITIONED;
            } else if (strcmp(value, "tracking") == 0) {
                opt->law.strategy = CONTROL_LAW_TRACKING;
            } else {
                return bad_usage(name, "expected conditioned or tracking");
            }
        } else if (strcmp(name, "--period-us") == 0) {
            if (parse_double(value, &number) != 0 || number != floor(number) || number < 1 || number > 65535) {
                return bad_usage(name, "expected a whole number of microseconds, 1 to 65535");
            }
            opt->period_us = (unsigned)number;
        } else if (strcmp(name, "--feedback-timeout-ms") == 0) {
            if (parse_double(value, &number) != 0 || number != floor(number) || number < 0 || number > 3600000) {
                return bad_usage(name, "expected a whole number of milliseconds, 0 (none) to 3600000");
            }
            opt->feedback_timeout_ms = (unsigned long)number;
        } else {
            if (parse_double(value, &number) != 0 || !(number > 0)) {
                return bad_usage(name, "expected a finite number > 0");
            }
            if (strcmp(name, "--kp") == 0) {
                opt->law.kp = number;
            } else if (strcmp(name, "--ki") == 0) {
                opt->law.ki = number;
            } else if (strcmp(name, "--torque-limit") == 0) {
                opt->law.torque_limit = number;
            } else {
                opt->law.tracking_time_constant_s = number;
            }
        }
    }
    if (!opt->interface) {
        return bad_usage("--interface", "required");
    }
    /* Ts as the bench computes it from the scenario's control_period_s:
     * US / 1e6 is the double nearest to the decimal US e-6 (1e-4 for 100). */
    opt->law.period_s = (double)opt->period_us / 1e6;
    return -1;
}

/* CLOCK_MONOTONIC in us: the feedback watchdog's clock. */
static uint64_t monotonic_us(void)
{
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (uint64_t)now.tv_sec * 1000000u + (uint64_t)now.tv_nsec / 1000u;
}

/* receive_timeout_us: the longest a signal, or the feedback watchdog, waits for a read to return. */
static int open_can(const char *interface, long receive_timeout_us)
{
    struct sockaddr_can address;
    struct timeval timeout = {receive_timeout_us / 1000000, receive_timeout_us % 1000000};
    /* Only what the controller reads, as standard data frames: the mask
     * includes CAN_EFF_FLAG and CAN_RTR_FLAG, so extended ids and remote
     * frames do not pass. */
    struct can_filter filters[3] = {
        {HIL_BENCH_BENCH_CONTROL_FRAME_ID, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG},
        {HIL_BENCH_SPEED_REFERENCE_FRAME_ID, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG},
        {HIL_BENCH_FEEDBACK_FRAME_ID, CAN_SFF_MASK | CAN_EFF_FLAG | CAN_RTR_FLAG},
    };
    unsigned index = if_nametoindex(interface);
    int s;

    if (index == 0) {
        fprintf(stderr, PROGRAM ": %s: no such interface: %s\n", interface, strerror(errno));
        return -1;
    }
    s = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (s < 0) {
        fprintf(stderr, PROGRAM ": socket(PF_CAN, SOCK_RAW, CAN_RAW): %s (no SocketCAN in this kernel?)\n",
                strerror(errno));
        return -1;
    }
    memset(&address, 0, sizeof address);
    address.can_family = AF_CAN;
    address.can_ifindex = (int)index;
    if (setsockopt(s, SOL_CAN_RAW, CAN_RAW_FILTER, filters, sizeof filters) != 0 ||
        setsockopt(s, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof timeout) != 0 ||
        bind(s, (struct sockaddr *)&address, sizeof address) != 0) {
        fprintf(stderr, PROGRAM ": %s: %s\n", interface, strerror(errno));
        close(s);
        return -1;
    }
    return s;
}

static int write_frame(void *context, const struct can_frame *frame)
{
    int s = *(const int *)context;
    return write(s, frame, sizeof *frame) == (ssize_t)sizeof *frame ? 0 : -1;
}

/* The watchdog, after a frame or a receive timeout: one line when it latches FAULT. */
static void watch(node *n)
{
    uint64_t now_us = monotonic_us();
    if (node_tick(n, now_us)) {
        fprintf(stderr, PROGRAM ": feedback watchdog: no Feedback for more than %lu ms while RUNNING (%.3f s after "
                        "START): FAULT, zero torque until the next START or RESET\n",
                (unsigned long)(n->feedback_timeout_us / 1000u), (double)(now_us - n->started_us) / 1e6);
    }
}

int main(int argc, char **argv)
{
    options opt;
    control_law law;
    node n;
    struct sigaction action;
    const char *why = 0;
    unsigned long send_errors = 0;
    int status = parse_options(argc, argv, &opt);
    int s;

    if (status >= 0) {
        return status;
    }
    if (control_law_init(&law, &opt.law, &why) != 0) {
        return bad_usage(0, why);
    }
    memset(&action, 0, sizeof action);
    action.sa_handler = on_signal; /* no SA_RESTART: a blocked read returns EINTR */
    sigemptyset(&action.sa_mask);
    sigaction(SIGTERM, &action, 0);
    sigaction(SIGINT, &action, 0);

    /* 200 ms, or the feedback timeout if shorter: the watchdog trips within that of its deadline */
    s = open_can(opt.interface, opt.feedback_timeout_ms == 0 || opt.feedback_timeout_ms >= 200
                                    ? 200000L : (long)opt.feedback_timeout_ms * 1000L);
    if (s < 0) {
        return 1;
    }
    node_init(&n, &law, opt.period_us, write_frame, &s);
    n.feedback_timeout_us = (uint64_t)opt.feedback_timeout_ms * 1000u;
    fprintf(stderr, PROGRAM ": %s on %s, period %u us, Kp %g, Ki %g, torque limit %g N.m, feedback timeout %lu ms%s%s\n",
            opt.law.strategy == CONTROL_LAW_CONDITIONED ? "conditioned" : "tracking", opt.interface, opt.period_us,
            opt.law.kp, opt.law.ki, opt.law.torque_limit, opt.feedback_timeout_ms,
            opt.law.prefilter ? "" : ", no pre-filter", opt.exit_on_stop ? ", exit on STOP" : "");

    status = 0;
    while (!stop_signal) {
        struct can_frame frame;
        ssize_t got = read(s, &frame, sizeof frame);
        int command;

        if (got < 0) {
            if (errno == EINTR || errno == EAGAIN || errno == EWOULDBLOCK) {
                /* a signal, or the receive timeout: look at the watchdog's clock, then at stop_signal */
                watch(&n);
                continue;
            }
            fprintf(stderr, PROGRAM ": read from %s: %s\n", opt.interface, strerror(errno));
            status = 1;
            break;
        }
        if (got != (ssize_t)sizeof frame) {
            watch(&n);
            continue; /* not a classic CAN frame */
        }
        command = node_handle(&n, &frame);
        watch(&n);
        if (n.send_errors != send_errors) {
            if (send_errors == 0) {
                fprintf(stderr, PROGRAM ": write to %s failed: %s (counting further failures)\n", opt.interface,
                        strerror(errno));
            }
            send_errors = n.send_errors;
        }
        if (command == HIL_BENCH_BENCH_CONTROL_BENCH_COMMAND_START_CHOICE &&
            n.state == HIL_BENCH_COMMAND_CONTROLLER_STATE_FAULT_CHOICE) {
            fprintf(stderr, PROGRAM ": refusing START: the bench runs a %u us control period, "
                            "this controller is configured for %u us\n", n.bench_period_us, opt.period_us);
        }
        if (command == HIL_BENCH_BENCH_CONTROL_BENCH_COMMAND_STOP_CHOICE && opt.exit_on_stop) {
            break;
        }
    }
    close(s);
    if (n.send_errors || n.ignored || n.crc_errors || n.repeated || n.feedback_timeouts) {
        fprintf(stderr, PROGRAM ": %lu failed writes; frames dropped: %lu malformed, %lu with a bad CRC, %lu repeated; "
                        "%lu feedback timeouts\n",
                n.send_errors, n.ignored, n.crc_errors, n.repeated, n.feedback_timeouts);
    }
    return status;
}
