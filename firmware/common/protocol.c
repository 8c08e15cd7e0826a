/* holofc serial protocol v2 (docs/protocol.md); see protocol.h. */
#include "protocol.h"

#include <string.h>

#ifdef __AVR__
#include <avr/pgmspace.h>
#define PROTO_FLASH PROGMEM
#define PROTO_FLASH_U16(p) pgm_read_word(p)
#else
#define PROTO_FLASH
#define PROTO_FLASH_U16(p) (*(p))
#endif

/* ---------------------------------------------------------------- table -- */

typedef struct {
    uint8_t type;
    uint8_t len;
    uint8_t bits; /* payload bits actually used; the rest of LEN*8 is zero padding */
    const char *name;
} proto_info_t;

static const proto_info_t proto_table[] = {
    [PROTO_IX_IMU_DATA] = {PROTO_T_IMU_DATA, PROTO_LEN_IMU_DATA, 4 * 10 + 4 * 8 + 3 * 10,
                           "IMU_DATA"},
    [PROTO_IX_IMU_STATUS] = {PROTO_T_IMU_STATUS, PROTO_LEN_IMU_STATUS, 96, "IMU_STATUS"},
    [PROTO_IX_SPIN_CMD] = {PROTO_T_SPIN_CMD, PROTO_LEN_SPIN_CMD, 4 * 8, "SPIN_CMD"},
    [PROTO_IX_TILT_CMD] = {PROTO_T_TILT_CMD, PROTO_LEN_TILT_CMD, 4 * 10, "TILT_CMD"},
    [PROTO_IX_ARM] = {PROTO_T_ARM, PROTO_LEN_ARM, 16, "ARM"},
    [PROTO_IX_DISARM] = {PROTO_T_DISARM, PROTO_LEN_DISARM, 0, "DISARM"},
    [PROTO_IX_STOP] = {PROTO_T_STOP, PROTO_LEN_STOP, 0, "STOP"},
    [PROTO_IX_UC_STATUS] = {PROTO_T_UC_STATUS, PROTO_LEN_UC_STATUS, 128, "UC_STATUS"},
};

/* The table has one row per enum entry, and each layout fits its LEN. */
PROTO_STATIC_ASSERT(sizeof(proto_table) / sizeof(proto_table[0]) == PROTO_IX_COUNT,
                    table_matches_index_enum);
PROTO_STATIC_ASSERT((4 * 10 + 4 * 8 + 3 * 10 + 7) / 8 == PROTO_LEN_IMU_DATA, imu_data_len);
PROTO_STATIC_ASSERT((4 * 10 + 7) / 8 == PROTO_LEN_TILT_CMD, tilt_cmd_len);
PROTO_STATIC_ASSERT(PROTO_LEN_IMU_STATUS == 1 + 1 + 4 + 2 + 2 + 2, imu_status_len);
PROTO_STATIC_ASSERT(PROTO_LEN_UC_STATUS == 4 + 2 + 2 + 2 + 2 + 2 + 1 + 1, uc_status_len);
PROTO_STATIC_ASSERT(PROTO_LEN_IMU_DATA <= PROTO_MAX_PAYLOAD, max_payload);
PROTO_STATIC_ASSERT(PROTO_MAX_FRAME < 256, frame_len_fits_u8);
PROTO_STATIC_ASSERT(PROTO_DEC_BUF < 256, decoder_offsets_fit_u8);

/* A switch, not a scan of the table: the decoder asks for every candidate header. */
static const proto_info_t *proto_info(uint8_t type)
{
    switch (type) {
    case PROTO_T_IMU_DATA:
        return &proto_table[PROTO_IX_IMU_DATA];
    case PROTO_T_IMU_STATUS:
        return &proto_table[PROTO_IX_IMU_STATUS];
    case PROTO_T_SPIN_CMD:
        return &proto_table[PROTO_IX_SPIN_CMD];
    case PROTO_T_TILT_CMD:
        return &proto_table[PROTO_IX_TILT_CMD];
    case PROTO_T_ARM:
        return &proto_table[PROTO_IX_ARM];
    case PROTO_T_DISARM:
        return &proto_table[PROTO_IX_DISARM];
    case PROTO_T_STOP:
        return &proto_table[PROTO_IX_STOP];
    case PROTO_T_UC_STATUS:
        return &proto_table[PROTO_IX_UC_STATUS];
    default:
        return NULL;
    }
}

