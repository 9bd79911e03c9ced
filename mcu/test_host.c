/* Host-gcc unit tests of the portable firmware modules: CRC, link vectors (proto/vectors.txt), conveyor timing. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "conveyor.h"
#include "crc16.h"
#include "hal.h"
#include "link.h"

uint8_t host_out[6];
uint8_t host_gate[2] = {1, 1};
uint16_t host_encoder;
static uint8_t tx[4096];
static size_t tx_len;
static int failures;

void host_uart_tx(uint8_t b)
{
    if (tx_len < sizeof(tx))
        tx[tx_len++] = b;
}

#define CHECK(cond, ...) do { if (!(cond)) { failures++; printf("FAIL %s:%d: ", __FILE__, __LINE__); \
        printf(__VA_ARGS__); printf("\n"); } } while (0)

static void reset_all(void)
{
    memset(host_out, 0, sizeof(host_out));
    host_gate[0] = host_gate[1] = 1;
    host_encoder = 0;
    conv_init();
    link_init();
    tx_len = 0;
}

static size_t unhex(const char *s, uint8_t *out, size_t cap)
{
    size_t n = 0;
    if (strcmp(s, "-") == 0)
        return 0;
    while (s[0] && s[1] && n < cap) {
        unsigned v;
        sscanf(s, "%2x", &v);
        out[n++] = (uint8_t)v;
        s += 2;
    }
    return n;
}

/* Drain everything the link wants to send right now. */
static void poll_all(void)
{
    int i;
    for (i = 0; i < 64; i++)
        link_poll();
}

static void test_crc(void)
{
    const char *s = "123456789";
    uint16_t crc = CRC16_INIT;
    while (*s)
        crc = crc16_update(crc, (uint8_t)*s++);
    CHECK(crc == 0x29B1, "CRC-16/CCITT-FALSE check value: got 0x%04X, want 0x29B1", crc);
}

static void test_vectors(const char *path)
{
    FILE *f = fopen(path, "r");
    char line[2048], kind[32], name[64], cmd[512], reply[1024];
    int ce, fe, n = 0;
    CHECK(f != NULL, "cannot open %s", path);
    if (!f)
        return;
    reset_all();
    poll_all();                     /* the BOOT event goes out first */
    tx_len = 0;
    while (fgets(line, sizeof(line), f)) {
        uint8_t in[256], want[1024];
        size_t nin, nwant, i;
        uint8_t crc0, fr0;
        if (sscanf(line, "%31s", kind) != 1 || strcmp(kind, "exchange") != 0)
            continue;
        if (sscanf(line, "%31s %63s %511s %1023s %d %d", kind, name, cmd, reply, &ce, &fe) != 6) {
            CHECK(0, "malformed vector line: %s", line);
            continue;
        }
        nin = unhex(cmd, in, sizeof(in));
        nwant = unhex(reply, want, sizeof(want));
        crc0 = link_crc_errors;
        fr0 = link_framing_errors;
        tx_len = 0;
        for (i = 0; i < nin; i++) {
            link_rx_byte(in[i]);
            link_poll();            /* the main loop runs between bytes */
        }
        poll_all();
        CHECK(tx_len == nwant && memcmp(tx, want, nwant) == 0, "vector %s: reply differs (%zu bytes, want %zu)",
              name, tx_len, nwant);
        CHECK((uint8_t)(link_crc_errors - crc0) == ce, "vector %s: crc errors +%d, want +%d", name,
              (uint8_t)(link_crc_errors - crc0), ce);
        CHECK((uint8_t)(link_framing_errors - fr0) == fe, "vector %s: framing errors +%d, want +%d", name,
              (uint8_t)(link_framing_errors - fr0), fe);
        n++;
    }
    fclose(f);
    CHECK(n >= 10, "only %d exchange vectors in %s", n, path);
    printf("vectors: %d exchanges\n", n);
}

