/* The conveyor UART protocol's numbers, defined once: the firmware includes this, the Python tests parse it. */
#ifndef STRIPELINE_PROTO_H
#define STRIPELINE_PROTO_H

/* See proto/protocol.md for layouts. Every value is a plain integer #define so that
 * tests/mcu/test_mcu_proto.py can check the Python codec against this file. */

#define PROTO_VERSION 1
#define FW_VERSION_MAJOR 1
#define FW_VERSION_MINOR 1  /* 1.1: colour-head capture (CMD_SET_CAPTURE, EVK_CAPTURE) */

/* SLIP framing (RFC 1055) */
#define SLIP_END 0xC0
#define SLIP_ESC 0xDB
#define SLIP_ESC_END 0xDC
#define SLIP_ESC_ESC 0xDD

/* Longest frame the MCU accepts (type, seq, payload, 2 CRC bytes, before stuffing). */
#define MAX_CMD_FRAME 8

/* Commands, edge -> MCU. Every command is answered by exactly one ACK or NAK with its seq. */
#define CMD_HELLO 0x01          /* -> HELLO_R, ACK */
#define CMD_STATUS 0x02         /* -> STATUS (with the command's seq), ACK */
#define CMD_MOTOR 0x03          /* u8 on, u8 duty (0..255) */
#define CMD_SET_TRIGGER 0x04    /* u16 N (0 = off); trigger k=1 fires at count_now + N */
#define CMD_SCHEDULE_REJECT 0x05 /* u32 encoder count C */
#define CMD_CLEAR_FAULTS 0x06
#define CMD_HEARTBEAT 0x07
#define CMD_REPLAY 0x08         /* u8 event seq -> EVENT, ACK (NAK E_GONE if overwritten) */
#define CMD_GET_TRIGGER 0x09    /* u16 k -> TRIGGER, ACK (NAK E_GONE if not in this trigger run) */
#define CMD_SET_CAPTURE 0x0A    /* u16 D: colour head D counts past gate A (0 = off, <= CAPTURE_MAX, else E_RANGE) */

/* MCU -> edge */
#define MSG_ACK 0x80      /* seq = command seq; u8 command type */
#define MSG_NAK 0x81      /* seq = command seq; u8 command type, u8 error code */
#define MSG_HELLO_R 0x82  /* seq = command seq; see protocol.md */
#define MSG_STATUS 0x83   /* seq = 0 for periodic telemetry, command seq when asked */
#define MSG_EVENT 0x90    /* seq = event seq; u8 kind, u32 count, u16 ms (low 16 bits of uptime) */
#define MSG_TRIGGER 0x91  /* seq = k & 0xFF; u16 k, u32 count */

/* EVENT kinds: high nibble class, low nibble detail */
#define EVK_GATE 0x10     /* | gate (0 = A entry, 1 = B exit) | 2 if blocked */
#define EVK_FAULT 0x20    /* | fault code */
#define EVK_BOOT 0x30     /* first event after reset, seq 0 */
#define EVK_CAPTURE 0x40  /* colour-head trigger fired at count; | FULL or | LATE: missed, count = when it was due */
#define EVK_GATE_B 0x01
#define EVK_BLOCKED 0x02
#define EVK_CAPTURE_FULL 0x01  /* the schedule table was full when the part cleared gate A */
#define EVK_CAPTURE_LATE 0x02  /* the part's centre had passed the head when it cleared gate A */

/* Fault codes; latched bit (1 << (code - 1)) in STATUS.faults until CMD_CLEAR_FAULTS */
#define FAULT_HEARTBEAT 1 /* no valid frame for HB_TIMEOUT_MS while the motor ran */
#define FAULT_JAM 2       /* motor driven, no encoder count for a whole speed window */

/* NAK error codes */
#define E_BAD_LEN 1
#define E_UNKNOWN_CMD 2
#define E_BAD_ARG 3
#define E_FAULT_LATCHED 4
#define E_QUEUE_FULL 5
#define E_LATE 6
#define E_GONE 7
#define E_RANGE 8

/* Timing constants of this firmware (reported in HELLO_R) */
#define CLOCK_HZ 11059200UL
#define TICK_HZ 1800          /* Timer1 mode 1 reloaded to 512 machine cycles */
#define UART_BAUD 172800UL    /* UART mode 2: fosc/64, 11 bits per byte (8N2 on the PC) */
#define DEBOUNCE_TICKS 4      /* gate level stable for 4 ticks (2.2 ms) */
#define HB_TIMEOUT_MS 400     /* well inside the 500 ms requirement */
#define SPEED_WINDOW_MS 256
#define TELEMETRY_MS 128
#define REJECT_PULSE_MS 20
#define CAPTURE_PULSE_TICKS 5 /* colour head: flash + exposure, 5 ticks = 2.78 ms (timed by the tick) */
#define RAMP_MS_PER_STEP 4    /* soft start: duty +1/255 every 4 ms, 0 -> full in 1.02 s */
#define EVENT_SLOTS 4
#define EVENT_COPIES 3        /* each EVENT frame is sent this many times */
#define REJECT_SLOTS 4       /* the schedule table, shared by rejects and colour captures */
#define REJECT_MAX_AHEAD 32767  /* counts; also the age limit of a stored event */
#define TRIGGER_MAX 32767       /* largest N */
#define CAPTURE_MAX 32767       /* largest gate-to-colour-head distance, counts */

#endif
