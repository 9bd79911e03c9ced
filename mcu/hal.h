/* Hardware abstraction: the few pin/timer/UART operations the portable logic needs (SDCC or host gcc). */
#ifndef HAL_H
#define HAL_H

#include <stdint.h>
#include "pins.h"

#ifdef __SDCC_mcs51
#define PACKED
#define CRITICAL_BEGIN() do { EA = 0; } while (0)
#define CRITICAL_END() do { EA = 1; } while (0)
#define CODE __code
#define FLAG volatile __bit     /* a one-bit flag in the bit area (no RAM byte of its own) */
/* Outputs: argument 1 = active (the pins are active low, see pins.h). */
#define HAL_MOTOR_EN(on) (PIN_MOTOR_EN_N = !(on))
#define HAL_PWM(on) (PIN_MOTOR_PWM_N = !(on))
#define HAL_TRIG(on) (PIN_TRIG_N = !(on))
#define HAL_REJECT(on) (PIN_REJECT_N = !(on))
#define HAL_LED(on) (PIN_LED_N = !(on))
#define HAL_CAPTURE(on) (PIN_CAPTURE_N = !(on))
/* Inputs: 1 = beam received (clear), 0 = blocked. */
#define HAL_GATE_A() (PIN_GATE_A)
#define HAL_GATE_B() (PIN_GATE_B)
/* Timer1 runs in mode 1 from 0xFE00: reload the high byte only, right after the
 * overflow (TL1 keeps counting, so the period stays exactly 512 machine cycles) */
#define HAL_TICK_RELOAD() (TH1 = 0xFE)
/* Timer0 counter, read TH0 twice so a carry between the byte reads is never mixed in */
#define HAL_ENCODER_READ(v) do { uint8_t h_; do { h_ = TH0; (v) = TL0; } while (h_ != TH0); (v) |= (uint16_t)h_ << 8; } while (0)
#else
#define PACKED __attribute__((packed))  /* the 8051 has no alignment; match it on the host */
#define CRITICAL_BEGIN() do { } while (0)
#define CRITICAL_END() do { } while (0)
#define CODE
#define FLAG volatile uint8_t
/* Host build: the unit tests own these variables and functions. */
extern uint8_t host_out[6];
extern uint8_t host_gate[2];
#define HAL_MOTOR_EN(on) (host_out[PIN_BIT_MOTOR_EN] = (on))
#define HAL_PWM(on) (host_out[PIN_BIT_PWM] = (on))
#define HAL_TRIG(on) (host_out[PIN_BIT_TRIG] = (on))
#define HAL_REJECT(on) (host_out[PIN_BIT_REJECT] = (on))
#define HAL_LED(on) (host_out[PIN_BIT_LED] = (on))
#define HAL_CAPTURE(on) (host_out[PIN_BIT_CAPTURE] = (on))
#define HAL_GATE_A() (host_gate[0])
#define HAL_GATE_B() (host_gate[1])
extern uint16_t host_encoder;
#define HAL_TICK_RELOAD() do { } while (0)
#define HAL_ENCODER_READ(v) ((v) = host_encoder)
#endif

/* Blocking UART transmit of one byte (the tick interrupt keeps running meanwhile). */
#ifdef __SDCC_mcs51
extern volatile __bit hal_tx_idle;  /* set by the UART interrupt on TI */
#define HAL_UART_TX(b) do { while (!hal_tx_idle) ; hal_tx_idle = 0; SBUF = (b); } while (0)
#else
void host_uart_tx(uint8_t b);
#define HAL_UART_TX(b) host_uart_tx(b)
#endif

#endif
