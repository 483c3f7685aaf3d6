/* FMI-LS-BUS 1.0 CAN operations, written from the standard's text (network abstraction
 * chapter and its CAN section): every operation is opCode u32 | length u32 (of the whole
 * operation) | arguments, little-endian, packed, back to back in a buffer.
 *
 * Buf: a growing byte buffer operations are appended to. lsbus_next: the parser, which
 * tells a well-formed operation from a corrupt one (an unknown opCode, a length that does
 * not match the operation's arguments) so the receiver can answer with a Format Error. */
#ifndef LSBUS_TEST_OPS_H
#define LSBUS_TEST_OPS_H

#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum {
    OP_FORMAT_ERROR = 0x01,
    OP_CAN_TRANSMIT = 0x10,
    OP_CAN_FD_TRANSMIT = 0x11,
    OP_CAN_XL_TRANSMIT = 0x12,
    OP_CONFIRM = 0x20,
    OP_ARBITRATION_LOST = 0x30,
    OP_BUS_ERROR = 0x31,
    OP_CONFIGURATION = 0x40,
    OP_STATUS = 0x41,
    OP_WAKEUP = 0x42,
};

enum { CFG_CAN_BAUDRATE = 1, CFG_CAN_FD_BAUDRATE = 2, CFG_CAN_XL_BAUDRATE = 3, CFG_ARBITRATION_LOST_BEHAVIOR = 4 };
enum { BUFFER_AND_RETRANSMIT = 1, DISCARD_AND_NOTIFY = 2 };
enum { STATUS_ERROR_ACTIVE = 1, STATUS_ERROR_PASSIVE = 2, STATUS_BUS_OFF = 3 };

#define OP_HEADER_BYTES 8u

static inline void put_u16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }

static inline void put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); p[2] = (uint8_t)(v >> 16); p[3] = (uint8_t)(v >> 24);
}

static inline uint16_t get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }

static inline uint32_t get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

typedef struct {
    uint8_t *data;
    size_t len, cap;
} Buf;

static inline void buf_free(Buf *b) { free(b->data); b->data = NULL; b->len = b->cap = 0; }

/* space for n more bytes at the end; NULL when out of memory */
static inline uint8_t *buf_grow(Buf *b, size_t n)
{
    if (b->len + n > b->cap) {
        size_t cap = b->cap ? b->cap : 256;
        while (cap < b->len + n)
            cap *= 2;
        uint8_t *p = realloc(b->data, cap);
        if (!p)
            return NULL;
        b->data = p;
        b->cap = cap;
    }
    uint8_t *at = b->data + b->len;
    b->len += n;
    return at;
}

static inline void buf_set(Buf *b, const uint8_t *data, size_t n)
{
    b->len = 0;
    uint8_t *p = buf_grow(b, n);
    if (p && n)
        memcpy(p, data, n);
}

/* the header of an operation of `length` bytes; returns where its arguments go */
static inline uint8_t *op_begin(Buf *b, uint32_t op_code, uint32_t length)
{
    uint8_t *p = buf_grow(b, length);
    if (!p)
        return NULL;
    memset(p, 0, length);
    put_u32(p, op_code);
    put_u32(p + 4, length);
    return p + OP_HEADER_BYTES;
}

static inline void op_can_transmit(Buf *b, uint32_t id, int ide, int rtr, const uint8_t *data, uint16_t dl)
{
    uint8_t *p = op_begin(b, OP_CAN_TRANSMIT, 16u + dl);
    if (!p)
        return;
    put_u32(p, id);
    p[4] = ide ? 1 : 0;
    p[5] = rtr ? 1 : 0;
    put_u16(p + 6, dl);
    if (dl)
        memcpy(p + 8, data, dl);
}

static inline void op_id_only(Buf *b, uint32_t op_code, uint32_t id)
{
    uint8_t *p = op_begin(b, op_code, 12u);
    if (p)
        put_u32(p, id);
}

static inline void op_config_baudrate(Buf *b, uint8_t kind, uint32_t baudrate_bps)
{
    uint8_t *p = op_begin(b, OP_CONFIGURATION, 13u);
    if (!p)
        return;
    p[0] = kind;
    put_u32(p + 1, baudrate_bps);
}

static inline void op_config_arbitration_lost(Buf *b, uint8_t behavior)
{
    uint8_t *p = op_begin(b, OP_CONFIGURATION, 10u);
    if (!p)
        return;
    p[0] = CFG_ARBITRATION_LOST_BEHAVIOR;
    p[1] = behavior;
}

