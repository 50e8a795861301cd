/* twip_runtime.c - the fixed part of the TWIP C codec (C99): CRC-32, COBS, frames, the byte receiver
 * and CAN parts, driven by the generated message table twip_messages[], and the ParamSet rules, driven by
 * the generated parameter table twip_params[] (both in twip_protocol.c).
 * Not generated: copied verbatim by `python -m twiplab.protocol.generate` from
 * twiplab/protocol/generate/c_runtime/ (edit it there). */
#include "twip_protocol.h"

#include <string.h>

#include "twip_bytes.h"

/* ---- CRC-32/ISO-HDLC (table for the reflected polynomial 0xEDB88320) ---------------------- */

static const uint32_t twip_crc32_table[256] = {
    0x00000000ul, 0x77073096ul, 0xEE0E612Cul, 0x990951BAul, 0x076DC419ul, 0x706AF48Ful,
    0xE963A535ul, 0x9E6495A3ul, 0x0EDB8832ul, 0x79DCB8A4ul, 0xE0D5E91Eul, 0x97D2D988ul,
    0x09B64C2Bul, 0x7EB17CBDul, 0xE7B82D07ul, 0x90BF1D91ul, 0x1DB71064ul, 0x6AB020F2ul,
    0xF3B97148ul, 0x84BE41DEul, 0x1ADAD47Dul, 0x6DDDE4EBul, 0xF4D4B551ul, 0x83D385C7ul,
    0x136C9856ul, 0x646BA8C0ul, 0xFD62F97Aul, 0x8A65C9ECul, 0x14015C4Ful, 0x63066CD9ul,
    0xFA0F3D63ul, 0x8D080DF5ul, 0x3B6E20C8ul, 0x4C69105Eul, 0xD56041E4ul, 0xA2677172ul,
    0x3C03E4D1ul, 0x4B04D447ul, 0xD20D85FDul, 0xA50AB56Bul, 0x35B5A8FAul, 0x42B2986Cul,
    0xDBBBC9D6ul, 0xACBCF940ul, 0x32D86CE3ul, 0x45DF5C75ul, 0xDCD60DCFul, 0xABD13D59ul,
    0x26D930ACul, 0x51DE003Aul, 0xC8D75180ul, 0xBFD06116ul, 0x21B4F4B5ul, 0x56B3C423ul,
    0xCFBA9599ul, 0xB8BDA50Ful, 0x2802B89Eul, 0x5F058808ul, 0xC60CD9B2ul, 0xB10BE924ul,
    0x2F6F7C87ul, 0x58684C11ul, 0xC1611DABul, 0xB6662D3Dul, 0x76DC4190ul, 0x01DB7106ul,
    0x98D220BCul, 0xEFD5102Aul, 0x71B18589ul, 0x06B6B51Ful, 0x9FBFE4A5ul, 0xE8B8D433ul,
    0x7807C9A2ul, 0x0F00F934ul, 0x9609A88Eul, 0xE10E9818ul, 0x7F6A0DBBul, 0x086D3D2Dul,
    0x91646C97ul, 0xE6635C01ul, 0x6B6B51F4ul, 0x1C6C6162ul, 0x856530D8ul, 0xF262004Eul,
    0x6C0695EDul, 0x1B01A57Bul, 0x8208F4C1ul, 0xF50FC457ul, 0x65B0D9C6ul, 0x12B7E950ul,
    0x8BBEB8EAul, 0xFCB9887Cul, 0x62DD1DDFul, 0x15DA2D49ul, 0x8CD37CF3ul, 0xFBD44C65ul,
    0x4DB26158ul, 0x3AB551CEul, 0xA3BC0074ul, 0xD4BB30E2ul, 0x4ADFA541ul, 0x3DD895D7ul,
    0xA4D1C46Dul, 0xD3D6F4FBul, 0x4369E96Aul, 0x346ED9FCul, 0xAD678846ul, 0xDA60B8D0ul,
    0x44042D73ul, 0x33031DE5ul, 0xAA0A4C5Ful, 0xDD0D7CC9ul, 0x5005713Cul, 0x270241AAul,
    0xBE0B1010ul, 0xC90C2086ul, 0x5768B525ul, 0x206F85B3ul, 0xB966D409ul, 0xCE61E49Ful,
    0x5EDEF90Eul, 0x29D9C998ul, 0xB0D09822ul, 0xC7D7A8B4ul, 0x59B33D17ul, 0x2EB40D81ul,
    0xB7BD5C3Bul, 0xC0BA6CADul, 0xEDB88320ul, 0x9ABFB3B6ul, 0x03B6E20Cul, 0x74B1D29Aul,
    0xEAD54739ul, 0x9DD277AFul, 0x04DB2615ul, 0x73DC1683ul, 0xE3630B12ul, 0x94643B84ul,
    0x0D6D6A3Eul, 0x7A6A5AA8ul, 0xE40ECF0Bul, 0x9309FF9Dul, 0x0A00AE27ul, 0x7D079EB1ul,
    0xF00F9344ul, 0x8708A3D2ul, 0x1E01F268ul, 0x6906C2FEul, 0xF762575Dul, 0x806567CBul,
    0x196C3671ul, 0x6E6B06E7ul, 0xFED41B76ul, 0x89D32BE0ul, 0x10DA7A5Aul, 0x67DD4ACCul,
    0xF9B9DF6Ful, 0x8EBEEFF9ul, 0x17B7BE43ul, 0x60B08ED5ul, 0xD6D6A3E8ul, 0xA1D1937Eul,
    0x38D8C2C4ul, 0x4FDFF252ul, 0xD1BB67F1ul, 0xA6BC5767ul, 0x3FB506DDul, 0x48B2364Bul,
    0xD80D2BDAul, 0xAF0A1B4Cul, 0x36034AF6ul, 0x41047A60ul, 0xDF60EFC3ul, 0xA867DF55ul,
    0x316E8EEFul, 0x4669BE79ul, 0xCB61B38Cul, 0xBC66831Aul, 0x256FD2A0ul, 0x5268E236ul,
    0xCC0C7795ul, 0xBB0B4703ul, 0x220216B9ul, 0x5505262Ful, 0xC5BA3BBEul, 0xB2BD0B28ul,
    0x2BB45A92ul, 0x5CB36A04ul, 0xC2D7FFA7ul, 0xB5D0CF31ul, 0x2CD99E8Bul, 0x5BDEAE1Dul,
    0x9B64C2B0ul, 0xEC63F226ul, 0x756AA39Cul, 0x026D930Aul, 0x9C0906A9ul, 0xEB0E363Ful,
    0x72076785ul, 0x05005713ul, 0x95BF4A82ul, 0xE2B87A14ul, 0x7BB12BAEul, 0x0CB61B38ul,
    0x92D28E9Bul, 0xE5D5BE0Dul, 0x7CDCEFB7ul, 0x0BDBDF21ul, 0x86D3D2D4ul, 0xF1D4E242ul,
    0x68DDB3F8ul, 0x1FDA836Eul, 0x81BE16CDul, 0xF6B9265Bul, 0x6FB077E1ul, 0x18B74777ul,
    0x88085AE6ul, 0xFF0F6A70ul, 0x66063BCAul, 0x11010B5Cul, 0x8F659EFFul, 0xF862AE69ul,
    0x616BFFD3ul, 0x166CCF45ul, 0xA00AE278ul, 0xD70DD2EEul, 0x4E048354ul, 0x3903B3C2ul,
    0xA7672661ul, 0xD06016F7ul, 0x4969474Dul, 0x3E6E77DBul, 0xAED16A4Aul, 0xD9D65ADCul,
    0x40DF0B66ul, 0x37D83BF0ul, 0xA9BCAE53ul, 0xDEBB9EC5ul, 0x47B2CF7Ful, 0x30B5FFE9ul,
    0xBDBDF21Cul, 0xCABAC28Aul, 0x53B39330ul, 0x24B4A3A6ul, 0xBAD03605ul, 0xCDD70693ul,
    0x54DE5729ul, 0x23D967BFul, 0xB3667A2Eul, 0xC4614AB8ul, 0x5D681B02ul, 0x2A6F2B94ul,
    0xB40BBE37ul, 0xC30C8EA1ul, 0x5A05DF1Bul, 0x2D02EF8Dul,
};

