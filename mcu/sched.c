/* The schedule table's main-loop side: sorted insertion of reject and capture counts (see sched.h). */
#include "sched.h"
#include "conveyor.h"
#include "hal.h"

/* (sch_at, sch_n and sch_cap are defined in conveyor.c, with the tick's RAM: the linker places each
 * module's RAM first fit, and a module this small would land below the bit area, where the stack
 * needs its 19 contiguous bytes) */

void sched_init(void)
{
    sch_n = 0;
    sch_cap = 0;
}

uint8_t sched_add(uint16_t c, uint8_t capture)
{
    uint8_t i, err = 0, below;
    CRITICAL_BEGIN();
    if ((int16_t)(c - conv_cnt.w[0]) <= 0)
        err = E_LATE;
    else if (sch_n >= SCHED_SLOTS)
        err = E_QUEUE_FULL;
    else {
        /* insertion keeps the earliest first (ordered by distance ahead of now); the kind
         * bits above the insertion point move up with their entries */
        i = sch_n;
        while (i && (uint16_t)(sch_at[i - 1] - conv_cnt.w[0]) > (uint16_t)(c - conv_cnt.w[0])) {
            sch_at[i] = sch_at[i - 1];
            i--;
        }
        sch_at[i] = c;
        below = (uint8_t)((1u << i) - 1);
        sch_cap = (uint8_t)((sch_cap & below) | ((sch_cap & ~below) << 1));
        if (capture)
            sch_cap |= (uint8_t)(1u << i);
        sch_n++;
    }
    CRITICAL_END();
    return err;
}