int proto_payload_len(uint8_t type)
{
    const proto_info_t *info = proto_info(type);
    return info ? (int)info->len : -1;
}

const char *proto_type_name(uint8_t type)
{
    const proto_info_t *info = proto_info(type);
    return info ? info->name : NULL;
}

/* ------------------------------------------------------------------ CRC -- */

/*
 * The CRC register after shifting byte b through it from zero is linear in b
 * (over GF(2)): entry b is the XOR of the entries of its set bits. Those eight
 * are the poly shifted left (and reduced once it reaches bit 16); the whole
 * table is checked against the bitwise definition by test_protocol.
 */
#define CRC_BIT(b, k, v) (((b) & (1u << (k))) ? (v) : 0u)
#define CRC_E(b)                                                                          \
    (uint16_t)(CRC_BIT(b, 0, 0x1021u) ^ CRC_BIT(b, 1, 0x2042u) ^ CRC_BIT(b, 2, 0x4084u) ^ \
               CRC_BIT(b, 3, 0x8108u) ^ CRC_BIT(b, 4, 0x1231u) ^ CRC_BIT(b, 5, 0x2462u) ^ \
               CRC_BIT(b, 6, 0x48C4u) ^ CRC_BIT(b, 7, 0x9188u))
#define CRC_E4(b) CRC_E(b), CRC_E((b) + 1u), CRC_E((b) + 2u), CRC_E((b) + 3u)
#define CRC_E16(b) CRC_E4(b), CRC_E4((b) + 4u), CRC_E4((b) + 8u), CRC_E4((b) + 12u)
#define CRC_E64(b) CRC_E16(b), CRC_E16((b) + 16u), CRC_E16((b) + 32u), CRC_E16((b) + 48u)

static const uint16_t crc_table[256] PROTO_FLASH = {
    CRC_E64(0u), CRC_E64(64u), CRC_E64(128u), CRC_E64(192u),
};

uint16_t proto_crc16_table_entry(uint8_t i)
{
    return PROTO_FLASH_U16(&crc_table[i]);
}

/* One lookup per byte (the bit-by-bit loop it replaces took ~105 cycles a byte). */
static inline uint16_t crc_step(uint16_t crc, uint8_t byte)
{
    uint8_t ix = (uint8_t)((crc >> 8) ^ byte);
    return (uint16_t)((uint16_t)(crc << 8) ^ PROTO_FLASH_U16(&crc_table[ix]));
}

uint16_t proto_crc16_update(uint16_t crc, uint8_t byte)
{
    return crc_step(crc, byte);
}

uint16_t proto_crc16(const uint8_t *data, size_t len)
{
    uint16_t crc = PROTO_CRC_INIT;
    for (size_t i = 0; i < len; ++i) {
        crc = crc_step(crc, data[i]);
    }
    return crc;
}

/* ---------------------------------------------------------- bit packing -- */

void proto_bits_put(uint8_t *buf, uint16_t *bitpos, uint16_t value, uint8_t nbits)
{
    uint16_t pos = *bitpos;
    while (nbits > 0) {
        uint8_t shift = (uint8_t)(pos & 7u);
        uint8_t room = (uint8_t)(8u - shift);
        uint8_t take = nbits < room ? nbits : room;
        uint8_t chunk = (uint8_t)(value & ((1u << take) - 1u));
        buf[pos >> 3] |= (uint8_t)(chunk << shift);
        value = (uint16_t)(value >> take);
        pos = (uint16_t)(pos + take);
        nbits = (uint8_t)(nbits - take);
    }
    *bitpos = pos;
}

uint16_t proto_bits_get(const uint8_t *buf, uint16_t *bitpos, uint8_t nbits)
{
    uint16_t pos = *bitpos;
    uint16_t value = 0;
    uint8_t done = 0;
    while (done < nbits) {
        uint8_t shift = (uint8_t)(pos & 7u);
        uint8_t room = (uint8_t)(8u - shift);
        uint8_t want = (uint8_t)(nbits - done);
        uint8_t take = want < room ? want : room;
        uint16_t chunk = (uint16_t)(((unsigned)buf[pos >> 3] >> shift) & ((1u << take) - 1u));
        value = (uint16_t)(value | (uint16_t)(chunk << done));
        pos = (uint16_t)(pos + take);
        done = (uint8_t)(done + take);
    }
    *bitpos = pos;
    return value;
}

