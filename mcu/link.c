/* UART link: decodes SLIP frames byte by byte, checks CRC, runs commands, sends replies, events, triggers, telemetry. */
#include "link.h"
#include "conveyor.h"
#include "crc16.h"
#include "hal.h"

volatile uint8_t link_crc_errors, link_framing_errors, link_overruns, link_dropped;

/* One receive buffer: the edge keeps at most one command in flight (protocol.md), so
 * the interrupt never needs a second one; bytes arriving while it is full are counted. */
static union {
    uint8_t b[MAX_CMD_FRAME];
    struct PACKED {
        uint8_t type, seq;
        union PACKED {
            uint8_t u8[4];
            uint16_t u16;
            uint32_t u32;       /* little-endian, as SDCC and x86 store it */
        } p;
    } f;
} rx;
static volatile uint8_t rx_len;
static volatile uint8_t rx_state;
#define RX_ESC 0x01
#define RX_BAD 0x02     /* framing error in this frame: drop it at the next END */
#define RX_READY 0x04

static uint8_t last_seq;        /* seq of the newest command (0: none since reset) */
static uint8_t last_err;        /* and its answer, repeated to a retransmission */
static uint8_t ev_sent;         /* seq of the next event to transmit */
static uint8_t trig_sent;       /* low byte of the last trigger k transmitted */
static uint16_t tx_crc;
static uint32_t txv;            /* value being transmitted (saves every sender a local) */

void link_init(void)
{
    rx_len = 0;
    rx_state = 0;
    last_seq = 0;
    last_err = 0;
    ev_sent = 0;
    trig_sent = 0;
    link_crc_errors = link_framing_errors = link_overruns = link_dropped = 0;
}

#ifdef __SDCC_mcs51
volatile __bit hal_tx_idle;

void link_uart_isr(void) __interrupt(4)
{
    uint8_t c;
    if (TI) {
        TI = 0;
        hal_tx_idle = 1;
    }
    if (!RI)
        return;
    RI = 0;
    c = SBUF;
#else
void link_rx_byte(uint8_t c)
{
#endif
    if (rx_state & RX_READY) {
        link_overruns++;            /* main loop still owns the buffer */
        return;
    }
    if (c == SLIP_END) {
        if (rx_state & RX_BAD)
            link_framing_errors++;
        else if (rx_len)
            rx_state = RX_READY;
        if (!(rx_state & RX_READY)) {
            rx_len = 0;
            rx_state = 0;
        }
        return;
    }
    if (rx_state & RX_ESC) {
        rx_state &= ~RX_ESC;
        if (c == SLIP_ESC_END)
            c = SLIP_END;
        else if (c == SLIP_ESC_ESC)
            c = SLIP_ESC;
        else
            rx_state |= RX_BAD;
    } else if (c == SLIP_ESC) {
        rx_state |= RX_ESC;
        return;
    }
    if (rx_len < MAX_CMD_FRAME)
        rx.b[rx_len++] = c;
    else
        rx_state |= RX_BAD;         /* longer than any command */
}

/* ---- transmit: bytes are stuffed and CRC'd as they go, no frame buffer ---- */
static void tx_u8(uint8_t b)
{
    CRC16_STEP(tx_crc, b);
    if (b == SLIP_END || b == SLIP_ESC) {
        HAL_UART_TX(SLIP_ESC);
        b = (b == SLIP_END) ? SLIP_ESC_END : SLIP_ESC_ESC;
    }
    HAL_UART_TX(b);
}

/* Stack budget: the deepest main-loop chain is main -> link_poll -> tx_u8 (4 B), because
 * an interrupt frame of the tick (11 B) and one of the UART on top of it (7 B) must fit
 * in the 24 B below the bit area. So everything else in the transmit path is a macro. */

/* send the 2 or 4 low bytes of txv, little-endian */
#define TX_V2() do { \
        tx_u8((uint8_t)txv); \
        tx_u8((uint8_t)(txv >> 8)); \
    } while (0)
