/*
 * The protocol state machine, frame by frame: can_frame structs in, the
 * frames the node emits recorded and decoded with the generated code.
 */
#include <string.h>

#include "check.h"
#include "control_law.h"
#include "e2e.h"
#include "hil_bench.h"
#include "node.h"
#include "vectors.h"

#define MAX_SENT 8

typedef struct {
    struct can_frame frames[MAX_SENT];
    int count;
    int fail; /* make send() fail */
} recorder;

static int record(void *context, const struct can_frame *frame)
{
    recorder *r = context;
    if (r->fail) {
        return -1;
    }
    if (r->count < MAX_SENT) {
        r->frames[r->count] = *frame;
    }
    r->count++;
    return 0;
}

/* An 8-byte frame with its E2E CRC, as the bench sends it. */
static struct can_frame frame_of(uint32_t id, const uint8_t data[8])
{
    struct can_frame f;
    memset(&f, 0, sizeof f);
    f.can_id = id;
    f.can_dlc = 8;
    memcpy(f.data, data, 8);
    e2e_seal(id, f.data);
    return f;
}

static struct can_frame bench_control(uint8_t command, unsigned period_us, uint8_t sequence)
{
    struct hil_bench_bench_control_t m;
    uint8_t data[8];
    hil_bench_bench_control_init(&m);
    m.bench_command = command;
    m.control_period = (uint16_t)period_us;
    m.sequence = sequence;
    hil_bench_bench_control_pack(data, &m, sizeof data);
    return frame_of(HIL_BENCH_BENCH_CONTROL_FRAME_ID, data);
}

static struct can_frame speed_reference(double rad_s, uint8_t sequence)
{
    struct hil_bench_speed_reference_t m;
    uint8_t data[8];
    hil_bench_speed_reference_init(&m);
    m.speed_ref = hil_bench_speed_reference_speed_ref_encode(rad_s);
    m.sequence = sequence;
    hil_bench_speed_reference_pack(data, &m, sizeof data);
    return frame_of(HIL_BENCH_SPEED_REFERENCE_FRAME_ID, data);
}

static struct can_frame feedback(double speed_rad_s, uint8_t counter)
{
    struct hil_bench_feedback_t m;
    uint8_t data[8];
    hil_bench_feedback_init(&m);
    m.speed = hil_bench_feedback_speed_encode(speed_rad_s);
    m.iq = hil_bench_feedback_iq_encode(0.5);
    m.id = hil_bench_feedback_id_encode(-0.1);
    m.counter = counter;
    hil_bench_feedback_pack(data, &m, sizeof data);
    return frame_of(HIL_BENCH_FEEDBACK_FRAME_ID, data);
}

/* Checks that frame i is a Command and returns it decoded. */
static struct hil_bench_command_t command_at(const recorder *r, int i)
{
    struct hil_bench_command_t m;
    memset(&m, 0xff, sizeof m);
    CHECK(i < r->count);
    CHECK(r->frames[i].can_id == HIL_BENCH_COMMAND_FRAME_ID); /* standard id, no flags */
    CHECK(r->frames[i].can_dlc == HIL_BENCH_COMMAND_LENGTH);
    CHECK(e2e_intact(HIL_BENCH_COMMAND_FRAME_ID, r->frames[i].data));
    CHECK(hil_bench_command_unpack(&m, r->frames[i].data, r->frames[i].can_dlc) == 0);
    return m;
}

static struct hil_bench_controller_telemetry_t telemetry_at(const recorder *r, int i)
{
    struct hil_bench_controller_telemetry_t m;
    memset(&m, 0xff, sizeof m);
    CHECK(i < r->count);
    CHECK(r->frames[i].can_id == HIL_BENCH_CONTROLLER_TELEMETRY_FRAME_ID);
    CHECK(r->frames[i].can_dlc == HIL_BENCH_CONTROLLER_TELEMETRY_LENGTH);
    CHECK(hil_bench_controller_telemetry_unpack(&m, r->frames[i].data, r->frames[i].can_dlc) == 0);
    return m;
}