static uint32_t twip_crc32_register(uint32_t reg, const uint8_t *data, size_t len)
{
    size_t i;
    for (i = 0; i < len; i++) {
        reg = (reg >> 8) ^ twip_crc32_table[(reg ^ data[i]) & 0xFFu];
    }
    return reg;
}

uint32_t twip_crc32(uint32_t crc, const uint8_t *data, size_t len)
{
    return twip_crc32_register(crc ^ 0xFFFFFFFFul, data, len) ^ 0xFFFFFFFFul;
}

uint32_t twip_frame_crc(uint8_t crc_extra, const uint8_t *frame, size_t len)
{
    uint32_t reg = twip_crc32_register(0xFFFFFFFFul, &crc_extra, 1u);
    return twip_crc32_register(reg, frame, len) ^ 0xFFFFFFFFul;
}

/* ---- COBS ----------------------------------------------------------------------------------- */

size_t twip_cobs_encode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_size)
{
    size_t read = 0;
    size_t write = 1;
    size_t code_pos = 0;
    uint8_t code = 1;
    if (dst_size == 0u) {
        return 0;
    }
    while (read < len) {
        if (src[read] == 0u) {
            dst[code_pos] = code;
            if (write >= dst_size) {
                return 0;
            }
            code_pos = write++;
            code = 1;
        } else {
            if (write >= dst_size) {
                return 0;
            }
            dst[write++] = src[read];
            code++;
            if (code == 0xFFu) {
                dst[code_pos] = code;
                if (write >= dst_size) {
                    return 0;
                }
                code_pos = write++;
                code = 1;
            }
        }
        read++;
    }
    dst[code_pos] = code;
    return write;
}

