/* twip_runtime.h - the fixed part of the TWIP C codec (C99): CRC-32, COBS, frames, the byte receiver
 * and CAN parts. The message-specific part (constants, structs, pack/unpack, the message table) is
 * generated into twip_protocol.h / twip_protocol.c; this file is not generated: it is copied verbatim by
 * `python -m twiplab.protocol.generate` from twiplab/protocol/generate/c_runtime/ (edit it there).
 *
 * Do not include this file directly: include twip_protocol.h, which includes it after the constants it
 * sizes its buffers with (TWIP_MAX_ENCODED_LEN, TWIP_MESSAGE_COUNT, TWIP_CAN_BUFFER_LEN, TWIP_PARAM_COUNT, ...). */
#ifndef TWIP_RUNTIME_H
#define TWIP_RUNTIME_H

#ifndef TWIP_PROTOCOL_H
#error "include twip_protocol.h (it includes twip_runtime.h)"
#endif

#include <stddef.h>
#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

/* Status codes (frame decoder, receiver, CAN reassembler). */
typedef enum {
    TWIP_OK = 0,              /* a complete, valid frame */
    TWIP_PENDING = 1,         /* nothing to report yet (byte or CAN part accepted) */
    TWIP_ERR_OVERSIZE = -1,   /* longer than TWIP_MAX_ENCODED_LEN */
    TWIP_ERR_FRAMING = -2,    /* invalid COBS, or shorter than header + CRC */
    TWIP_ERR_UNKNOWN_ID = -3, /* message id (or CAN id) not in the definition */
    TWIP_ERR_CRC = -4,        /* CRC mismatch */
    TWIP_ERR_VERSION = -5,    /* CRC valid, version byte differs */
    TWIP_ERR_LENGTH = -6,     /* CRC valid, payload length (or CAN DLC) wrong for the id */
    TWIP_ERR_TORN = -7        /* CAN: an incomplete sample was abandoned */
} twip_status_t;

/* ---- CRC and COBS --------------------------------------------------------------------------- */

/* CRC-32/ISO-HDLC: poly 0x04C11DB7 reflected, init 0xFFFFFFFF, xorout 0xFFFFFFFF, check 0xCBF43926.
 * Continue a previous result with crc = twip_crc32(crc, ...); start with crc = 0. */
uint32_t twip_crc32(uint32_t crc, const uint8_t *data, size_t len);
/* The frame CRC: CRC-32 over crc_extra followed by frame[0..len). */
uint32_t twip_frame_crc(uint8_t crc_extra, const uint8_t *frame, size_t len);

#define TWIP_COBS_ERROR ((size_t)-1)
/* COBS-encode src into dst (no delimiter). Returns the encoded length, or 0 if dst is too small. */
size_t twip_cobs_encode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_size);
/* COBS-decode src (without delimiter). Returns the decoded length or TWIP_COBS_ERROR. */
size_t twip_cobs_decode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_size);

/* ---- Frames ------------------------------------------------------------------------------- */

typedef struct {
    uint8_t msg_id;
    uint8_t seq;
    uint8_t payload_len;
    uint8_t payload[TWIP_MAX_PAYLOAD_LEN];
} twip_frame_t;

/* Payload length and CRC_EXTRA of a message id; returns 0 for an unknown id. */
int twip_message_lookup(uint8_t msg_id, uint8_t *payload_len, uint8_t *crc_extra);
/* Build a complete wire frame (COBS + 0x00 delimiter) in out. Returns its length, or 0 if msg_id is
 * unknown, payload_len is not the id's length, or out_size < the frame (TWIP_MAX_WIRE_LEN is enough). */
size_t twip_frame_encode(uint8_t msg_id, uint8_t seq, const uint8_t *payload, size_t payload_len,
                         uint8_t *out, size_t out_size);
/* Decode the bytes between two 0x00 delimiters. Checks, in this order: oversize, framing, unknown id,
 * CRC, version, length. Fills frame only on TWIP_OK. */
twip_status_t twip_frame_decode(const uint8_t *encoded, size_t len, twip_frame_t *frame);