#define IDLE HIL_BENCH_COMMAND_CONTROLLER_STATE_IDLE_CHOICE
#define RUNNING HIL_BENCH_COMMAND_CONTROLLER_STATE_RUNNING_CHOICE
#define FAULT HIL_BENCH_COMMAND_CONTROLLER_STATE_FAULT_CHOICE
#define RESET HIL_BENCH_BENCH_CONTROL_BENCH_COMMAND_RESET_CHOICE
#define START HIL_BENCH_BENCH_CONTROL_BENCH_COMMAND_START_CHOICE
#define STOP HIL_BENCH_BENCH_CONTROL_BENCH_COMMAND_STOP_CHOICE

/* The paper's gains (scenarios/espina_table2_no_load.toml), 100 us. */
static control_law make_law(control_law_strategy strategy)
{
    control_law law;
    control_law_config config = {CONTROL_LAW_CONDITIONED, 0.393, 123.0, 1.6, 1e-4, 2.244e-3, true};
    config.strategy = strategy;
    CHECK(control_law_init(&law, &config, 0) == 0);
    return law;
}

/* Sends one frame into the node and returns node_handle's result, the recorder cleared first. */
static int handle(node *n, recorder *r, struct can_frame f)
{
    r->count = 0;
    return node_handle(n, &f);
}