static void put_u32(uint8_t *buf, uint16_t *pos, uint32_t v)
{
    proto_bits_put(buf, pos, (uint16_t)(v & 0xFFFFu), 16);
    proto_bits_put(buf, pos, (uint16_t)(v >> 16), 16);
}

static uint32_t get_u32(const uint8_t *buf, uint16_t *pos)
{
    uint32_t lo = proto_bits_get(buf, pos, 16);
    uint32_t hi = proto_bits_get(buf, pos, 16);
    return lo | (hi << 16);
}

/* ------------------------------------------------------------- encoding -- */

static bool codes10_ok(const uint16_t *codes, unsigned n)
{
    for (unsigned i = 0; i < n; ++i) {
        if (codes[i] > PROTO_CODE10_MAX) {
            return false;
        }
    }
    return true;
}

proto_result_t proto_encode_payload(const proto_msg_t *msg, uint8_t *payload, uint8_t *len)
{
    const proto_info_t *info = proto_info(msg->type);
    if (info == NULL) {
        return PROTO_ERR_UNKNOWN_TYPE;
    }
    memset(payload, 0, PROTO_MAX_PAYLOAD);
    uint16_t pos = 0;
    switch (msg->type) {
    case PROTO_T_IMU_DATA: {
        const proto_imu_data_t *m = &msg->u.imu_data;
        if (!codes10_ok(m->alpha_code, 4) || !codes10_ok(m->gyro_code, 3)) {
            return PROTO_ERR_RANGE;
        }
        for (unsigned i = 0; i < 4; ++i) {
            proto_bits_put(payload, &pos, m->alpha_code[i], PROTO_ALPHA_BITS);
        }
        for (unsigned i = 0; i < 4; ++i) {
            proto_bits_put(payload, &pos, m->spin_code[i], PROTO_SPIN_BITS);
        }
        for (unsigned i = 0; i < 3; ++i) {
            proto_bits_put(payload, &pos, m->gyro_code[i], PROTO_GYRO_BITS);
        }
        break;
    }
    case PROTO_T_IMU_STATUS: {
        const proto_imu_status_t *m = &msg->u.imu_status;
        proto_bits_put(payload, &pos, m->reset_cause, 8);
        proto_bits_put(payload, &pos, m->fw_version, 8);
        put_u32(payload, &pos, m->uptime_ms);
        proto_bits_put(payload, &pos, m->i2c_errors, 16);
        proto_bits_put(payload, &pos, m->adc_overruns, 16);
        proto_bits_put(payload, &pos, m->frames_sent, 16);
        break;
    }
    case PROTO_T_SPIN_CMD:
        for (unsigned i = 0; i < 4; ++i) {
            proto_bits_put(payload, &pos, msg->u.spin_cmd.spin_code[i], PROTO_SPIN_BITS);
        }
        break;
    case PROTO_T_TILT_CMD:
        if (!codes10_ok(msg->u.tilt_cmd.alpha_code, 4)) {
            return PROTO_ERR_RANGE;
        }
        for (unsigned i = 0; i < 4; ++i) {
            proto_bits_put(payload, &pos, msg->u.tilt_cmd.alpha_code[i], PROTO_ALPHA_BITS);
        }
        break;
    case PROTO_T_ARM:
        if (msg->u.arm.magic[0] != PROTO_ARM_MAGIC0 || msg->u.arm.magic[1] != PROTO_ARM_MAGIC1) {
            return PROTO_ERR_RANGE;
        }
        proto_bits_put(payload, &pos, msg->u.arm.magic[0], 8);
        proto_bits_put(payload, &pos, msg->u.arm.magic[1], 8);
        break;
    case PROTO_T_DISARM:
    case PROTO_T_STOP:
        break;
    case PROTO_T_UC_STATUS: {
        const proto_uc_status_t *m = &msg->u.uc_status;
        if (m->state >= PROTO_UC_STATE_COUNT || m->rc_kill > 1u) {
            return PROTO_ERR_RANGE;
        }
        proto_bits_put(payload, &pos, m->state, 8);
        proto_bits_put(payload, &pos, m->reset_cause, 8);
        proto_bits_put(payload, &pos, m->fw_version, 8);
        proto_bits_put(payload, &pos, m->last_rx_seq, 8);
        proto_bits_put(payload, &pos, m->rx_ok, 16);
        proto_bits_put(payload, &pos, m->rx_crc_errors, 16);
        proto_bits_put(payload, &pos, m->timeouts, 16);
        proto_bits_put(payload, &pos, m->i2c_errors, 16);
        proto_bits_put(payload, &pos, m->vbat_mv, 16);
        proto_bits_put(payload, &pos, m->rc_kill, 8);
        proto_bits_put(payload, &pos, m->kills, 8);
        break;
    }
    default:
        return PROTO_ERR_UNKNOWN_TYPE;
    }
    /* A layout that does not fill exactly the table's bit count is a bug here. */
    if (pos != info->bits) {
        return PROTO_ERR_LENGTH;
    }
    *len = info->len;
    return PROTO_OK;
}

