/* Conveyor logic: the tick interrupt (counts, PWM, trigger, scheduled pulses, gate sampling) and the 1 ms main-loop step. */
#ifndef CONVEYOR_H
#define CONVEYOR_H

#include <stdint.h>
#include "stripeline_proto.h"
#include "sched.h"
#include "hal.h"

/* Where the encoder count and the uptime start at power-on: 0, except in the soak's build (`make -C mcu
 * wrap`), which starts them a few seconds before their u32 wraps so that a run crosses both. The uptime's
 * start is a multiple of 256 ms (the 1 ms steps key on its low byte). */
#ifndef CONV_START_COUNT
#define CONV_START_COUNT 0UL
#endif
#ifndef CONV_START_MS
#define CONV_START_MS 0UL
#endif

/* One stored event (ring of EVENT_SLOTS, indexed by seq & (EVENT_SLOTS-1)). */
struct conv_event {
    uint8_t kind;
    uint16_t count;     /* low 16 bits; the sender restores the rest from the current count */
    uint16_t ms;        /* low 16 bits of the uptime at the edge */
};

/* encoder count, 32 bits; w[0] is the Timer0 hardware counter's value (little-endian) */
union conv_count_u {
    uint32_t l;
    uint16_t w[2];
};

/* State shared between the tick interrupt and the main loop. Multi-byte values must
 * be read inside CRITICAL_BEGIN/END (the 8051 reads them one byte at a time). */
extern volatile union conv_count_u conv_cnt;
#define conv_count (conv_cnt.l)
extern volatile uint32_t conv_ms;      /* uptime in ms */
/* latched faults, one bit each (RAM: no byte of their own); STATUS.faults = bit (code - 1) */
extern FLAG conv_fault_hb, conv_fault_jam;
#define CONV_FAULTS() ((uint8_t)((conv_fault_hb ? 1u << (FAULT_HEARTBEAT - 1) : 0) | \
                                 (conv_fault_jam ? 1u << (FAULT_JAM - 1) : 0)))
#define CONV_FAULTED() (conv_fault_hb || conv_fault_jam)
#define CONV_CLEAR_FAULTS() do { conv_fault_hb = 0; conv_fault_jam = 0; } while (0)
extern volatile uint8_t conv_duty_target, conv_duty_now;
extern volatile uint16_t conv_speed_window; /* encoder counts in the last SPEED_WINDOW_MS */
extern volatile uint16_t trig_n, trig_k;
extern volatile uint16_t trig_left;  /* counts until the next trigger */
extern volatile uint8_t rej_fired;  /* reject pulses fired (wraps) */
extern uint16_t cap_dist;            /* gate A to colour head, counts; 0 = off (main loop only) */
extern volatile uint8_t ev_head;       /* seq of the next event to be stored */
extern volatile uint8_t conv_hb;       /* 2-ms units since the last valid frame (saturates) */
extern struct conv_event ev_ring[EVENT_SLOTS];

extern volatile uint8_t conv_flags;
#define CF_TELEMETRY 0x01 /* set by conv_poll every TELEMETRY_MS, cleared by the link */
#define CF_MOTOR_ON 0x02
#define CF_GATE_A 0x04   /* debounced level, 1 = clear */
#define CF_GATE_B 0x08
#define CF_TRIG_PULSE 0x10
#define CF_JAM_ARMED 0x20
#define CF_RAW_A 0x40    /* gate level at the last tick (= CF_GATE_A << 4) */
#define CF_RAW_B 0x80    /* (= CF_GATE_B << 4) */

void conv_init(void);
/* The tick, TICK_HZ; on the 8051 it is the Timer1 interrupt itself and calls nothing,
 * so it saves only the registers it uses. */
#ifdef __SDCC_mcs51
void conv_tick(void) __interrupt(3);
#else
void conv_tick(void);
#endif
void conv_poll(void);                       /* main loop: runs the 1 ms steps that are due */

/* main-loop API; return 0 or a NAK error code */
/* on_duty: MOTOR's payload as a u16, on | duty << 8 (one argument: no RAM for a second) */
uint8_t conv_motor(uint16_t on_duty);
#define CONV_MOTOR_ARG(on, duty) ((uint16_t)((on) | ((uint16_t)(duty) << 8)))
void conv_set_trigger(uint16_t n);
/* c: the low 16 bits of the target (the link checked it is ahead and in range); see sched.h */
#define conv_schedule_reject(c_low16) sched_add((c_low16), SCHED_REJECT)

#endif