/* Advance the conveyor by `ticks` ticks with `per_tick` encoder counts each. */
static int trig_edges, rej_edges, cap_edges, cap_ticks_high;
static uint32_t trig_at[512], rej_at_count[16], cap_at_count[16];
static void run(int ticks, int per_tick)
{
    int t;
    for (t = 0; t < ticks; t++) {
        uint8_t trig0 = host_out[PIN_BIT_TRIG], rej0 = host_out[PIN_BIT_REJECT], cap0 = host_out[PIN_BIT_CAPTURE];
        host_encoder = (uint16_t)(host_encoder + per_tick);
        conv_tick();
        conv_poll();
        if (!trig0 && host_out[PIN_BIT_TRIG] && trig_edges < 512)
            trig_at[trig_edges++] = conv_count;
        if (!rej0 && host_out[PIN_BIT_REJECT] && rej_edges < 16)
            rej_at_count[rej_edges++] = conv_count;
        if (!cap0 && host_out[PIN_BIT_CAPTURE] && cap_edges < 16)
            cap_at_count[cap_edges++] = conv_count;
        if (host_out[PIN_BIT_CAPTURE])
            cap_ticks_high++;
    }
}

static void test_count_extension(void)
{
    reset_all();
    run(1000, 200);                 /* 200 000 counts: the 16-bit counter wraps three times */
    CHECK(conv_count == 200000UL, "32-bit count %lu, want 200000", (unsigned long)conv_count);
}

static void test_triggers(void)
{
    int i;
    reset_all();
    trig_edges = 0;
    conv_set_trigger(7);
    run(2000, 1);                   /* 1 count per tick: every trigger lands on its count */
    CHECK(trig_edges == 2000 / 7, "%d triggers in 2000 counts, want %d", trig_edges, 2000 / 7);
    for (i = 0; i < trig_edges; i++)
        CHECK(trig_at[i] == (uint32_t)(7 * (i + 1)), "trigger %d at count %lu, want %d", i + 1,
              (unsigned long)trig_at[i], 7 * (i + 1));
    CHECK(trig_k == trig_edges, "trigger counter %u, pulses %d", trig_k, trig_edges);
}

static void test_rejects(void)
{
    uint16_t targets[4] = {400, 150, 300, 151};
    int i, high = 0;
    reset_all();
    rej_edges = 0;
    for (i = 0; i < 4; i++)
        CHECK(conv_schedule_reject(targets[i]) == 0, "schedule %u refused", targets[i]);
    CHECK(conv_schedule_reject(500) == E_QUEUE_FULL, "a fifth pending reject must be refused");
    CHECK(conv_schedule_reject(0) == E_LATE, "a reject at the current count must be refused as late");
    for (i = 0; i < 600; i++) {
        run(1, 1);
        if (conv_count >= 150 && conv_count < 160)
            high += host_out[PIN_BIT_REJECT];
    }
    /* 150 and 151 are one count apart: the solenoid, out for 150, stays out a full pulse from 151 */
    CHECK(rej_edges == 3, "%d reject pulses, want 3 (150 and 151 in one)", rej_edges);
    CHECK(rej_edges > 0 && rej_at_count[0] == 150, "first reject at %lu, want 150", (unsigned long)rej_at_count[0]);
    CHECK(high == 10, "reject out for %d of the counts 150..159", high);
    CHECK(rej_edges > 1 && rej_at_count[1] == 300, "second pulse at %lu, want 300", (unsigned long)rej_at_count[1]);
    CHECK(rej_edges > 2 && rej_at_count[2] == 400, "third pulse at %lu, want 400", (unsigned long)rej_at_count[2]);
    CHECK(rej_fired == 4, "rej_fired %u, want 4", rej_fired);
    CHECK(sch_n == 0, "%u entries left in the schedule table", sch_n);
}

