/* UART link: SLIP + CRC-16 frame decoder (interrupt side), command dispatch and outgoing frames (main loop). */
#ifndef LINK_H
#define LINK_H
#include <stdint.h>

/* error counters reported in STATUS (8-bit, wrapping; the edge unwraps them) */
extern volatile uint8_t link_crc_errors, link_framing_errors, link_overruns, link_dropped;

void link_init(void);
/* UART receive; on the 8051 the serial interrupt itself, decoding inline */
#ifdef __SDCC_mcs51
void link_uart_isr(void) __interrupt(4);
#else
void link_rx_byte(uint8_t c);
#endif
void link_poll(void);           /* main loop: handle one received frame, send what is due */
#endif