size_t twip_cobs_decode(const uint8_t *src, size_t len, uint8_t *dst, size_t dst_size)
{
    size_t read = 0;
    size_t write = 0;
    while (read < len) {
        uint8_t code = src[read];
        uint8_t i;
        if (code == 0u || (size_t)code > len - read) {
            return TWIP_COBS_ERROR;
        }
        read++;
        for (i = 1; i < code; i++) {
            uint8_t b = src[read++];
            if (b == 0u || write >= dst_size) {
                return TWIP_COBS_ERROR;
            }
            dst[write++] = b;
        }
        if (code != 0xFFu && read < len) {
            if (write >= dst_size) {
                return TWIP_COBS_ERROR;
            }
            dst[write++] = 0u;
        }
    }
    return write;
}

/* ---- message table lookup ------------------------------------------------------------------ */

static const twip_message_desc_t *twip_find_message(uint8_t msg_id)
{
    size_t i;
    for (i = 0; i < TWIP_MESSAGE_COUNT; i++) {
        if (twip_messages[i].msg_id == msg_id) {
            return &twip_messages[i];
        }
    }
    return NULL;
}

int twip_message_lookup(uint8_t msg_id, uint8_t *payload_len, uint8_t *crc_extra)
{
    const twip_message_desc_t *desc = twip_find_message(msg_id);
    if (desc == NULL) {
        return 0;
    }
    if (payload_len != NULL) {
        *payload_len = desc->payload_len;
    }
    if (crc_extra != NULL) {
        *crc_extra = desc->crc_extra;
    }
    return 1;
}

/* ---- frames ------------------------------------------------------------------------------------- */