proto_result_t proto_encode_frame(const proto_msg_t *msg, uint8_t *out, size_t cap,
                                  size_t *frame_len)
{
    uint8_t payload[PROTO_MAX_PAYLOAD];
    uint8_t len = 0;
    proto_result_t r = proto_encode_payload(msg, payload, &len);
    if (r != PROTO_OK) {
        return r;
    }
    size_t total = PROTO_OVERHEAD + (size_t)len;
    if (cap < total) {
        return PROTO_ERR_CAPACITY;
    }
    out[0] = PROTO_SYNC0;
    out[1] = PROTO_SYNC1;
    out[2] = PROTO_VERSION;
    out[3] = msg->type;
    out[4] = msg->seq;
    out[5] = len;
    memcpy(&out[PROTO_HEADER_LEN], payload, len);
    /* CRC over VERSION..PAYLOAD, sent high byte first. */
    uint16_t crc = proto_crc16(&out[2], (size_t)PROTO_HEADER_LEN - 2u + len);
    out[PROTO_HEADER_LEN + len] = (uint8_t)(crc >> 8);
    out[PROTO_HEADER_LEN + len + 1u] = (uint8_t)(crc & 0xFFu);
    *frame_len = total;
    return PROTO_OK;
}

static proto_result_t encode_typed(uint8_t type, uint8_t seq, const void *body, size_t body_size,
                                   uint8_t *out, size_t cap, size_t *frame_len)
{
    proto_msg_t msg;
    memset(&msg, 0, sizeof msg);
    msg.type = type;
    msg.seq = seq;
    if (body_size > 0) {
        memcpy(&msg.u, body, body_size);
    }
    return proto_encode_frame(&msg, out, cap, frame_len);
}

proto_result_t proto_encode_imu_data(const proto_imu_data_t *m, uint8_t seq, uint8_t *out,
                                     size_t cap, size_t *frame_len)
{
    return encode_typed(PROTO_T_IMU_DATA, seq, m, sizeof *m, out, cap, frame_len);
}

proto_result_t proto_encode_imu_status(const proto_imu_status_t *m, uint8_t seq, uint8_t *out,
                                       size_t cap, size_t *frame_len)
{
    return encode_typed(PROTO_T_IMU_STATUS, seq, m, sizeof *m, out, cap, frame_len);
}

proto_result_t proto_encode_spin_cmd(const proto_spin_cmd_t *m, uint8_t seq, uint8_t *out,
                                     size_t cap, size_t *frame_len)
{
    return encode_typed(PROTO_T_SPIN_CMD, seq, m, sizeof *m, out, cap, frame_len);
}

proto_result_t proto_encode_tilt_cmd(const proto_tilt_cmd_t *m, uint8_t seq, uint8_t *out,
                                     size_t cap, size_t *frame_len)
{
    return encode_typed(PROTO_T_TILT_CMD, seq, m, sizeof *m, out, cap, frame_len);
}

proto_result_t proto_encode_arm(uint8_t seq, uint8_t *out, size_t cap, size_t *frame_len)
{
    const proto_arm_t arm = {{PROTO_ARM_MAGIC0, PROTO_ARM_MAGIC1}};
    return encode_typed(PROTO_T_ARM, seq, &arm, sizeof arm, out, cap, frame_len);
}

