/* Conveyor logic: a lean 1800 Hz tick interrupt and a 1 ms main-loop step (soft start, debounce, events, safety). */
#include "conveyor.h"
#include "hal.h"
#include "sched.h"

volatile union conv_count_u conv_cnt;
volatile uint32_t conv_ms;
FLAG conv_fault_hb, conv_fault_jam;
volatile uint8_t conv_duty_target, conv_duty_now;
volatile uint16_t conv_speed_window;
volatile uint16_t trig_n, trig_k;
volatile uint16_t trig_left;
volatile uint8_t rej_fired;
uint16_t cap_dist;
volatile uint8_t ev_head;
volatile uint8_t conv_hb;
volatile uint8_t conv_flags;
struct conv_event ev_ring[EVENT_SLOTS];
uint16_t sch_at[SCHED_SLOTS];   /* the schedule table (sched.h; here for the linker, see sched.c) */
volatile uint8_t sch_n;
volatile uint8_t sch_cap;

/* RAM is the scarce resource (128 B with the stack), hence the narrow fields. */
/* What is left of the pulses, in one byte: the reject's ms (low 5 bits, counted down by the 1 ms
 * steps) and the capture's ticks (high 3 bits, counted down by the tick itself: the main loop can be
 * ~10 ms late while it sends, which a solenoid does not mind and a flash does) */
static volatile uint8_t pulse_left;
#define PULSE_REJECT 0x1F
#define PULSE_CAPTURE 0xE0
#define PULSE_CAPTURE_TICK 0x20
static uint16_t cap_blocked;    /* low 16 bits of the count at gate A's last blocked edge */
static uint8_t cap_fired8;      /* low byte of the count at the capture pulse, for its event (the tick pushes none) */
static FLAG cap_done;           /* set by the tick with cap_fired8, cleared when the event is stored */
static uint16_t spd_start;      /* low 16 bits of the count at the window start */
static uint8_t ms_acc;          /* 5/9 ms per tick, accumulated */
static uint8_t ms_seen;         /* low byte of the last ms conv_poll handled */
static volatile uint8_t gate_c8[2]; /* low byte of the count at a gate's last level change */
static volatile uint8_t gate_n[2];  /* ticks since that change (saturates at 255) */

#define GATE_MS_BACK ((DEBOUNCE_TICKS * 5) / 9)

/* Store an event with the low 16 bits of its encoder count (the sender restores the rest). */
static void ev_push(uint8_t kind, uint16_t count_lo)
{
    uint8_t i = ev_head & (EVENT_SLOTS - 1);
    ev_ring[i].count = count_lo;
    CRITICAL_BEGIN();
    ev_ring[i].ms = (uint16_t)conv_ms;
    CRITICAL_END();
    ev_ring[i].kind = kind;
    if ((kind & 0xF0) == EVK_GATE)
        ev_ring[i].ms -= GATE_MS_BACK;
    ev_head++;
}

static void motor_stop(void)
{
    CRITICAL_BEGIN();
    conv_flags &= ~CF_MOTOR_ON;
    conv_duty_now = 0;
    HAL_MOTOR_EN(0);
    HAL_PWM(0);
    CRITICAL_END();
}

/* Latch a fault: the motor stops and the edge hears about it once, by event. */
static void fault(uint8_t code)
{
    uint16_t lo;
    motor_stop();
    if (code == FAULT_HEARTBEAT)
        conv_fault_hb = 1;
    else
        conv_fault_jam = 1;
    CRITICAL_BEGIN();
    lo = conv_cnt.w[0];
    CRITICAL_END();
    ev_push(EVK_FAULT | code, lo);
}

void conv_init(void)
{
    conv_count = CONV_START_COUNT;
    conv_ms = CONV_START_MS;
    CONV_CLEAR_FAULTS();
    conv_duty_target = 0;
    conv_speed_window = 0;
    trig_n = trig_k = 0;
    trig_left = 0;
    rej_fired = 0;
    pulse_left = 0;
    cap_dist = 0;
    cap_done = 0;
    sched_init();
    ev_head = 0;
    conv_hb = 0;
    spd_start = 0;
    ms_acc = 0;
    ms_seen = 0;
    gate_n[0] = gate_n[1] = 255;
    conv_flags = CF_GATE_A | CF_GATE_B | CF_RAW_A | CF_RAW_B;
    motor_stop();
    HAL_TRIG(0);
    HAL_REJECT(0);
    HAL_CAPTURE(0);
    HAL_LED(0);
    ev_push(EVK_BOOT, 0);
}

