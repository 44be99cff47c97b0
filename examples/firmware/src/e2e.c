#include "e2e.h"

static uint8_t update(uint8_t crc, uint8_t byte)
{
    int bit;
    crc ^= byte;
    for (bit = 0; bit < 8; bit++) {
        crc = (uint8_t)((crc & 0x80u) ? ((unsigned)crc << 1) ^ 0x1Du : (unsigned)crc << 1);
    }
    return crc;
}

uint8_t e2e_crc8(const uint8_t *data, size_t length)
{
    uint8_t crc = 0xFFu;
    size_t i;
    for (i = 0; i < length; i++) {
        crc = update(crc, data[i]);
    }
    return (uint8_t)(crc ^ 0xFFu);
}

uint8_t e2e_frame_crc(uint32_t frame_id, const uint8_t data[8])
{
    uint8_t covered[9];
    int i, n = 0;
    covered[n++] = (uint8_t)(frame_id & 0xFFu);
    covered[n++] = (uint8_t)((frame_id >> 8) & 0xFFu);
    for (i = 0; i < 8; i++) {
        if (i != E2E_CRC_BYTE) {
            covered[n++] = data[i];
        }
    }
    return e2e_crc8(covered, (size_t)n);
}

void e2e_seal(uint32_t frame_id, uint8_t data[8])
{
    data[E2E_CRC_BYTE] = e2e_frame_crc(frame_id, data);
}

int e2e_intact(uint32_t frame_id, const uint8_t data[8])
{
    return data[E2E_CRC_BYTE] == e2e_frame_crc(frame_id, data);
}