static inline void op_status(Buf *b, uint8_t status)
{
    uint8_t *p = op_begin(b, OP_STATUS, 9u);
    if (p)
        p[0] = status;
}

static inline void op_wakeup(Buf *b) { op_begin(b, OP_WAKEUP, 8u); }

/* a Format Error carrying the offending bytes (as many as its 2-byte length holds) */
static inline void op_format_error(Buf *b, const uint8_t *bad, size_t n)
{
    uint16_t dl = n > 0xFFFFu ? 0xFFFFu : (uint16_t)n;
    uint8_t *p = op_begin(b, OP_FORMAT_ERROR, 10u + dl);
    if (!p)
        return;
    put_u16(p, dl);
    if (dl)
        memcpy(p + 2, bad, dl);
}

/* one operation of a buffer: its code, its whole length, its bytes (header included) */
typedef struct {
    uint32_t op_code;
    uint32_t length;
    const uint8_t *bytes;
} Op;

/* The operation at *pos of buf[0..n): 1 and *op when it is well formed, 0 at the end of
 * the buffer, -1 when it is corrupt: *op then spans the bytes given up (the operation, when
 * its length field can be trusted to skip it; else the rest of the buffer) and *why says
 * what is wrong. *pos moves past what was read either way. */
static inline int lsbus_next(const uint8_t *buf, size_t n, size_t *pos, Op *op, const char **why)
{
    *why = NULL;
    if (*pos >= n)
        return 0;
    const uint8_t *p = buf + *pos;
    size_t left = n - *pos;
    op->bytes = p;
    if (left < OP_HEADER_BYTES) {
        op->op_code = 0;
        op->length = (uint32_t)left;
        *pos = n;
        *why = "fewer bytes than an operation header";
        return -1;
    }
    op->op_code = get_u32(p);
    op->length = get_u32(p + 4);
    if (op->length < OP_HEADER_BYTES || op->length > left) {
        *why = op->length < OP_HEADER_BYTES ? "length shorter than the header" : "length beyond the buffer";
        op->length = (uint32_t)left;
        *pos = n;
        return -1;
    }
    *pos += op->length;
    uint32_t len = op->length;
    switch (op->op_code) {
    case OP_FORMAT_ERROR:
        if (len < 10 || 10u + get_u16(p + 8) != len) *why = "Format Error: length is not 10 + data length";
        break;
    case OP_CAN_TRANSMIT:
        if (len < 16 || 16u + get_u16(p + 14) != len) *why = "CAN Transmit: length is not 16 + data length";
        break;
    case OP_CAN_FD_TRANSMIT:
        if (len < 17 || 17u + get_u16(p + 15) != len) *why = "CAN FD Transmit: length is not 17 + data length";
        break;
    case OP_CAN_XL_TRANSMIT:
        if (len < 22 || 22u + get_u16(p + 20) != len) *why = "CAN XL Transmit: length is not 22 + data length";
        break;
    case OP_CONFIRM:
    case OP_ARBITRATION_LOST:
        if (len != 12) *why = "Confirm / Arbitration Lost: length is not 12";
        break;
    case OP_BUS_ERROR:
        if (len != 15) *why = "Bus Error: length is not 15";
        break;
    case OP_CONFIGURATION:
        if (len < 9)
            *why = "Configuration: no parameter type";
        else if (p[8] >= CFG_CAN_BAUDRATE && p[8] <= CFG_CAN_XL_BAUDRATE)
            *why = len == 13 ? NULL : "Configuration: a baud rate takes 4 bytes";
        else if (p[8] == CFG_ARBITRATION_LOST_BEHAVIOR)
            *why = len != 10 ? "Configuration: the arbitration-lost behaviour takes 1 byte"
                 : (p[9] == BUFFER_AND_RETRANSMIT || p[9] == DISCARD_AND_NOTIFY) ? NULL
                 : "Configuration: unknown arbitration-lost behaviour";
        else
            *why = "Configuration: unknown parameter type";
        break;
    case OP_STATUS:
        if (len != 9) *why = "Status: length is not 9";
        else if (p[8] < STATUS_ERROR_ACTIVE || p[8] > STATUS_BUS_OFF) *why = "Status: unknown status";
        break;
    case OP_WAKEUP:
        if (len != 8) *why = "Wakeup: length is not 8";
        break;
    default:
        *why = "unknown opCode";
    }
    return *why ? -1 : 1;
}

#endif