/* A gate's raw level: remember the count at every change; conv_poll debounces. */
#define GATE_SAMPLE(i_, level_, raw_bit_) do { \
        flip = conv_flags & (raw_bit_); \
        if (level_) \
            flip ^= (raw_bit_); \
        if (flip) { \
            conv_flags ^= (raw_bit_); \
            gate_c8[i_] = (uint8_t)now; \
            gate_n[i_] = 0; \
        } else if (gate_n[i_] != 255) { \
            gate_n[i_]++; \
        } \
    } while (0)

#ifdef __SDCC_mcs51
void conv_tick(void) __interrupt(3)
#else
void conv_tick(void)
#endif
{
    uint16_t now;
    uint8_t flip;

    HAL_TICK_RELOAD();

    /* The hardware counter is the low 16 bits of the count; a wrap since the last tick
     * carries into the high half (the tick runs far more often than 65536 counts). */
    HAL_ENCODER_READ(now);
    if (now < conv_cnt.w[0])
        conv_cnt.w[1]++;
    trig_left -= now - conv_cnt.w[0];
    conv_cnt.w[0] = now;

    /* camera trigger: one tick wide, and at least one tick low between pulses */
    if (conv_flags & CF_TRIG_PULSE) {
        conv_flags &= ~CF_TRIG_PULSE;
        HAL_TRIG(0);
    } else if (trig_n && (int16_t)trig_left <= 0) {
        HAL_TRIG(1);
        conv_flags |= CF_TRIG_PULSE;
        trig_k++;
        trig_left += trig_n;
    }

    /* the colour capture's pulse: exactly CAPTURE_PULSE_TICKS ticks */
    if (pulse_left & PULSE_CAPTURE) {
        pulse_left -= PULSE_CAPTURE_TICK;
        if (!(pulse_left & PULSE_CAPTURE))
            HAL_CAPTURE(0);
    }

    /* reject or colour capture: the earliest entry of the schedule table, when due; conv_poll
     * ends the reject's pulse. A reject due while the solenoid is still out keeps it out for another
     * full pulse from its own count (so the table's head never waits on a pulse). */
    if (SCHED_DUE(now)) {
        if (SCHED_HEAD_IS_CAPTURE()) {
            HAL_CAPTURE(1);
            pulse_left = (pulse_left & PULSE_REJECT) | (CAPTURE_PULSE_TICKS * PULSE_CAPTURE_TICK);
            cap_fired8 = (uint8_t)now;
            cap_done = 1;
        } else {
            HAL_REJECT(1);
            pulse_left = (pulse_left & PULSE_CAPTURE) | REJECT_PULSE_MS;
            rej_fired++;
        }
        SCHED_POP();
    }

    GATE_SAMPLE(0, HAL_GATE_A(), CF_RAW_A);
    GATE_SAMPLE(1, HAL_GATE_B(), CF_RAW_B);

    /* 1800 ticks/s -> 1000 ms/s exactly: 5 ms per 9 ticks */
    ms_acc += 5;
    if (ms_acc >= 9) {
        ms_acc -= 9;
        conv_ms++;
        /* the speed window closes here, in the interrupt: the main loop may be late */
        if ((uint8_t)conv_ms == 0) {
            conv_speed_window = now - spd_start;
            spd_start = now;
        }
    }

    /* software PWM at 200 Hz: ms_acc runs through all of 0..8 once every 9 ticks (in
     * the order 5k mod 9), so it doubles as a dithered 9-step PWM phase */
    if (conv_flags & CF_MOTOR_ON)
        HAL_PWM(conv_duty_now > (uint8_t)(ms_acc * 28));
}

/* The low 16 bits of the count whose low byte was c8 (at most 255 counts ago), with the tick
 * held off. A function of its own: inline, it left conv_poll short of registers (4 B of spills). */
static uint16_t count_at(uint8_t c8)
{
    uint16_t now = conv_cnt.w[0];
    /* (a byte of its own: SDCC 4.2 kept the borrow of `(uint8_t)(x - y)` written inline here) */
    uint8_t back = (uint8_t)now;
    back -= c8;
    return now - back;
}

/* Debounce (a macro, in conv_poll: a function here would cost RAM for its arguments):
 * a level that has held DEBOUNCE_TICKS ticks and differs from the debounced one is an
 * edge, reported with the count of its first tick. */
