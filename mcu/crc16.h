/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor). */
#ifndef CRC16_H
#define CRC16_H
#include <stdint.h>
#define CRC16_INIT 0xFFFFu
uint16_t crc16_update(uint16_t crc, uint8_t b);

/* The same step in line, for callers deep in the call chain (each call level costs
 * two bytes of the 8051's small stack). */
extern const
#ifdef __SDCC_mcs51
    __code
#endif
    uint16_t crc16_nib[16];
#define CRC16_STEP(crc, b) do { \
        (crc) = (uint16_t)((crc) << 4) ^ crc16_nib[(uint8_t)((crc) >> 12) ^ ((b) >> 4)]; \
        (crc) = (uint16_t)((crc) << 4) ^ crc16_nib[(uint8_t)((crc) >> 12) ^ ((b) & 0x0F)]; \
    } while (0)
#endif
