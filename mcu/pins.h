/* Pin map of the conveyor controller board (AT89C51, 11.0592 MHz): the only file naming pins. */
#ifndef PINS_H
#define PINS_H

/*
 * Outputs are active LOW: after reset the 8051 drives every port latch high, so an
 * active-low driver keeps the motor, reject solenoid and camera triggers off while the
 * chip resets (an active-high Darlington would run the belt during reset).
 *
 *   P1.0  MOTOR_EN_N   motor driver enable (Darlington), low = on
 *   P1.1  MOTOR_PWM_N  motor PWM (soft start ramp, commanded duty), low = drive
 *   P1.2  TRIG_N       camera trigger pulse, low = pulse
 *   P1.3  REJECT_N     reject solenoid pulse, low = pulse
 *   P1.4  LED_N        status LED, low = lit (steady = fault latched, blink = running)
 *   P1.5  CAPTURE_N    colour head: projector flash + camera exposure, low = pulse (CAPTURE_PULSE_TICKS, 2.78 ms)
 *   P3.0/P3.1          UART RXD/TXD (RS232 level shifter)
 *   P3.2  GATE_A       IR gate A (entry) on INT0, high = beam received, low = blocked
 *   P3.3  GATE_B       IR gate B (exit) on INT1, same polarity
 *   P3.4  ENC          encoder channel on T0, counted by Timer0 in hardware
 *   P2.7               not connected on the board; the simulator uses it as its lock-step beat
 */
#define PIN_BIT_MOTOR_EN 0
#define PIN_BIT_PWM 1
#define PIN_BIT_TRIG 2
#define PIN_BIT_REJECT 3
#define PIN_BIT_LED 4
#define PIN_BIT_CAPTURE 5

#ifdef __SDCC_mcs51
#include <8051.h>
#define PIN_MOTOR_EN_N P1_0
#define PIN_MOTOR_PWM_N P1_1
#define PIN_TRIG_N P1_2
#define PIN_REJECT_N P1_3
#define PIN_LED_N P1_4
#define PIN_CAPTURE_N P1_5
#define PIN_GATE_A P3_2
#define PIN_GATE_B P3_3
#endif

#endif