size_t twip_frame_encode(uint8_t msg_id, uint8_t seq, const uint8_t *payload, size_t payload_len,
                         uint8_t *out, size_t out_size)
{
    uint8_t frame[TWIP_MAX_FRAME_LEN];
    const twip_message_desc_t *desc = twip_find_message(msg_id);
    size_t n;
    size_t encoded;
    if (desc == NULL || payload_len != desc->payload_len || out_size < 2u) {
        return 0;
    }
    frame[0] = TWIP_PROTOCOL_VERSION;
    frame[1] = msg_id;
    frame[2] = seq;
    memcpy(&frame[TWIP_HEADER_LEN], payload, payload_len);
    n = TWIP_HEADER_LEN + payload_len;
    twip_put_u32(&frame[n], twip_frame_crc(desc->crc_extra, frame, n));
    n += TWIP_CRC_LEN;
    encoded = twip_cobs_encode(frame, n, out, out_size - 1u);
    if (encoded == 0u) {
        return 0;
    }
    out[encoded] = 0u;
    return encoded + 1u;
}

twip_status_t twip_frame_decode(const uint8_t *encoded, size_t len, twip_frame_t *frame)
{
    uint8_t buf[TWIP_MAX_FRAME_LEN];
    const twip_message_desc_t *desc;
    size_t n;
    if (len > TWIP_MAX_ENCODED_LEN) {
        return TWIP_ERR_OVERSIZE;
    }
    n = twip_cobs_decode(encoded, len, buf, sizeof buf);
    if (n == TWIP_COBS_ERROR || n < TWIP_HEADER_LEN + TWIP_CRC_LEN) {
        return TWIP_ERR_FRAMING;
    }
    desc = twip_find_message(buf[1]);
    if (desc == NULL) {
        return TWIP_ERR_UNKNOWN_ID;
    }
    if (twip_frame_crc(desc->crc_extra, buf, n - TWIP_CRC_LEN) != twip_get_u32(&buf[n - TWIP_CRC_LEN])) {
        return TWIP_ERR_CRC;
    }
    if (buf[0] != TWIP_PROTOCOL_VERSION) {
        return TWIP_ERR_VERSION;
    }
    if (n - TWIP_HEADER_LEN - TWIP_CRC_LEN != desc->payload_len) {
        return TWIP_ERR_LENGTH;
    }
    frame->msg_id = buf[1];
    frame->seq = buf[2];
    frame->payload_len = desc->payload_len;
    memcpy(frame->payload, &buf[TWIP_HEADER_LEN], desc->payload_len);
    return TWIP_OK;
}

void twip_receiver_init(twip_receiver_t *rx)
{
    rx->len = 0;
    rx->overflow = 0;
}

twip_status_t twip_receiver_push(twip_receiver_t *rx, uint8_t byte, twip_frame_t *frame)
{
    twip_status_t status;
    if (byte != 0u) {
        if (rx->overflow) {
            return TWIP_PENDING;
        }
        if (rx->len >= sizeof rx->buf) {
            rx->overflow = 1;
            return TWIP_PENDING;
        }
        rx->buf[rx->len++] = byte;
        return TWIP_PENDING;
    }
    if (rx->overflow) {
        rx->overflow = 0;
        rx->len = 0;
        return TWIP_ERR_OVERSIZE;
    }
    if (rx->len == 0u) {
        return TWIP_PENDING; /* idle delimiter */
    }
    status = twip_frame_decode(rx->buf, rx->len, frame);
    rx->len = 0;
    return status;
}

/* ---- CAN ---------------------------------------------------------------------------------------- */

size_t twip_can_pack(uint8_t msg_id, uint8_t seq, const uint8_t *payload, twip_can_frame_t *frames,
                     size_t max_frames)
{
    const twip_message_desc_t *desc = twip_find_message(msg_id);
    size_t part;
    size_t offset = 0;
    if (desc == NULL || max_frames < desc->can_parts) {
        return 0;
    }
    for (part = 0; part < desc->can_parts; part++) {
        uint8_t len = desc->can_part_len[part];
        frames[part].id = (uint16_t)(desc->can_id + part);
        frames[part].dlc = (uint8_t)(len + 1u);
        memset(frames[part].data, 0, sizeof frames[part].data);
        frames[part].data[0] = seq;
        memcpy(&frames[part].data[1], &payload[offset], len);
        offset += len;
    }
    return desc->can_parts;
}