proto_result_t proto_encode_disarm(uint8_t seq, uint8_t *out, size_t cap, size_t *frame_len)
{
    return encode_typed(PROTO_T_DISARM, seq, NULL, 0, out, cap, frame_len);
}

proto_result_t proto_encode_stop(uint8_t seq, uint8_t *out, size_t cap, size_t *frame_len)
{
    return encode_typed(PROTO_T_STOP, seq, NULL, 0, out, cap, frame_len);
}

proto_result_t proto_encode_uc_status(const proto_uc_status_t *m, uint8_t seq, uint8_t *out,
                                      size_t cap, size_t *frame_len)
{
    return encode_typed(PROTO_T_UC_STATUS, seq, m, sizeof *m, out, cap, frame_len);
}

/* ------------------------------------------------------------- decoding -- */

proto_result_t proto_decode_payload(uint8_t type, const uint8_t *payload, uint8_t len,
                                    proto_msg_t *msg)
{
    const proto_info_t *info = proto_info(type);
    if (info == NULL) {
        return PROTO_ERR_UNKNOWN_TYPE;
    }
    if (len != info->len) {
        return PROTO_ERR_LENGTH;
    }
    msg->type = type;
    memset(&msg->u, 0, sizeof msg->u);
    uint16_t pos = 0;
    switch (type) {
    case PROTO_T_IMU_DATA: {
        proto_imu_data_t *m = &msg->u.imu_data;
        for (unsigned i = 0; i < 4; ++i) {
            m->alpha_code[i] = proto_bits_get(payload, &pos, PROTO_ALPHA_BITS);
        }
        for (unsigned i = 0; i < 4; ++i) {
            m->spin_code[i] = (uint8_t)proto_bits_get(payload, &pos, PROTO_SPIN_BITS);
        }
        for (unsigned i = 0; i < 3; ++i) {
            m->gyro_code[i] = proto_bits_get(payload, &pos, PROTO_GYRO_BITS);
        }
        break;
    }
    case PROTO_T_IMU_STATUS: {
        proto_imu_status_t *m = &msg->u.imu_status;
        m->reset_cause = (uint8_t)proto_bits_get(payload, &pos, 8);
        m->fw_version = (uint8_t)proto_bits_get(payload, &pos, 8);
        m->uptime_ms = get_u32(payload, &pos);
        m->i2c_errors = proto_bits_get(payload, &pos, 16);
        m->adc_overruns = proto_bits_get(payload, &pos, 16);
        m->frames_sent = proto_bits_get(payload, &pos, 16);
        break;
    }
    case PROTO_T_SPIN_CMD:
        for (unsigned i = 0; i < 4; ++i) {
            msg->u.spin_cmd.spin_code[i] = (uint8_t)proto_bits_get(payload, &pos, 8);
        }
        break;
    case PROTO_T_TILT_CMD:
        for (unsigned i = 0; i < 4; ++i) {
            msg->u.tilt_cmd.alpha_code[i] = proto_bits_get(payload, &pos, PROTO_ALPHA_BITS);
        }
        break;
    case PROTO_T_ARM:
        msg->u.arm.magic[0] = (uint8_t)proto_bits_get(payload, &pos, 8);
        msg->u.arm.magic[1] = (uint8_t)proto_bits_get(payload, &pos, 8);
        /* The magic keeps a stray 2-byte payload from arming the motors. */
        if (msg->u.arm.magic[0] != PROTO_ARM_MAGIC0 || msg->u.arm.magic[1] != PROTO_ARM_MAGIC1) {
            return PROTO_ERR_RANGE;
        }
        break;
    case PROTO_T_DISARM:
    case PROTO_T_STOP:
        break;
    case PROTO_T_UC_STATUS: {
        proto_uc_status_t *m = &msg->u.uc_status;
        m->state = (uint8_t)proto_bits_get(payload, &pos, 8);
        m->reset_cause = (uint8_t)proto_bits_get(payload, &pos, 8);
        m->fw_version = (uint8_t)proto_bits_get(payload, &pos, 8);
        m->last_rx_seq = (uint8_t)proto_bits_get(payload, &pos, 8);
        m->rx_ok = proto_bits_get(payload, &pos, 16);
        m->rx_crc_errors = proto_bits_get(payload, &pos, 16);
        m->timeouts = proto_bits_get(payload, &pos, 16);
        m->i2c_errors = proto_bits_get(payload, &pos, 16);
        m->vbat_mv = proto_bits_get(payload, &pos, 16);
        m->rc_kill = (uint8_t)proto_bits_get(payload, &pos, 8);
        m->kills = (uint8_t)proto_bits_get(payload, &pos, 8);
        if (m->state >= PROTO_UC_STATE_COUNT || m->rc_kill > 1u) {
            return PROTO_ERR_RANGE;
        }
        break;
    }
    default:
        return PROTO_ERR_UNKNOWN_TYPE;
    }
    /* Padding bits after the last field must be zero. */
    while (pos < (uint16_t)(len * 8u)) {
        uint8_t n = (uint8_t)((len * 8u - pos) > 8u ? 8u : (len * 8u - pos));
        if (proto_bits_get(payload, &pos, n) != 0) {
            return PROTO_ERR_PADDING;
        }
    }
    return PROTO_OK;
}