#define TX_V4() do { \
        TX_V2(); \
        tx_u8((uint8_t)(txv >> 16)); \
        tx_u8((uint8_t)(txv >> 24)); \
    } while (0)
#define TX_V(n) TX_V##n()

#define TX_BEGIN(type_, seq_) do { \
        HAL_UART_TX(SLIP_END);      /* a leading END flushes line noise at the receiver */ \
        tx_crc = CRC16_INIT; \
        tx_u8(type_); \
        tx_u8(seq_); \
    } while (0)

/* CRC big-endian, as the CCITT check value reads (tx_u8 also folds the CRC bytes into
 * tx_crc; it is spent by then) */
#define TX_END() do { \
        txv = tx_crc; \
        tx_u8((uint8_t)(txv >> 8)); \
        tx_u8((uint8_t)txv); \
        HAL_UART_TX(SLIP_END); \
    } while (0)

/* multi-byte values shared with the tick are read with interrupts off */
#define TX_ATOMIC(expr, n) do { CRITICAL_BEGIN(); txv = (expr); CRITICAL_END(); TX_V(n); } while (0)

/* Events and triggers keep 16 bits of their count; the rest comes from the current
 * count: the nearest count with those low bits (events and triggers are less than
 * REJECT_MAX_AHEAD counts old when sent, a missed capture's due count less than
 * CAPTURE_MAX ahead). */
#define TX_COUNT16(lo_) do { \
        CRITICAL_BEGIN(); \
        txv = conv_count; \
        CRITICAL_END(); \
        txv += (int32_t)(int16_t)((uint16_t)(lo_) - (uint16_t)txv); \
        TX_V(4); \
    } while (0)

static const CODE uint8_t hello[] = {
    FW_VERSION_MAJOR, FW_VERSION_MINOR, PROTO_VERSION,
    (CLOCK_HZ / 1000) & 0xFF, (CLOCK_HZ / 1000) >> 8,
    TICK_HZ & 0xFF, TICK_HZ >> 8,
    DEBOUNCE_TICKS,
    HB_TIMEOUT_MS & 0xFF, HB_TIMEOUT_MS >> 8,
    SPEED_WINDOW_MS & 0xFF, SPEED_WINDOW_MS >> 8,
    EVENT_SLOTS, REJECT_SLOTS,
};
static const CODE uint8_t banner[] = {
    's', 't', 'r', 'i', 'p', 'e', 'l', 'i', 'n', 'e', '-', 'c', '5', '1',
};

/* what link_poll sends this time */
#define NO_COMMAND 0xFF
#define R_NONE 0
#define R_HELLO 1
#define R_STATUS 2
#define R_EVENT 3
#define R_TRIGGER 4

/* Trigger k fired at count (now + trig_left) - (k_fired - k + 1) * N: triggers are
 * exactly N counts apart, so the last 255 of the current run are recomputed on demand.
 * `arg` is the trigger k, or the event seq for R_EVENT. */
static uint16_t arg;
#define ev_arg (*(uint8_t *)&arg)

static uint8_t trigger_known(void)
{
    uint8_t ok;
    CRITICAL_BEGIN();
    ok = arg != 0 && trig_n != 0 && (uint16_t)(trig_k - arg) <= 254;
    CRITICAL_END();
    return ok;
}

/* low 16 bits of trigger arg's count (trigger_known() must hold) */
static uint16_t trigger_lo(void)
{
    uint16_t lo;
    uint8_t back;
    CRITICAL_BEGIN();
    lo = conv_cnt.w[0] + trig_left;
    back = (uint8_t)(trig_k - arg);
    CRITICAL_END();
    do {
        lo -= trig_n;
    } while (back--);
    return lo;
}