void twip_can_reassembler_init(twip_can_reassembler_t *r)
{
    memset(r, 0, sizeof *r);
}

twip_status_t twip_can_receive(twip_can_reassembler_t *r, uint16_t can_id, const uint8_t *data,
                               uint8_t dlc, twip_frame_t *frame)
{
    size_t index;
    size_t part;
    size_t k;
    size_t offset = 0;
    const twip_message_desc_t *desc = NULL;
    twip_status_t status = TWIP_PENDING;
    uint8_t seq;
    for (index = 0; index < TWIP_MESSAGE_COUNT; index++) {
        if (can_id >= twip_messages[index].can_id &&
            can_id < twip_messages[index].can_id + twip_messages[index].can_parts) {
            desc = &twip_messages[index];
            break;
        }
    }
    if (desc == NULL) {
        return TWIP_ERR_UNKNOWN_ID;
    }
    part = (size_t)(can_id - desc->can_id);
    if (dlc != desc->can_part_len[part] + 1u) {
        return TWIP_ERR_LENGTH;
    }
    seq = data[0];
    if (r->discarding[index] && r->discard_seq[index] == seq) {
        return TWIP_PENDING; /* a part of a sample already counted as torn */
    }
    if (part == 0u) {
        if (r->next_part[index] == 1u && r->seq[index] == seq) {
            return TWIP_PENDING; /* a repeated part 0: keep the first copy */
        }
        if (r->next_part[index] != 0u) {
            status = TWIP_ERR_TORN; /* the previous sample never completed */
        }
        r->discarding[index] = 0;
        r->seq[index] = seq;
    } else if (r->next_part[index] != part || r->seq[index] != seq) {
        r->next_part[index] = 0;
        r->discarding[index] = 1;
        r->discard_seq[index] = seq;
        return TWIP_ERR_TORN;
    }
    for (k = 0; k < part; k++) {
        offset += desc->can_part_len[k];
    }
    memcpy(&r->payload[desc->can_buffer_offset + offset], &data[1], desc->can_part_len[part]);
    r->next_part[index] = (uint8_t)(part + 1u);
    if (r->next_part[index] == desc->can_parts) {
        r->next_part[index] = 0;
        frame->msg_id = desc->msg_id;
        frame->seq = seq;
        frame->payload_len = desc->payload_len;
        memcpy(frame->payload, &r->payload[desc->can_buffer_offset], desc->payload_len);
        return TWIP_OK;
    }
    return status;
}

/* ---- parameters ------------------------------------------------------------------------------ */

const twip_param_desc_t *twip_param_find(uint16_t id)
{
    size_t i;
    for (i = 0; i < TWIP_PARAM_COUNT; ++i) {
        if (twip_params[i].id == id) {
            return &twip_params[i];
        }
    }
    return NULL;
}

int twip_param_value_allowed(const twip_param_desc_t *param, float value)
{
    uint8_t i;
    if (!(value >= param->min && value <= param->max)) { /* also refuses NaN */
        return 0;
    }
    /* the definition keeps an integer parameter's range within +-2^24, so the cast is defined */
    if (param->integer && value != (float)(int32_t)value) {
        return 0;
    }
    if (param->n_allowed == 0u) {
        return 1;
    }
    for (i = 0; i < param->n_allowed; ++i) {
        if (param->allowed[i] == value) {
            return 1;
        }
    }
    return 0;
}

int twip_param_writable_now(const twip_param_desc_t *param, int armed)
{
    return param->writable == TWIP_PARAM_WRITABLE_ALWAYS ||
           (param->writable == TWIP_PARAM_WRITABLE_DISARMED && !armed);
}