/* -------------------------------------------------------------- decoder -- */

const char *const proto_counter_names[PROTO_COUNTER_COUNT] = {
    "ok",       "crc_errors", "resyncs",          "garbage_bytes", "lost",       "duplicates",
    "oversize", "bad_length", "version_mismatch", "unknown_type",  "bad_payload",
};

uint32_t proto_counter_get(const proto_counters_t *c, unsigned index)
{
    const uint32_t *v = &c->ok; /* the struct is PROTO_COUNTER_COUNT u32s, asserted above */
    return index < PROTO_COUNTER_COUNT ? v[index] : 0u;
}

void proto_decoder_init(proto_decoder_t *d)
{
    memset(d, 0, sizeof *d);
}

/* Removes the first n buffered bytes (the start moves: no copy). */
static void dec_shift(proto_decoder_t *d, uint8_t n)
{
    d->len = (uint8_t)(d->len - n);
    d->start = d->len == 0 ? 0u : (uint8_t)(d->start + n);
    d->need = 0; /* a new candidate: parse it */
}

/*
 * A byte skipped while hunting for SYNC0 SYNC1. A hunt counts one resync at
 * its first skipped byte (as the Python codec does, so trailing garbage at
 * the end of a stream counts too).
 */
static void dec_skip(proto_decoder_t *d)
{
    d->c.garbage_bytes++;
    if (!d->hunting) {
        d->hunting = true;
        d->c.resyncs++;
    }
    dec_shift(d, 1);
}

/*
 * A bad header or CRC: drop SYNC0 only and hunt again from the next byte, so a
 * corrupted header cannot swallow the good frame behind it. The dropped SYNC0
 * is garbage and starts a new hunt (SYNC0 SYNC1 was just found: not hunting).
 * A start tried on bytes shared with the last good frame (rule 6) is dropped
 * silently: those bytes were counted with that frame.
 */
static void dec_reject(proto_decoder_t *d, uint32_t *reason)
{
    if (d->shared > 0) {
        d->shared--;
        dec_shift(d, 1);
        return;
    }
    (*reason)++;
    dec_skip(d);
}

/* DISARM and STOP only ever stop the motors: a repeated SEQ does not drop them, so the
 * first frame of a restarted host (SEQ 0 again) is never lost (rule 4). */
static bool never_duplicate(uint8_t type)
{
    return type == PROTO_T_DISARM || type == PROTO_T_STOP;
}

