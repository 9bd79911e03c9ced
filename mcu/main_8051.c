/* AT89C51 entry point: timers, UART, interrupt service routines and the main loop (SDCC only). */
#include "hal.h"
#include "conveyor.h"
#include "link.h"

/*
 * Timer budget (AT89C51: Timer0 and Timer1 only).
 *  - Timer0, mode 1, counter (C/T=1): the encoder on T0/P3.4 in hardware, 16 bits,
 *    extended to 32 bits by the tick (it runs far more often than the counter wraps).
 *  - Timer1, mode 1, timer, high byte reloaded to 0xFE in the interrupt: overflows
 *    every 512 machine cycles = 1/1800 s, the tick. (A 3600 Hz tick left the main
 *    loop 40 % of the CPU, too little to keep up with the UART.)
 *  - UART, mode 2: 9-bit frames at fosc/64 = 172800 baud with TB8 = 1, which the PC
 *    reads as 8N2. Mode 2 needs no timer, which is what frees Timer1 for the tick.
 *    (Timer0 mode 3 would also leave a time base, but in s51 0.6.4 Timer1 keeps setting
 *    TF1 in its baud-rate role, which turns the tick into an interrupt storm.)
 */

void main(void)
{
    EA = 0;
    TMOD = 0x15;            /* T1: mode 1 timer; T0: mode 1 counter */
    TH1 = 0xFE;
    TL1 = 0x00;
    TH0 = (uint8_t)(CONV_START_COUNT >> 8);   /* the counter is the count's low half */
    TL0 = (uint8_t)CONV_START_COUNT;
    PCON &= 0x7F;           /* SMOD = 0: fosc/64 */
    SCON = 0x98;            /* mode 2, REN, TB8 = 1 (second stop bit) */
    hal_tx_idle = 1;
    conv_init();
    link_init();
    TR0 = 1;
    TR1 = 1;
    /* One priority level, so the two interrupt frames never stack up (RAM). A received
     * byte may therefore wait for the end of a tick; the edge paces its bytes (see
     * proto/protocol.md, flow control) so SBUF is read before the next one lands. */
    ET1 = 1;
    ES = 1;
    EA = 1;
    for (;;) {
        conv_poll();
        link_poll();
    }
}
