/* twip_bytes.h - little-endian field access for the TWIP C codec, independent of alignment and of the
 * host's byte order. Internal to the codec (included by twip_protocol.c and twip_runtime.c only).
 * Not generated: copied by `python -m twiplab.protocol.generate` from twiplab/protocol/generate/c_runtime/
 * (edit it there). */
#ifndef TWIP_BYTES_H
#define TWIP_BYTES_H

#include <stdint.h>
#include <string.h>

static inline void twip_put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)(v >> 8);
}

static inline void twip_put_u32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v & 0xFFu);
    p[1] = (uint8_t)((v >> 8) & 0xFFu);
    p[2] = (uint8_t)((v >> 16) & 0xFFu);
    p[3] = (uint8_t)(v >> 24);
}

static inline void twip_put_f32(uint8_t *p, float v)
{
    uint32_t u;
    memcpy(&u, &v, sizeof u);
    twip_put_u32(p, u);
}

static inline uint8_t twip_get_u8(const uint8_t *p)
{
    return p[0];
}

static inline int8_t twip_get_i8(const uint8_t *p)
{
    return (p[0] & 0x80u) ? (int8_t)(-(int)(0xFFu - p[0]) - 1) : (int8_t)p[0];
}

static inline uint16_t twip_get_u16(const uint8_t *p)
{
    return (uint16_t)((uint16_t)p[0] | (uint16_t)((uint16_t)p[1] << 8));
}

static inline int16_t twip_get_i16(const uint8_t *p)
{
    uint16_t u = twip_get_u16(p);
    return (u & 0x8000u) ? (int16_t)(-(int32_t)(0xFFFFu - u) - 1) : (int16_t)u;
}

static inline uint32_t twip_get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static inline int32_t twip_get_i32(const uint8_t *p)
{
    uint32_t u = twip_get_u32(p);
    return (u & 0x80000000ul) ? (int32_t)(-(int32_t)(0xFFFFFFFFul - u) - 1) : (int32_t)u;
}

static inline float twip_get_f32(const uint8_t *p)
{
    uint32_t u = twip_get_u32(p);
    float v;
    memcpy(&v, &u, sizeof v);
    return v;
}

#endif /* TWIP_BYTES_H */