static void dec_accept(proto_decoder_t *d, const uint8_t *f, uint8_t frame_len,
                       proto_frame_cb cb, void *ctx)
{
    uint8_t type = f[3];
    uint8_t seq = f[4];
    uint8_t len = f[5];
    proto_msg_t msg;
    proto_result_t r = proto_decode_payload(type, &f[PROTO_HEADER_LEN], len, &msg);
    /*
     * A good CRC consumes the whole frame, except that its last bytes, when they read
     * SYNC0 (SYNC1), may also start the next frame: a frame cut short by exactly those
     * bytes was completed by the next frame's sync (rule 6).
     */
    uint8_t shared = 0;
    if (f[frame_len - 2u] == PROTO_SYNC0 && f[frame_len - 1u] == PROTO_SYNC1) {
        shared = 2;
    } else if (f[frame_len - 1u] == PROTO_SYNC0) {
        shared = 1;
    }
    dec_shift(d, (uint8_t)(frame_len - shared));
    d->shared = shared;
    /*
     * Every CRC-good frame carries the sender's SEQ, whatever its TYPE or
     * payload: sequence first, so an unknown or bad frame is not counted lost.
     */
    if (d->have_last_seq) {
        if (seq != d->last_seq) {
            d->c.lost += (uint8_t)(seq - d->last_seq - 1u); /* mod 256 */
        } else if (!never_duplicate(type)) {
            d->c.duplicates++;
            return;
        }
    }
    d->have_last_seq = true;
    d->last_seq = seq;
    if (r == PROTO_ERR_UNKNOWN_TYPE) {
        d->c.unknown_type++;
        return;
    }
    if (r != PROTO_OK) {
        d->c.bad_payload++;
        return;
    }
    d->c.ok++;
    msg.seq = seq;
    if (cb != NULL) {
        cb(ctx, &msg);
    }
}

/* Parses as many frames as the buffer holds; returns when more bytes are needed. */
static void dec_parse(proto_decoder_t *d, proto_frame_cb cb, void *ctx)
{
    for (;;) {
        const uint8_t *f = &d->buf[d->start];
        if (d->len == 0) {
            return;
        }
        if (d->shared > 0) {
            /* bytes of the last good frame: a start only if they read SYNC0 SYNC1 */
            if (f[0] != PROTO_SYNC0 || (d->len >= 2 && f[1] != PROTO_SYNC1)) {
                d->shared--;
                dec_shift(d, 1);
                continue;
            }
            if (d->len < 2) {
                return;
            }
        } else {
            if (f[0] != PROTO_SYNC0) {
                dec_skip(d);
                continue;
            }
            if (d->len < 2) {
                return;
            }
            if (f[1] != PROTO_SYNC1) {
                dec_skip(d); /* the SYNC0 was not a sync; the next byte may be */
                continue;
            }
            d->hunting = false; /* SYNC0 SYNC1: the hunt, if any, ends here */
        }
        if (d->len < PROTO_HEADER_LEN) {
            return;
        }
        uint8_t version = f[2];
        uint8_t type = f[3];
        uint8_t len = f[5];
        if (version != PROTO_VERSION) {
            dec_reject(d, &d->c.version_mismatch);
            continue;
        }
        if (len > PROTO_MAX_PAYLOAD) {
            dec_reject(d, &d->c.oversize);
            continue;
        }
        int want = proto_payload_len(type);
        if (want < 0) {
            /* An unknown TYPE is refused at its header, not after LEN + 8 bytes: a junk
             * header (a bit flip, line noise) waiting for its length would hold back the
             * frames behind it, a STOP included, until more bytes came; a host that is
             * stopping sends none (issue 24). Hunt from the next byte at once. */
            dec_reject(d, &d->c.unknown_type);
            continue;
        }
        if ((uint8_t)want != len) {
            dec_reject(d, &d->c.bad_length);
            continue;
        }
        uint8_t frame_len = (uint8_t)(PROTO_OVERHEAD + len);
        if (d->len < frame_len) {
            d->need = frame_len; /* the header is fine: judged again when complete */
            return;
        }
        uint16_t crc = proto_crc16(&f[2], (size_t)PROTO_HEADER_LEN - 2u + len);
        uint16_t got = (uint16_t)(((uint16_t)f[PROTO_HEADER_LEN + len] << 8) |
                                  f[PROTO_HEADER_LEN + len + 1u]);
        if (crc != got) {
            dec_reject(d, &d->c.crc_errors);
            continue;
        }
        dec_accept(d, f, frame_len, cb, ctx);
    }
}

void proto_decoder_feed(proto_decoder_t *d, const uint8_t *data, size_t n, proto_frame_cb cb,
                        void *ctx)
{
    for (size_t i = 0; i < n; ++i) {
        /* dec_parse leaves at most one incomplete candidate (< PROTO_MAX_FRAME bytes) */
        if (d->start + d->len == PROTO_DEC_BUF) {
            memmove(d->buf, &d->buf[d->start], d->len);
            d->start = 0;
        }
        d->buf[d->start + d->len] = data[i];
        d->len++;
        if (d->len >= d->need) {
            dec_parse(d, cb, ctx);
        }
    }
}
