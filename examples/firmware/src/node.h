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
} node;

/* IDLE, reference 0, the law reset. */
void node_init(node *n, control_law *law, unsigned period_us, node_send_fn send, void *send_context);

/* Acts on one received frame.  Returns the BenchCommand (RESET 1, START 2,
 * STOP 3, ...) of a BenchControl frame, NODE_NOT_BENCH_CONTROL otherwise. */
int node_handle(node *n, const struct can_frame *frame);

/* The physical ranges ([min|max] in the DBC) the node clips to before
 * encoding a computed value, as the bench's codec does (harness/wire/codec.py):
 * an out-of-range value saturates on the wire instead of wrapping. */
extern const double NODE_TORQUE_REF_RANGE[2];
extern const double NODE_TELEMETRY_RANGE[2]; /* Integrator and UnsaturatedOutput */

#endif