static void test_session(control_law_strategy strategy, uint8_t strategy_id)
{
    control_law law = make_law(strategy), twin = make_law(strategy);
    recorder r = {{{0}}, 0, 0};
    node n;
    struct hil_bench_command_t c;
    struct hil_bench_controller_telemetry_t t;
    int k;

    node_init(&n, &law, 100, record, &r);

    /* Feedback before any START: a zero-torque Command in the current state, no telemetry. */
    CHECK(handle(&n, &r, feedback(12.0, 7)) == NODE_NOT_BENCH_CONTROL);
    CHECK(r.count == 1);
    c = command_at(&r, 0);
    CHECK(c.torque_ref == 0 && c.controller_state == IDLE && c.counter_echo == 7);

    /* SpeedReference: kept, not answered. */
    CHECK(handle(&n, &r, speed_reference(100.0, 1)) == NODE_NOT_BENCH_CONTROL);
    CHECK(r.count == 0);
    CHECK(n.speed_ref_rad_s == hil_bench_speed_reference_speed_ref_decode(100000));

    /* START with the wrong period: acknowledged FAULT, and feedback gets zero torque in FAULT. */
    CHECK(handle(&n, &r, bench_control(START, 1000, 41)) == START);
    CHECK(r.count == 1);
    c = command_at(&r, 0);
    CHECK(c.torque_ref == 0 && c.controller_state == FAULT && c.counter_echo == 41);
    CHECK(n.bench_period_us == 1000);
    CHECK(handle(&n, &r, feedback(0.0, 8)) == NODE_NOT_BENCH_CONTROL);
    CHECK(r.count == 1);
    c = command_at(&r, 0);
    CHECK(c.torque_ref == 0 && c.controller_state == FAULT && c.counter_echo == 8);

    /* START with our period: RUNNING, CounterEcho = Sequence, TorqueRef 0. */
    CHECK(handle(&n, &r, bench_control(START, 100, 42)) == START);
    CHECK(r.count == 1);
    c = command_at(&r, 0);
    CHECK(c.torque_ref == 0 && c.controller_state == RUNNING && c.counter_echo == 42);
    /* the pre-filter starts at the newest reference */
    CHECK(law.prefilter_output == n.speed_ref_rad_s && law.integrator == 0.0);

    /* Feedback while RUNNING: telemetry, then the Command, both echoing the counter;
     * the values are the control law's on the decoded frames, encoded as the bench does. */
    control_law_reset(&twin, hil_bench_speed_reference_speed_ref_decode(100000));
    for (k = 0; k < 300; k++) {
        uint8_t counter = (uint8_t)(250 + k); /* wraps through 255 -> 0 */
        double speed = k < 200 ? 0.45 * k : 100.0 + 0.01 * (k - 200);
        control_law_output out;
        CHECK(handle(&n, &r, feedback(speed, counter)) == NODE_NOT_BENCH_CONTROL);
        out = control_law_update(&twin, n.speed_ref_rad_s,
                                 hil_bench_feedback_speed_decode(hil_bench_feedback_speed_encode(speed)));
        CHECK(r.count == 2);
        t = telemetry_at(&r, 0);
        c = command_at(&r, 1);
        CHECK(t.counter_echo == counter && c.counter_echo == counter);
        CHECK(c.controller_state == RUNNING);
        CHECK(c.torque_ref == hil_bench_command_torque_ref_encode(out.output));
        CHECK(t.integrator == hil_bench_controller_telemetry_integrator_encode(out.integrator));
        CHECK(t.unsaturated_output == hil_bench_controller_telemetry_unsaturated_output_encode(out.unsaturated_output));
        CHECK(t.saturated == (out.saturated ? 1 : 0));
        CHECK(t.strategy == strategy_id);
        if (k == 0) {
            /* e = 100 rad/s on the first sample (the pre-filter sits at the reference): +e_sat */
            CHECK_NEAR(hil_bench_command_torque_ref_decode(c.torque_ref), 1.6, 1e-12);
            CHECK(c.torque_ref == 160000);
            CHECK(t.saturated == 1 && t.integrator == 0);
            CHECK_NEAR(hil_bench_controller_telemetry_unsaturated_output_decode(t.unsaturated_output), 39.3, 1e-4);
        }
    }
    CHECK(hil_bench_command_torque_ref_decode(c.torque_ref) < 1.6); /* came out of saturation */

    /* RESET: IDLE, acknowledged; the integrator cleared; feedback answered with zero torque. */
    CHECK(handle(&n, &r, bench_control(RESET, 0, 43)) == RESET);
    c = command_at(&r, 0);
    CHECK(r.count == 1 && c.torque_ref == 0 && c.controller_state == IDLE && c.counter_echo == 43);
    CHECK(law.integrator == 0.0);
    CHECK(handle(&n, &r, feedback(50.0, 9)) == NODE_NOT_BENCH_CONTROL);
    c = command_at(&r, 0);
    CHECK(r.count == 1 && c.torque_ref == 0 && c.controller_state == IDLE && c.counter_echo == 9);

    /* START again, then STOP: IDLE, acknowledged, returned to the caller (--exit-on-stop). */
    CHECK(handle(&n, &r, bench_control(START, 100, 44)) == START);
    CHECK(handle(&n, &r, bench_control(STOP, 0, 45)) == STOP);
    c = command_at(&r, 0);
    CHECK(r.count == 1 && c.torque_ref == 0 && c.controller_state == IDLE && c.counter_echo == 45);
    CHECK(handle(&n, &r, feedback(50.0, 10)) == NODE_NOT_BENCH_CONTROL);
    c = command_at(&r, 0);
    CHECK(r.count == 1 && c.torque_ref == 0 && c.controller_state == IDLE);

    /* BenchCommand NONE: state unchanged, acknowledged all the same. */
    CHECK(handle(&n, &r, bench_control(START, 100, 46)) == START);
    CHECK(handle(&n, &r, bench_control(HIL_BENCH_BENCH_CONTROL_BENCH_COMMAND_NONE_CHOICE, 0, 47)) == 0);
    c = command_at(&r, 0);
    CHECK(r.count == 1 && c.controller_state == RUNNING && c.counter_echo == 47);
}

