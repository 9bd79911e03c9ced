/* libFuzzer harnesses for the firmware's portable modules (mcu/link.c, mcu/conveyor.c), host build.
 *
 * Built twice by fuzz/run.py with clang -fsanitize=fuzzer,address,undefined:
 *   mcu_frames    raw bytes into the UART receive path: SLIP decoding, runts, bad escapes, overruns,
 *                 CRC checks, with the main loop and the 2 ms tick run between bytes as the input says;
 *   mcu_commands  (-DFUZZ_COMMANDS) records [ctl][len][type seq payload...] each wrapped in a valid
 *                 frame (CRC appended, SLIP stuffed), so the command parser and the conveyor behind it
 *                 (motor, trigger, reject schedule, replay, faults) see every length and value.
 * Between records `ctl` runs ticks, turns the encoder and flips the gates, so commands meet every state.
 */
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "conveyor.h"
#include "crc16.h"
#include "hal.h"
#include "link.h"
#include "stripeline_proto.h"

uint8_t host_out[6];
uint8_t host_gate[2] = {1, 1};
uint16_t host_encoder;
static size_t tx_bytes;

void host_uart_tx(uint8_t b)
{
    (void)b;
    tx_bytes++;
}

static void reset_all(void)
{
    memset(host_out, 0, sizeof(host_out));
    host_gate[0] = host_gate[1] = 1;
    host_encoder = 0;
    tx_bytes = 0;
    conv_init();
    link_init();
}

/* The world between two inputs: up to 7 ticks, the encoder turned 0..7 counts a tick, gates flipped. */
static void advance(uint8_t ctl)
{
    unsigned n = ctl & 7u, i;
    while (n--) {
        host_encoder = (uint16_t)(host_encoder + ((ctl >> 3) & 7u));
        conv_tick();
    }
    if (ctl & 0x40u)
        host_gate[0] ^= 1u;
    if (ctl & 0x80u)
        host_gate[1] ^= 1u;
    conv_poll();
    for (i = 0; i < 4; i++)
        link_poll();
}

static void rx_stuffed(uint8_t b)
{
    if (b == SLIP_END) {
        link_rx_byte(SLIP_ESC);
        link_rx_byte(SLIP_ESC_END);
    } else if (b == SLIP_ESC) {
        link_rx_byte(SLIP_ESC);
        link_rx_byte(SLIP_ESC_ESC);
    } else {
        link_rx_byte(b);
    }
}

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    size_t i;
    reset_all();
#ifdef FUZZ_COMMANDS
    i = 0;
    while (i + 2 <= size) {
        uint8_t ctl = data[i], len = (uint8_t)(data[i + 1] % (MAX_CMD_FRAME - 1)), k;
        uint16_t crc = CRC16_INIT;
        i += 2;
        if (i + len > size)
            break;
        link_rx_byte(SLIP_END);
        for (k = 0; k < len; k++) {
            crc = crc16_update(crc, data[i + k]);
            rx_stuffed(data[i + k]);
        }
        rx_stuffed((uint8_t)(crc >> 8));
        rx_stuffed((uint8_t)crc);
        link_rx_byte(SLIP_END);
        i += len;
        advance(ctl);
    }
#else
    for (i = 0; i < size; i++) {
        link_rx_byte(data[i]);
        /* every 8th byte also runs the main loop and the clock, so a frame is handled mid-stream */
        if ((i & 7u) == 7u)
            advance(data[i]);
    }
#endif
    for (i = 0; i < 64; i++)
        link_poll();
    return 0;
}
