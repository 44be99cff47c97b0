/*
 * End-to-end protection of the bench's frames (docs/protocol.md, "End-to-end
 * protection"; harness/wire/e2e.py is the bench's side): every frame that is
 * applied carries in byte 6 (signal Crc) the CRC-8/SAE-J1850 (polynomial 0x1D,
 * the polynomial of AUTOSAR E2E profile 1; initial value 0xFF, final XOR 0xFF,
 * no reflection) of its 11-bit id as two bytes, low byte first, then its
 * payload bytes 0 to 5 and 7.
 */
#ifndef E2E_H
#define E2E_H

#include <stddef.h>
#include <stdint.h>

#define E2E_CRC_BYTE 6

/* CRC-8/SAE-J1850 of `length` bytes (the check value of "123456789" is 0x4B). */
uint8_t e2e_crc8(const uint8_t *data, size_t length);

/* The CRC byte 6 of an 8-byte frame with id `frame_id` must hold. */
uint8_t e2e_frame_crc(uint32_t frame_id, const uint8_t data[8]);

/* Writes it into data[E2E_CRC_BYTE]. */
void e2e_seal(uint32_t frame_id, uint8_t data[8]);

/* 1 if data[E2E_CRC_BYTE] is the frame's CRC, else 0. */
int e2e_intact(uint32_t frame_id, const uint8_t data[8]);

#endif