/* Out-of-range values saturate on the wire instead of wrapping, as the bench's codec does. */
static void test_clipping(void)
{
    control_law law = make_law(CONTROL_LAW_TRACKING);
    recorder r = {{{0}}, 0, 0};
    node n;
    struct hil_bench_controller_telemetry_t t;

    node_init(&n, &law, 100, record, &r);
    handle(&n, &r, speed_reference(8000.0, 0));
    handle(&n, &r, bench_control(START, 100, 0));
    handle(&n, &r, feedback(-8000.0, 0)); /* u = 0.393 * 16000 = 6288 N.m > 838.8607 */
    t = telemetry_at(&r, 0);
    CHECK(t.unsaturated_output == 8388607); /* the 24-bit maximum, not a wrapped negative value */
    CHECK(command_at(&r, 1).torque_ref == 160000);
    handle(&n, &r, speed_reference(-8000.0, 1));
    handle(&n, &r, bench_control(START, 100, 1));
    handle(&n, &r, feedback(8000.0, 1));
    CHECK(telemetry_at(&r, 0).unsaturated_output == -8388608);
    CHECK(command_at(&r, 1).torque_ref == -160000);

    /* the clip ranges are the DBC's, as the generated code knows them */
    CHECK(hil_bench_command_torque_ref_is_in_phys_range(NODE_TORQUE_REF_RANGE[0]));
    CHECK(hil_bench_command_torque_ref_is_in_phys_range(NODE_TORQUE_REF_RANGE[1]));
    CHECK(!hil_bench_command_torque_ref_is_in_phys_range(nextafter(NODE_TORQUE_REF_RANGE[0], -INFINITY)));
    CHECK(!hil_bench_command_torque_ref_is_in_phys_range(nextafter(NODE_TORQUE_REF_RANGE[1], INFINITY)));
    CHECK(hil_bench_controller_telemetry_integrator_is_in_phys_range(NODE_TELEMETRY_RANGE[0]));
    CHECK(hil_bench_controller_telemetry_integrator_is_in_phys_range(NODE_TELEMETRY_RANGE[1]));
    CHECK(!hil_bench_controller_telemetry_integrator_is_in_phys_range(nextafter(NODE_TELEMETRY_RANGE[0], -INFINITY)));
    CHECK(!hil_bench_controller_telemetry_integrator_is_in_phys_range(nextafter(NODE_TELEMETRY_RANGE[1], INFINITY)));
    CHECK(hil_bench_controller_telemetry_unsaturated_output_is_in_phys_range(NODE_TELEMETRY_RANGE[0]));
    CHECK(hil_bench_controller_telemetry_unsaturated_output_is_in_phys_range(NODE_TELEMETRY_RANGE[1]));
    CHECK(!hil_bench_controller_telemetry_unsaturated_output_is_in_phys_range(
        nextafter(NODE_TELEMETRY_RANGE[1], INFINITY)));
}

/* Frames that are not ours, or not 8-byte standard data frames, change nothing and get no answer. */
static void test_ignored_frames(void)
{
    control_law law = make_law(CONTROL_LAW_CONDITIONED);
    recorder r = {{{0}}, 0, 0};
    node n;
    struct can_frame f;
    static const uint8_t zeros[8] = {0};

    node_init(&n, &law, 100, record, &r);
    CHECK(handle(&n, &r, frame_of(HIL_BENCH_PLANT_STATUS_FRAME_ID, zeros)) == NODE_NOT_BENCH_CONTROL);
    CHECK(handle(&n, &r, frame_of(HIL_BENCH_PHASE_CURRENTS_FRAME_ID, zeros)) == NODE_NOT_BENCH_CONTROL);
    CHECK(r.count == 0 && n.ignored == 0);
    f = bench_control(START, 100, 1);
    f.can_dlc = 7;
    CHECK(handle(&n, &r, f) == NODE_NOT_BENCH_CONTROL);
    f = feedback(0.0, 1);
    f.can_id |= CAN_EFF_FLAG; /* extended id 0x100 is another frame */
    CHECK(handle(&n, &r, f) == NODE_NOT_BENCH_CONTROL);
    f = feedback(0.0, 1);
    f.can_id |= CAN_RTR_FLAG;
    CHECK(handle(&n, &r, f) == NODE_NOT_BENCH_CONTROL);
    CHECK(r.count == 0 && n.ignored == 3 && n.state == IDLE);

    /* a failing send is counted, and the node goes on */
    r.fail = 1;
    CHECK(handle(&n, &r, bench_control(START, 100, 2)) == START);
    CHECK(n.send_errors == 1 && n.state == RUNNING);
}

/* The CRC is the bench's (the frames of vectors.h, encoded by its codec); a frame whose CRC is wrong, and a
 * repeated Feedback Counter or SpeedReference Sequence, are dropped and counted. */
