/* The schedule table: output pulses due at encoder counts, one sorted table shared by the reject and the colour head. */
#ifndef SCHED_H
#define SCHED_H

#include <stdint.h>
#include "stripeline_proto.h"

/*
 * Entries keep the low 16 bits of their count and are compared as signed 16-bit differences
 * from the current count, so each must be less than 32768 counts ahead when added (the link
 * refuses rejects beyond REJECT_MAX_AHEAD, the capture distance is at most CAPTURE_MAX).
 * Bit i of sch_cap says entry i is a capture (else a reject): one byte for both users, and
 * the table's slots go to whichever needs them (REJECT_SLOTS in HELLO_R is the table's size).
 * The tick pops the earliest entry when it is due (SCHED_DUE, SCHED_POP: macros, the tick
 * calls nothing); the main loop adds them.
 */
#define SCHED_SLOTS REJECT_SLOTS
#define SCHED_REJECT 0
#define SCHED_CAPTURE 1

extern uint16_t sch_at[SCHED_SLOTS];
extern volatile uint8_t sch_n;     /* entries pending */
extern volatile uint8_t sch_cap;   /* bit i: entry i is a capture */

/* Add an entry at count c (low 16 bits) for `capture` (SCHED_CAPTURE) or a reject: 0, E_LATE
 * when c is not ahead of the current count, or E_QUEUE_FULL. */
uint8_t sched_add(uint16_t c, uint8_t capture);

/* In the tick, with `now` the count's low 16 bits. */
#define SCHED_DUE(now_) (sch_n && (int16_t)((now_) - sch_at[0]) >= 0)
#define SCHED_HEAD_IS_CAPTURE() (sch_cap & 1)
/* (unrolled: a loop would need index registers, which the tick would save on the stack) */
#if SCHED_SLOTS == 6
#define SCHED_SHIFT() do { sch_at[0] = sch_at[1]; sch_at[1] = sch_at[2]; sch_at[2] = sch_at[3]; \
        sch_at[3] = sch_at[4]; sch_at[4] = sch_at[5]; } while (0)
#elif SCHED_SLOTS == 5
#define SCHED_SHIFT() do { sch_at[0] = sch_at[1]; sch_at[1] = sch_at[2]; sch_at[2] = sch_at[3]; \
        sch_at[3] = sch_at[4]; } while (0)
#elif SCHED_SLOTS == 4
#define SCHED_SHIFT() do { sch_at[0] = sch_at[1]; sch_at[1] = sch_at[2]; sch_at[2] = sch_at[3]; } while (0)
#else
#error "SCHED_POP is unrolled for 4..6 slots"
#endif
#define SCHED_POP() do { \
        sch_n--; \
        sch_cap >>= 1; \
        SCHED_SHIFT(); \
    } while (0)

void sched_init(void);

#endif