#define GATE_POLL(i_, raw_bit_, stable_bit_) do { \
        edge = 0; \
        CRITICAL_BEGIN(); \
        /* raw and stable levels differ (raw bit = stable bit << 4) */ \
        if ((((conv_flags >> 4) ^ conv_flags) & (stable_bit_)) && gate_n[i_] >= DEBOUNCE_TICKS) { \
            conv_flags ^= (stable_bit_); \
            lo = count_at(gate_c8[i_]); \
            edge = 1; \
        } \
        CRITICAL_END(); \
        if (edge) \
            ev_push((conv_flags & (stable_bit_)) ? EVK_GATE | (i_) : EVK_GATE | EVK_BLOCKED | (i_), lo); \
    } while (0)

void conv_poll(void)
{
    uint8_t edge;
    uint16_t lo = 0;
    while (ms_seen != (uint8_t)conv_ms) {
        ms_seen++;
        GATE_POLL(0, CF_RAW_A, CF_GATE_A);
        /* colour head: a part's centre passed gate A at the midpoint of its blocked and cleared
         * counts and reaches the head cap_dist counts later */
        if (edge) {
            if (!(conv_flags & CF_GATE_A))
                cap_blocked = lo;
            else if (cap_dist) {
                lo = cap_blocked + ((uint16_t)(lo - cap_blocked) >> 1) + cap_dist;
                edge = sched_add(lo, SCHED_CAPTURE);
                if (edge)
                    ev_push(EVK_CAPTURE | (edge == E_LATE ? EVK_CAPTURE_LATE : EVK_CAPTURE_FULL), lo);
            }
        }
        GATE_POLL(1, CF_RAW_B, CF_GATE_B);

        if (conv_flags & CF_MOTOR_ON) {
            /* soft start: one duty step every RAMP_MS_PER_STEP ms up to the commanded duty */
            if ((ms_seen & (RAMP_MS_PER_STEP - 1)) == 0 && conv_duty_now < conv_duty_target)
                conv_duty_now++;
            if (conv_duty_now > conv_duty_target)
                conv_duty_now = conv_duty_target;
            /* heartbeat: no valid frame for HB_TIMEOUT_MS */
            if (conv_hb >= HB_TIMEOUT_MS / 2)
                fault(FAULT_HEARTBEAT);
        }
        if ((ms_seen & 1) == 0 && conv_hb != 0xFF)
            conv_hb++;

        /* the reject pulse's ms, with the tick held off (it may restart it, or count the capture's) */
        CRITICAL_BEGIN();
        edge = pulse_left;
        if (edge & PULSE_REJECT) {
            if ((--edge & PULSE_REJECT) == 0)
                HAL_REJECT(0);
            pulse_left = edge;
        }
        edge = cap_done;
        cap_done = 0;
        lo = count_at(cap_fired8);
        CRITICAL_END();
        if (edge)
            ev_push(EVK_CAPTURE, lo);

        if ((ms_seen & (TELEMETRY_MS - 1)) == 0)
            conv_flags |= CF_TELEMETRY;

        if (ms_seen == 0) {         /* SPEED_WINDOW_MS = 256; the tick closed the window */
            CRITICAL_BEGIN();
            lo = conv_speed_window;
            CRITICAL_END();
            /* jam: driven at the commanded duty for a whole window and not one count */
            if ((conv_flags & CF_MOTOR_ON) && conv_duty_now == conv_duty_target && conv_duty_target) {
                if ((conv_flags & CF_JAM_ARMED) && lo == 0)
                    fault(FAULT_JAM);
                else
                    conv_flags |= CF_JAM_ARMED;
            } else {
                conv_flags &= ~CF_JAM_ARMED;
            }
        }
    }
    /* LED: steady with a fault latched, else blinking at ~1 Hz */
    HAL_LED(CONV_FAULTED() || (ms_seen & 0x80));
}

uint8_t conv_motor(uint16_t on_duty)
{
    uint8_t duty = (uint8_t)(on_duty >> 8);
    if (!(uint8_t)on_duty) {
        motor_stop();
        return 0;
    }
    if (CONV_FAULTED())
        return E_FAULT_LATCHED;
    CRITICAL_BEGIN();
    conv_duty_target = duty;
    if (!(conv_flags & CF_MOTOR_ON)) {
        conv_duty_now = 0;          /* a fresh start ramps from standstill */
        conv_flags = (conv_flags | CF_MOTOR_ON) & ~CF_JAM_ARMED;
        HAL_MOTOR_EN(1);
    }
    CRITICAL_END();
    return 0;
}

void conv_set_trigger(uint16_t n)
{
    CRITICAL_BEGIN();
    trig_n = n;
    trig_k = 0;
    trig_left = n;
    CRITICAL_END();
}