static void test_e2e(void)
{
    static const uint8_t check[] = "123456789";
    control_law law = make_law(CONTROL_LAW_CONDITIONED);
    recorder r = {{{0}}, 0, 0};
    node n;
    struct can_frame f;
    struct hil_bench_command_t packed;
    uint8_t data[8];
    size_t i;

    CHECK(e2e_crc8(check, 9) == 0x4B); /* CRC-8/SAE-J1850's check value */
    for (i = 0; i < sizeof E2E_VECTORS / sizeof E2E_VECTORS[0]; i++) {
        CHECK(e2e_intact(E2E_VECTORS[i].frame_id, E2E_VECTORS[i].data));
        memcpy(data, E2E_VECTORS[i].data, 8);
        data[0] ^= 0x01;
        CHECK(!e2e_intact(E2E_VECTORS[i].frame_id, data));            /* one bit flipped */
        CHECK(!e2e_intact(E2E_VECTORS[i].frame_id ^ 0x1, E2E_VECTORS[i].data)); /* another id */
    }
    /* the generated code puts the DBC's Crc signal in byte E2E_CRC_BYTE */
    hil_bench_command_init(&packed);
    packed.crc = 0xA5;
    memset(data, 0, sizeof data);
    hil_bench_command_pack(data, &packed, sizeof data);
    CHECK(data[E2E_CRC_BYTE] == 0xA5);

    node_init(&n, &law, 100, record, &r);
    CHECK(handle(&n, &r, bench_control(START, 100, 1)) == START && n.state == RUNNING);
    f = feedback(10.0, 5);
    f.data[E2E_CRC_BYTE] ^= 0xFF;
    CHECK(handle(&n, &r, f) == NODE_NOT_BENCH_CONTROL && r.count == 0 && n.crc_errors == 1);
    f = bench_control(STOP, 0, 2);
    f.data[0] ^= 0x10; /* a bit of ControlPeriod: the CRC no longer matches */
    CHECK(handle(&n, &r, f) == NODE_NOT_BENCH_CONTROL && n.crc_errors == 2 && n.state == RUNNING);
    CHECK(handle(&n, &r, feedback(10.0, 5)) == NODE_NOT_BENCH_CONTROL && r.count == 2);
    CHECK(handle(&n, &r, feedback(10.0, 5)) == NODE_NOT_BENCH_CONTROL && r.count == 0 && n.repeated == 1);
    CHECK(handle(&n, &r, feedback(10.0, 6)) == NODE_NOT_BENCH_CONTROL && r.count == 2);
    CHECK(handle(&n, &r, speed_reference(50.0, 9)) == NODE_NOT_BENCH_CONTROL && n.speed_ref_rad_s == 50.0);
    CHECK(handle(&n, &r, speed_reference(70.0, 9)) == NODE_NOT_BENCH_CONTROL && n.speed_ref_rad_s == 50.0);
    CHECK(n.repeated == 2);
    /* START clears the counter: the bench starts its run at Counter 0 again */
    CHECK(handle(&n, &r, bench_control(START, 100, 3)) == START);
    CHECK(handle(&n, &r, feedback(10.0, 6)) == NODE_NOT_BENCH_CONTROL && r.count == 2 && n.repeated == 2);
}

/* One frame at now_us: node_handle, then node_tick as main.c's loop does. */
static int handle_at(node *n, recorder *r, struct can_frame f, uint64_t now_us)
{
    int command = handle(n, r, f);
    CHECK(node_tick(n, now_us) == 0);
    return command;
}

/* The feedback watchdog: feedback stops for more than the timeout -> one Command of zero torque in FAULT
 * echoing the last Counter; every Feedback then answered so, until START; RESET clears it too; none when
 * not RUNNING, none with a timeout of 0; with no Feedback since START there is nothing to echo. */