/* Gate A blocked for `len` ticks at 1 count per tick; returns the count of the blocked edge. */
static uint32_t pass_gate_a(int len)
{
    uint32_t blocked;
    host_gate[0] = 0;
    run(1, 1);
    blocked = conv_count;
    run(len - 1, 1);
    host_gate[0] = 1;
    return blocked;
}

/* the newest event of `kind`, or -1 */
static int newest_event(uint8_t kind)
{
    int k;
    for (k = 1; k <= EVENT_SLOTS; k++) {
        struct conv_event *e = &ev_ring[(uint8_t)(ev_head - k) & (EVENT_SLOTS - 1)];
        if (e->kind == kind)
            return (int)e->count;
    }
    return -1;
}

static void test_capture(void)
{
    uint32_t b, want;
    int ev;
    /* off by default: a part passes, no capture */
    reset_all();
    cap_edges = 0;
    run(20, 1);
    pass_gate_a(41);
    run(300, 1);
    CHECK(cap_edges == 0, "%d captures with the colour head off", cap_edges);

    /* one part, 41 counts long, head 100 counts past gate A: fires at its centre + 100 */
    reset_all();
    cap_edges = cap_ticks_high = 0;
    cap_dist = 100;
    run(20, 1);
    b = pass_gate_a(41);            /* blocked b .. b+40, cleared at b+41: centre b+20 */
    want = b + 20 + 100;
    run(300, 1);
    CHECK(cap_edges == 1, "%d capture pulses for one part", cap_edges);
    CHECK(cap_edges > 0 && cap_at_count[0] == want, "capture at %lu, want %lu", (unsigned long)cap_at_count[0],
          (unsigned long)want);
    ev = newest_event(EVK_CAPTURE);
    CHECK(ev == (int)(uint16_t)want, "CAPTURE event count %d, want %lu", ev, (unsigned long)want);
    /* exactly CAPTURE_PULSE_TICKS ticks (2.78 ms), timed by the tick */
    CHECK(cap_ticks_high == CAPTURE_PULSE_TICKS, "capture pulse %d ticks, want %d", cap_ticks_high, CAPTURE_PULSE_TICKS);
    CHECK(newest_event(EVK_GATE) == (int)(uint16_t)(b + 41), "gate A cleared at %d", newest_event(EVK_GATE));

    /* a reject due at the same count: both fire, one tick apart at most */
    reset_all();
    cap_edges = rej_edges = 0;
    cap_dist = 100;
    run(20, 1);
    b = pass_gate_a(30);            /* centre b+15 */
    want = b + 15 + 100;
    CHECK(conv_schedule_reject((uint16_t)want) == 0, "reject refused");
    run(300, 1);
    CHECK(cap_edges == 1 && rej_edges == 1, "%d captures, %d rejects", cap_edges, rej_edges);
    CHECK(cap_at_count[0] - want <= 1 && rej_at_count[0] - want <= 1, "capture at %lu, reject at %lu, want %lu",
          (unsigned long)cap_at_count[0], (unsigned long)rej_at_count[0], (unsigned long)want);

    /* the table full of rejects: the capture is missed, said by an event with the count it was due at */
    reset_all();
    cap_edges = 0;
    cap_dist = 100;
    run(20, 1);
    for (ev = 0; ev < SCHED_SLOTS; ev++)
        CHECK(conv_schedule_reject((uint16_t)(1000 + ev)) == 0, "reject %d refused", ev);
    b = pass_gate_a(41);
    run(10, 1);
    ev = newest_event(EVK_CAPTURE | EVK_CAPTURE_FULL);
    CHECK(ev == (int)(uint16_t)(b + 120), "CAPTURE_FULL event at %d, want %lu", ev, (unsigned long)(b + 120));
    run(300, 1);
    CHECK(cap_edges == 0, "%d captures from a full table", cap_edges);

    /* a part longer than twice the distance: its centre passed the head before it cleared the gate */
    reset_all();
    cap_edges = 0;
    cap_dist = 10;
    run(20, 1);
    b = pass_gate_a(41);
    run(10, 1);
    ev = newest_event(EVK_CAPTURE | EVK_CAPTURE_LATE);
    CHECK(ev == (int)(uint16_t)(b + 30), "CAPTURE_LATE event at %d, want %lu", ev, (unsigned long)(b + 30));
    run(100, 1);
    CHECK(cap_edges == 0, "%d captures for a late part", cap_edges);
}