/* Handle one received frame (CRC, dispatch, reply) or send one thing that is due. */
void link_poll(void)
{
    uint8_t i, err, reply, seq, cmd;

    reply = R_NONE;
    err = NO_COMMAND;
    seq = 0;
    cmd = 0;
    if (rx_state & RX_READY) {
        tx_crc = CRC16_INIT;
        for (i = 0; i < rx_len; i++)
            tx_crc = crc16_update(tx_crc, rx.b[i]);
        /* a frame followed by its own CRC leaves the register at 0 */
        if (rx_len < 4 || tx_crc != 0) {
            link_crc_errors++;
            rx_len = 0;
            rx_state = 0;
            return;
        }
        conv_hb = 0;                /* any valid frame keeps the motor alive */
        err = 0;
        seq = rx.f.seq;
        /* Duplicate filter for the commands that change state (MOTOR, SET_TRIGGER,
         * SCHEDULE_REJECT, CLEAR_FAULTS, SET_CAPTURE): the edge numbers its commands upwards, so a seq
         * not newer than the last one (mod 256) is a retransmission, or a late copy of a
         * command the edge gave up on: answered again, never executed again. */
        i = last_seq && (int8_t)(seq - last_seq) <= 0;
        switch (rx.f.type) {
        case CMD_HELLO:
            reply = R_HELLO;
            break;
        case CMD_STATUS:
            reply = R_STATUS;
            break;
        case CMD_HEARTBEAT:
            break;
        case CMD_MOTOR:
            if (rx_len != 4 + 2)
                err = E_BAD_LEN;
            else if (!i)
                err = conv_motor(rx.f.p.u16);
            break;
        case CMD_SET_TRIGGER:
            if (rx_len != 4 + 2)
                err = E_BAD_LEN;
            else if (rx.f.p.u16 > TRIGGER_MAX)
                err = E_BAD_ARG;
            else if (!i) {
                conv_set_trigger(rx.f.p.u16);
                trig_sent = 0;
            }
            break;
        case CMD_SCHEDULE_REJECT:
            if (rx_len != 4 + 4)
                err = E_BAD_LEN;
            else if (!i) {
                CRITICAL_BEGIN();
                txv = rx.f.p.u32 - conv_count;
                CRITICAL_END();
                if ((int32_t)txv <= 0)
                    err = E_LATE;
                else if (txv > REJECT_MAX_AHEAD)
                    err = E_RANGE;
                else
                    err = conv_schedule_reject(rx.f.p.u16);
            }
            break;
        case CMD_CLEAR_FAULTS:
            if (!i)
                CONV_CLEAR_FAULTS();
            break;
        case CMD_SET_CAPTURE:
            if (rx_len != 4 + 2)
                err = E_BAD_LEN;
            else if (rx.f.p.u16 > CAPTURE_MAX)
                err = E_RANGE;
            else if (!i)
                cap_dist = rx.f.p.u16;  /* parts clearing gate A from now on */
            break;
        case CMD_REPLAY:
            if (rx_len != 4 + 1)
                err = E_BAD_LEN;
            else if ((uint8_t)(ev_head - rx.f.p.u8[0] - 1) >= EVENT_SLOTS)
                err = E_GONE;       /* not stored (overwritten, or not yet happened) */
            else {
                ev_arg = rx.f.p.u8[0];
                reply = R_EVENT;
            }
            break;
        case CMD_GET_TRIGGER:
            if (rx_len != 4 + 2)
                err = E_BAD_LEN;
            else {
                arg = rx.f.p.u16;
                if (trigger_known())
                    reply = R_TRIGGER;
                else
                    err = E_GONE;
            }
            break;
        default:
            err = E_UNKNOWN_CMD;
        }
        /* the numbering covers every command but heartbeats (seq 0); queries are answered
         * whatever their seq, a stale state-changing command gets its first answer */
        if (rx.f.type != CMD_HEARTBEAT) {
            if (!i) {
                last_seq = seq;
                last_err = err;
            } else if (rx.f.type == CMD_MOTOR || rx.f.type == CMD_SET_TRIGGER ||
                       rx.f.type == CMD_SCHEDULE_REJECT || rx.f.type == CMD_CLEAR_FAULTS ||
                       rx.f.type == CMD_SET_CAPTURE) {
                err = (seq == last_seq) ? last_err : 0;
            }
        }
        /* free the buffer before answering: the answer takes a while, and the next frame
         * may already be on its way (arguments the answer needs are in `arg`) */
        cmd = rx.f.type;
        rx_len = 0;
        rx_state = 0;
    } else if (ev_sent != ev_head) {
        if ((uint8_t)(ev_head - ev_sent) > EVENT_SLOTS) {
            /* the ring wrapped before the UART caught up: those events are lost */
            link_dropped += (uint8_t)(ev_head - ev_sent) - EVENT_SLOTS;
            ev_sent = ev_head - EVENT_SLOTS;
        }
        ev_arg = ev_sent++;
        reply = R_EVENT;
    } else if (trig_sent != (uint8_t)trig_k) {
        /* in order; one lost on the line is recomputed on request (CMD_GET_TRIGGER) */
        trig_sent++;
        CRITICAL_BEGIN();
        arg = trig_k - (uint8_t)((uint8_t)trig_k - trig_sent);
        CRITICAL_END();
        if (trigger_known())
            reply = R_TRIGGER;
    } else if (conv_flags & CF_TELEMETRY) {
        CRITICAL_BEGIN();
        conv_flags &= ~CF_TELEMETRY;
        CRITICAL_END();
        reply = R_STATUS;
        seq = 0;                    /* periodic telemetry */
    }

    switch (reply) {
    case R_HELLO:
        TX_BEGIN(MSG_HELLO_R, seq);
        for (i = 0; i < sizeof(hello); i++)
            tx_u8(hello[i]);
        tx_u8(last_seq);            /* so a new edge session numbers on from here */
        for (i = 0; i < sizeof(banner); i++)
            tx_u8(banner[i]);
        TX_END();
        break;
    case R_STATUS:
        TX_BEGIN(MSG_STATUS, seq);
        TX_ATOMIC(conv_ms, 4);
        TX_ATOMIC(conv_count, 4);
        TX_ATOMIC(conv_speed_window, 2);  /* counts per SPEED_WINDOW_MS */
        tx_u8(conv_flags & (CF_MOTOR_ON | CF_GATE_A | CF_GATE_B));
        tx_u8(conv_duty_target);
        tx_u8(conv_duty_now);
        tx_u8(CONV_FAULTS());
        TX_ATOMIC(trig_n, 2);
        TX_ATOMIC(trig_k, 2);
        tx_u8(sch_n);               /* pulses pending: rejects and captures */
        tx_u8(rej_fired);
        tx_u8(ev_head);
        tx_u8(link_crc_errors);
        tx_u8(link_framing_errors);
        tx_u8(link_overruns);
        tx_u8(link_dropped);
        TX_END();
        break;
    case R_EVENT:
        /* every event goes out three times: the edge drops the copies, and on a noisy line
         * (1 % of bytes) all three are lost in 0.2 % of events instead of 12 % for one;
         * the ring is too small (RAM) to lean on replays alone */
        i = ev_arg & (EVENT_SLOTS - 1);
        for (reply = 0; reply < EVENT_COPIES; reply++) {
            TX_BEGIN(MSG_EVENT, ev_arg);
            tx_u8(ev_ring[i].kind);
            TX_COUNT16(ev_ring[i].count);
            txv = ev_ring[i].ms;
            TX_V(2);
            TX_END();
        }
        break;
    case R_TRIGGER:
        TX_BEGIN(MSG_TRIGGER, (uint8_t)arg);
        txv = arg;
        TX_V(2);
        TX_COUNT16(trigger_lo());
        TX_END();
        break;
    }
    /* (not rx_state: another frame may have completed while this one was answered) */
    if (err != NO_COMMAND) {
        TX_BEGIN(err ? MSG_NAK : MSG_ACK, seq);
        tx_u8(cmd);
        if (err)
            tx_u8(err);
        TX_END();
    }
}