static void test_watchdog(void)
{
    control_law law = make_law(CONTROL_LAW_CONDITIONED), twin_law = make_law(CONTROL_LAW_CONDITIONED);
    recorder r = {{{0}}, 0, 0}, twin_r = {{{0}}, 0, 0};
    node n, twin;
    struct hil_bench_command_t c;
    uint64_t t = 1000000;
    int k;

    node_init(&n, &law, 100, record, &r);
    node_init(&twin, &twin_law, 100, record, &twin_r); /* no watchdog: the reference for a restart */
    n.feedback_timeout_us = 1000;
    handle_at(&n, &r, speed_reference(100.0, 0), t);
    CHECK(handle_at(&n, &r, bench_control(START, 100, 1), t) == START && n.state == RUNNING);
    for (k = 0; k < 5; k++) {
        t += 100;
        handle_at(&n, &r, feedback(10.0 * k, (uint8_t)k), t);
        CHECK(r.count == 2 && command_at(&r, 1).controller_state == RUNNING && command_at(&r, 1).torque_ref != 0);
    }
    r.count = 0;
    CHECK(node_tick(&n, t + 1000) == 0 && r.count == 0); /* the timeout itself is not more than it */
    CHECK(node_tick(&n, t + 1001) == 1);
    c = command_at(&r, 0);
    CHECK(r.count == 1 && c.torque_ref == 0 && c.controller_state == FAULT && c.counter_echo == 4);
    CHECK(n.state == FAULT && n.feedback_timeouts == 1 && n.first_timeout_us == 500 + 1001);
    r.count = 0;
    CHECK(node_tick(&n, t + 1000000) == 0 && r.count == 0); /* latched: one report */
    t += 1000000;
    for (k = 5; k < 8; k++) {
        handle_at(&n, &r, feedback(10.0 * k, (uint8_t)k), t);
        c = command_at(&r, 0);
        CHECK(r.count == 1 && c.torque_ref == 0 && c.controller_state == FAULT && c.counter_echo == k);
    }

    /* START: RUNNING again, frame for frame as a node that never timed out */
    handle(&twin, &twin_r, speed_reference(100.0, 0));
    CHECK(handle_at(&n, &r, bench_control(START, 100, 2), t) == START && n.state == RUNNING);
    handle(&twin, &twin_r, bench_control(START, 100, 2));
    CHECK(r.count == 1 && twin_r.count == 1 && memcmp(r.frames[0].data, twin_r.frames[0].data, 8) == 0);
    for (k = 0; k < 3; k++) {
        t += 100;
        handle_at(&n, &r, feedback(10.0 * k, (uint8_t)k), t);
        handle(&twin, &twin_r, feedback(10.0 * k, (uint8_t)k));
        CHECK(r.count == 2 && twin_r.count == 2);
        CHECK(memcmp(r.frames[0].data, twin_r.frames[0].data, 8) == 0);
        CHECK(memcmp(r.frames[1].data, twin_r.frames[1].data, 8) == 0);
    }

    /* RESET clears it, and nothing trips when not RUNNING */
    r.count = 0;
    CHECK(node_tick(&n, t + 2000) == 1 && n.feedback_timeouts == 2 && n.first_timeout_us == 500 + 1001);
    CHECK(handle_at(&n, &r, bench_control(RESET, 0, 3), t + 2000) == RESET && n.state == IDLE);
    r.count = 0;
    CHECK(node_tick(&n, t + 100000) == 0 && r.count == 0);

    /* START and no Feedback at all: FAULT with nothing to echo; the first Feedback gets zero in FAULT */
    t += 100000;
    handle_at(&n, &r, bench_control(START, 100, 4), t);
    r.count = 0;
    CHECK(node_tick(&n, t + 1001) == 1 && r.count == 0 && n.state == FAULT);
    handle_at(&n, &r, feedback(1.0, 0), t + 1002);
    c = command_at(&r, 0);
    CHECK(r.count == 1 && c.torque_ref == 0 && c.controller_state == FAULT && c.counter_echo == 0);

    /* a timeout of 0: no watchdog */
    n.feedback_timeout_us = 0;
    handle_at(&n, &r, bench_control(START, 100, 5), t + 2000);
    CHECK(node_tick(&n, t + 1000000000u) == 0 && n.state == RUNNING);
}

int main(void)
{
    /* the DBC's strategy ids are the Python classes' telemetry_id (strategies.py) */
    CHECK(HIL_BENCH_CONTROLLER_TELEMETRY_STRATEGY_CONDITIONED_CHOICE == 3);
    CHECK(HIL_BENCH_CONTROLLER_TELEMETRY_STRATEGY_TRACKING_CHOICE == 4);
    test_session(CONTROL_LAW_CONDITIONED, HIL_BENCH_CONTROLLER_TELEMETRY_STRATEGY_CONDITIONED_CHOICE);
    test_session(CONTROL_LAW_TRACKING, HIL_BENCH_CONTROLLER_TELEMETRY_STRATEGY_TRACKING_CHOICE);
    test_clipping();
    test_ignored_frames();
    test_e2e();
    test_watchdog();
    return CHECK_EXIT("test_node");
}
