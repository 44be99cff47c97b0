/*
 * The controller's side of the bench's bus protocol (docs/protocol.md), as
 * harness/loop/node.py (NodeBase) and harness/kinds/speed_loop/node.py do it:
 *
 *   SpeedReference  the newest reference is kept;
 *   BenchControl    RESET clears the controller, START clears it (the
 *                   pre-filter starts at the newest reference) and runs if
 *                   ControlPeriod is our period (else FAULT), STOP stops; each
 *                   is acknowledged with a Command of TorqueRef 0, the new
 *                   ControllerState and CounterEcho = Sequence;
 *   Feedback        while RUNNING: one control-law sample, answered with
 *                   ControllerTelemetry then Command (CounterEcho = Counter);
 *                   otherwise a Command of TorqueRef 0 in the current state.
 *
 * The feedback watchdog (node_tick): while RUNNING, no valid Feedback
 * (8 bytes, CRC good, in sequence) for feedback_timeout_us since the last
 * one (or since START) latches FAULT: counted in feedback_timeouts, one
 * Command of TorqueRef 0 in FAULT echoing the last Counter applied (none if
 * there was none since START), and every Feedback answered so until the next
 * START or RESET.
 *
 * A frame whose E2E CRC is wrong (e2e.h) is dropped and counted, and so is a
 * Feedback repeating the last Counter (since START) or a SpeedReference
 * repeating the last Sequence; Command carries its CRC.
 *
 * No I/O here: frames come in as struct can_frame and go out through the
 * send function given to node_init (a SocketCAN write in main.c, a recorder
 * in tests/test_node.c).  Pack/unpack is the code cantools generates from
 * dbc/hil_bench.dbc.
 */
#ifndef NODE_H
#define NODE_H

#include <linux/can.h>
#include <stdint.h>

#include "control_law.h"

/* Returns 0 when the frame was sent, negative otherwise (counted in send_errors). */
typedef int (*node_send_fn)(void *context, const struct can_frame *frame);

/* node_handle's result for anything that is not a BenchControl frame. */
#define NODE_NOT_BENCH_CONTROL (-1)

typedef struct {
    control_law *law;
    unsigned period_us;          /* our control period, checked against START's ControlPeriod */
    uint8_t strategy_id;         /* ControllerTelemetry.Strategy */
    node_send_fn send;
    void *send_context;
    uint8_t state;               /* ControllerState: IDLE, RUNNING or FAULT */
    double speed_ref_rad_s;      /* the newest SpeedReference */
    unsigned bench_period_us;    /* ControlPeriod of the last START (for the FAULT message) */
    unsigned long send_errors;   /* sends that failed */
    unsigned long ignored;       /* frames of our ids that are not 8-byte standard data frames */
    unsigned long crc_errors;    /* frames of our ids whose E2E CRC is wrong */
    unsigned long repeated;      /* a Feedback Counter or SpeedReference Sequence equal to the last */
    int last_counter;            /* the last Feedback Counter since START, -1 for none */
    int last_sequence;           /* the last SpeedReference Sequence, -1 for none */
    uint64_t feedback_timeout_us; /* the feedback watchdog's timeout; 0 (node_init's) for no watchdog */
    unsigned long feedback_timeouts; /* times the watchdog latched FAULT */
    uint64_t first_timeout_us;   /* after its START, of the first latch (valid once feedback_timeouts > 0) */
    uint64_t started_us;         /* node_tick's clock at the newest START */
    uint64_t heard_us;           /* node_tick's clock at the newest START or valid Feedback */
    int started, heard;          /* one came since the last node_tick (which stamps it with its now_us) */
} node;

/* IDLE, reference 0, the law reset. */
void node_init(node *n, control_law *law, unsigned period_us, node_send_fn send, void *send_context);

/* Acts on one received frame.  Returns the BenchCommand (RESET 1, START 2,
 * STOP 3, ...) of a BenchControl frame, NODE_NOT_BENCH_CONTROL otherwise. */
int node_handle(node *n, const struct can_frame *frame);

/* The feedback watchdog: call it after every node_handle and at least every
 * receive timeout, with a monotonic clock in us (the START and Feedback
 * frames handled since the last call are stamped with now_us).  Returns 1
 * when it latched FAULT (and sent its report), 0 otherwise. */
int node_tick(node *n, uint64_t now_us);

/* The physical ranges ([min|max] in the DBC) the node clips to before
 * encoding a computed value, as the bench's codec does (harness/wire/codec.py):
 * an out-of-range value saturates on the wire instead of wrapping. */
extern const double NODE_TORQUE_REF_RANGE[2];
extern const double NODE_TELEMETRY_RANGE[2]; /* Integrator and UnsaturatedOutput */

#endif
