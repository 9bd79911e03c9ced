/* CRC-16/CCITT-FALSE one byte at a time with a 16-entry nibble table (32 B of code, ~2x faster than bitwise). */
#include "crc16.h"
#include "hal.h"

const CODE uint16_t crc16_nib[16] = {
    0x0000, 0x1021, 0x2042, 0x3063, 0x4084, 0x50A5, 0x60C6, 0x70E7,
    0x8108, 0x9129, 0xA14A, 0xB16B, 0xC18C, 0xD1AD, 0xE1CE, 0xF1EF,
};

uint16_t crc16_update(uint16_t crc, uint8_t b)
{
    CRC16_STEP(crc, b);
    return crc;
}