/* Byte-at-a-time receiver (e.g. from a UART ISR or a DMA ring buffer). */
typedef struct {
    uint8_t buf[TWIP_MAX_ENCODED_LEN];
    size_t len;
    uint8_t overflow;
} twip_receiver_t;
void twip_receiver_init(twip_receiver_t *rx);
/* Push one byte. Returns TWIP_PENDING until a 0x00 ends a non-empty frame, then that frame's status
 * (TWIP_OK: *frame holds it). An overlong frame reports TWIP_ERR_OVERSIZE once, at its delimiter. */
twip_status_t twip_receiver_push(twip_receiver_t *rx, uint8_t byte, twip_frame_t *frame);

/* ---- CAN ---------------------------------------------------------------------------------- */

typedef struct {
    uint16_t id;   /* 11-bit identifier */
    uint8_t dlc;
    uint8_t data[TWIP_CAN_DATA_LEN];
} twip_can_frame_t;

/* Split a payload into CAN frames: data[0] = seq, then the part's fields. Returns the number of
 * frames written, 0 if msg_id is unknown or max_frames is too small. */
size_t twip_can_pack(uint8_t msg_id, uint8_t seq, const uint8_t *payload, twip_can_frame_t *frames,
                     size_t max_frames);
typedef struct {
    uint8_t next_part[TWIP_MESSAGE_COUNT]; /* 0 = idle */
    uint8_t seq[TWIP_MESSAGE_COUNT];
    uint8_t discarding[TWIP_MESSAGE_COUNT];
    uint8_t discard_seq[TWIP_MESSAGE_COUNT];
    uint8_t payload[TWIP_CAN_BUFFER_LEN];
} twip_can_reassembler_t;
void twip_can_reassembler_init(twip_can_reassembler_t *r);
/* Feed one received CAN frame. TWIP_OK: *frame holds a complete message. TWIP_PENDING: part kept.
 * TWIP_ERR_TORN: a sample was abandoned (if this frame is a part 0 it starts a new sample, else it
 * and the rest of its sample are dropped). TWIP_ERR_UNKNOWN_ID, TWIP_ERR_LENGTH (DLC): frame ignored. */
twip_status_t twip_can_receive(twip_can_reassembler_t *r, uint16_t can_id, const uint8_t *data,
                               uint8_t dlc, twip_frame_t *frame);

/* ---- Message table (defined in the generated twip_protocol.c) ------------------------------------ */

typedef struct {
    uint8_t msg_id;
    uint8_t payload_len;
    uint8_t crc_extra;
    uint8_t can_parts;
    uint16_t can_id;
    uint16_t can_buffer_offset; /* offset of the message's bytes in twip_can_reassembler_t.payload */
    const uint8_t *can_part_len; /* payload bytes of each CAN part */
} twip_message_desc_t;

extern const twip_message_desc_t twip_messages[TWIP_MESSAGE_COUNT];

/* ---- Parameter table (defined in the generated twip_protocol.c) ---------------------------------- */

/* When a ParamSet may change a parameter (twip.toml `writable`). */
#define TWIP_PARAM_WRITABLE_NEVER 0u    /* read-only: ParamSet answers READ_ONLY */
#define TWIP_PARAM_WRITABLE_DISARMED 1u /* refused while armed: REJECTED_WHILE_ARMED */
#define TWIP_PARAM_WRITABLE_ALWAYS 2u

typedef struct {
    uint16_t id;
    uint8_t writable;  /* TWIP_PARAM_WRITABLE_* */
    uint8_t integer;   /* 1: whole numbers only */
    float default_value;
    float min;         /* the domain: min..max, and one of allowed[] when n_allowed > 0 */
    float max;
    uint8_t n_allowed;
    const float *allowed;
} twip_param_desc_t;

extern const twip_param_desc_t twip_params[TWIP_PARAM_COUNT];

/* The parameter with this id, or NULL. */
const twip_param_desc_t *twip_param_find(uint16_t id);
/* 1 if ParamSet may set `value`: within min..max (NaN never), whole for an integer parameter, one of
 * the allowed values when the parameter lists them; else 0 (ParamSet answers OUT_OF_RANGE). */
int twip_param_value_allowed(const twip_param_desc_t *param, float value);
/* 1 if ParamSet may change the parameter now (armed: the device is in mode ARMED or ONBOARD). */
int twip_param_writable_now(const twip_param_desc_t *param, int armed);

#ifdef __cplusplus
}
#endif

#endif /* TWIP_RUNTIME_H */