static void test_gates(void)
{
    reset_all();
    poll_all();
    run(10, 1);
    host_gate[0] = 0;               /* blocked */
    run(1, 1);
    host_gate[0] = 1;               /* a bounce shorter than the debounce time */
    run(1, 1);
    host_gate[0] = 0;
    run(1, 1);
    {
        uint32_t edge_count = conv_count;   /* the level that will hold started here */
        uint8_t head = ev_head;
        run(20, 1);
        CHECK((uint8_t)(ev_head - head) == 1, "%d events for one debounced edge", (uint8_t)(ev_head - head));
        CHECK(ev_ring[head & 3].kind == (EVK_GATE | EVK_BLOCKED), "event kind 0x%02x", ev_ring[head & 3].kind);
        CHECK(ev_ring[head & 3].count == (uint16_t)edge_count, "edge count %u, want %lu",
              ev_ring[head & 3].count, (unsigned long)edge_count);
    }
    CHECK(!(conv_flags & CF_GATE_A), "gate A should read blocked");
}

static void test_safety(void)
{
    int ms;
    /* heartbeat: motor on, no frame -> off with FAULT_HEARTBEAT within HB_TIMEOUT_MS */
    reset_all();
    CHECK(conv_motor(CONV_MOTOR_ARG(1, 255)) == 0, "motor on refused");
    while (conv_ms < 600 && (conv_flags & CF_MOTOR_ON))
        run(1, 1);
    ms = (int)conv_ms;
    CHECK(!(conv_flags & CF_MOTOR_ON), "motor still on after 600 ms without a frame");
    CHECK(ms <= 450, "motor stopped after %d ms, want <= 450", ms);
    CHECK(CONV_FAULTS() & (1 << (FAULT_HEARTBEAT - 1)), "heartbeat fault not latched (0x%02x)", CONV_FAULTS());
    CHECK(conv_motor(CONV_MOTOR_ARG(1, 255)) == E_FAULT_LATCHED, "motor on must be refused with a fault latched");

    /* jam: motor driven, encoder still -> off with FAULT_JAM */
    reset_all();
    CHECK(conv_motor(CONV_MOTOR_ARG(1, 40)) == 0, "motor on refused");
    for (ms = 0; ms < 2000 && (conv_flags & CF_MOTOR_ON); ms++) {
        conv_hb = 0;                /* heartbeat present */
        run(2, ms < 500 ? 1 : 0);   /* moving, then jammed at 500 ms */
    }
    CHECK(!(conv_flags & CF_MOTOR_ON), "jammed motor still on");
    CHECK(CONV_FAULTS() == (1 << (FAULT_JAM - 1)), "faults 0x%02x, want the jam bit", CONV_FAULTS());

    /* soft start: duty rises one step per RAMP_MS_PER_STEP ms */
    reset_all();
    conv_motor(CONV_MOTOR_ARG(1, 100));
    for (ms = 0; ms < 200; ms++) {
        conv_hb = 0;
        run(2, 1);
    }
    CHECK(conv_duty_now > 0 && conv_duty_now < 100, "duty after ~220 ms of ramp: %u", conv_duty_now);
}

int main(int argc, char **argv)
{
    test_crc();
    test_vectors(argc > 1 ? argv[1] : "../proto/vectors.txt");
    test_count_extension();
    test_triggers();
    test_rejects();
    test_capture();
    test_gates();
    test_safety();
    if (failures) {
        printf("%d check(s) failed\n", failures);
        return 1;
    }
    printf("mcu host tests passed\n");
    return 0;
}
