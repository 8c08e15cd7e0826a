/*
 * Protocol module, host tests. Expected bytes were worked out by hand from
 * docs/protocol.md (bit positions) and checked with Python's binascii.crc_hqx
 * (CRC-16/CCITT-FALSE with init 0xFFFF), an implementation independent of ours.
 */
#include <string.h>

#include "../common/protocol.h"
#include "check.h"

typedef struct {
    proto_msg_t msgs[64];
    size_t n;
} sink_t;

static void sink_cb(void *ctx, const proto_msg_t *m)
{
    sink_t *s = (sink_t *)ctx;
    if (s->n < sizeof s->msgs / sizeof s->msgs[0]) {
        s->msgs[s->n] = *m;
    }
    s->n++;
}

static size_t hex_to_bytes(const char *hex, uint8_t *out)
{
    size_t n = 0;
    unsigned v;
    while (*hex) {
        if (*hex == ' ') {
            hex++;
            continue;
        }
        if (sscanf(hex, "%2x", &v) != 1) {
            break;
        }
        out[n++] = (uint8_t)v;
        hex += 2;
    }
    return n;
}

static bool bytes_eq(const uint8_t *a, size_t na, const char *hex)
{
    uint8_t b[PROTO_MAX_FRAME * 4];
    size_t nb = hex_to_bytes(hex, b);
    return na == nb && memcmp(a, b, na) == 0;
}

/* The definition, one bit at a time (MSB first, poly 0x1021). */
static uint16_t crc_bitwise_update(uint16_t crc, uint8_t byte)
{
    crc ^= (uint16_t)((uint16_t)byte << 8);
    for (uint8_t i = 0; i < 8; ++i) {
        bool carry = (crc & 0x8000u) != 0u;
        crc = (uint16_t)((unsigned)crc << 1);
        if (carry) {
            crc = (uint16_t)(crc ^ PROTO_CRC_POLY);
        }
    }
    return crc;
}

static void test_crc(void)
{
    const uint8_t check[] = "123456789";
    CHECK_EQ(proto_crc16(check, 9), 0x29B1);
    CHECK_EQ(proto_crc16(check, 0), 0xFFFF);
    /* the table is the bitwise register of each byte, and the update agrees from every
     * register value for every byte */
    for (unsigned b = 0; b < 256; ++b) {
        CHECK_EQ(proto_crc16_table_entry((uint8_t)b), crc_bitwise_update(0, (uint8_t)b));
    }
    for (uint32_t reg = 0; reg < 0x10000u; reg += 251u) {
        for (unsigned b = 0; b < 256; ++b) {
            uint16_t want = crc_bitwise_update((uint16_t)reg, (uint8_t)b);
            if (proto_crc16_update((uint16_t)reg, (uint8_t)b) != want) {
                CHECK_EQ(proto_crc16_update((uint16_t)reg, (uint8_t)b), want);
                return;
            }
        }
    }
}

static void test_bits(void)
{
    uint8_t buf[4] = {0};
    uint16_t pos = 0;
    proto_bits_put(buf, &pos, 0x3FF, 10);
    proto_bits_put(buf, &pos, 0x5, 3);
    proto_bits_put(buf, &pos, 0xABCD, 16);
    CHECK_EQ(pos, 29);
    /* bits 0-9 ones, 10-12 = 101, 13-28 = 0xABCD LSB first */
    CHECK_EQ(buf[0], 0xFF);
    CHECK_EQ(buf[1], (0x03 | (0x5 << 2) | ((0xABCD & 0x7) << 5)));
    pos = 0;
    CHECK_EQ(proto_bits_get(buf, &pos, 10), 0x3FF);
    CHECK_EQ(proto_bits_get(buf, &pos, 3), 0x5);
    CHECK_EQ(proto_bits_get(buf, &pos, 16), 0xABCD);
}

static void test_encode_known_frames(void)
{
    uint8_t f[PROTO_MAX_FRAME];
    size_t n = 0;

    CHECK_EQ(proto_encode_disarm(0, f, sizeof f, &n), PROTO_OK);
    CHECK(bytes_eq(f, n, "a5 5a 03 21 00 00 ae ea"));
    CHECK_EQ(proto_encode_stop(7, f, sizeof f, &n), PROTO_OK);
    CHECK(bytes_eq(f, n, "a5 5a 03 22 07 00 6e 2d"));
    CHECK_EQ(proto_encode_arm(255, f, sizeof f, &n), PROTO_OK);
    CHECK(bytes_eq(f, n, "a5 5a 03 20 ff 02 41 52 a9 cd"));

    /* alpha 1,2,3,4 at bits 0, 10, 20, 30: 01 08 30 00 01 */
    proto_tilt_cmd_t tilt = {{1, 2, 3, 4}};
    CHECK_EQ(proto_encode_tilt_cmd(&tilt, 3, f, sizeof f, &n), PROTO_OK);
    CHECK(bytes_eq(f, n, "a5 5a 03 11 03 05 01 08 30 00 01 2e c4"));

    proto_spin_cmd_t spin = {{10, 20, 30, 255}};
    CHECK_EQ(proto_encode_spin_cmd(&spin, 9, f, sizeof f, &n), PROTO_OK);
    CHECK(bytes_eq(f, n, "a5 5a 03 10 09 04 0a 14 1e ff c6 50"));

    /* IMU_DATA: alpha0 = 1023 -> bits 0..9; gyro Z = 1023 -> bits 92..101. */
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = PROTO_T_IMU_DATA;
    m.u.imu_data.alpha_code[0] = 1023;
    m.u.imu_data.gyro_code[2] = 1023;
    uint8_t p[PROTO_MAX_PAYLOAD];
    uint8_t len = 0;
    CHECK_EQ(proto_encode_payload(&m, p, &len), PROTO_OK);
    CHECK(bytes_eq(p, len, "ff 03 00 00 00 00 00 00 00 00 00 f0 3f"));

    /* IMU_STATUS and UC_STATUS: little-endian multi-byte fields. */
    memset(&m, 0, sizeof m);
    m.type = PROTO_T_IMU_STATUS;
    m.u.imu_status.reset_cause = 0x08;
    m.u.imu_status.fw_version = 1;
    m.u.imu_status.uptime_ms = 0x12345678u;
    m.u.imu_status.i2c_errors = 0x0102;
    m.u.imu_status.adc_overruns = 0x0304;
    m.u.imu_status.frames_sent = 0xFFFE;
    CHECK_EQ(proto_encode_payload(&m, p, &len), PROTO_OK);
    CHECK(bytes_eq(p, len, "08 01 78 56 34 12 02 01 04 03 fe ff"));

    memset(&m, 0, sizeof m);
    m.type = PROTO_T_UC_STATUS;
    m.u.uc_status.state = PROTO_UC_STOPPED_TIMEOUT;
    m.u.uc_status.reset_cause = 0x01;
    m.u.uc_status.fw_version = 1;
    m.u.uc_status.last_rx_seq = 0x7F;
    m.u.uc_status.rx_ok = 0x1234;
    m.u.uc_status.rx_crc_errors = 2;
    m.u.uc_status.timeouts = 3;
    m.u.uc_status.i2c_errors = 0x0405;
    m.u.uc_status.vbat_mv = 15234; /* 0x3b82 */
    m.u.uc_status.rc_kill = 1;
    m.u.uc_status.kills = 0xFE;
    CHECK_EQ(proto_encode_payload(&m, p, &len), PROTO_OK);
    CHECK(bytes_eq(p, len, "02 01 01 7f 34 12 02 00 03 00 05 04 82 3b 01 fe"));
}

static void test_encode_refuses(void)
{
    uint8_t f[PROTO_MAX_FRAME];
    size_t n = 0;
    proto_tilt_cmd_t tilt = {{1024, 0, 0, 0}};
    CHECK_EQ(proto_encode_tilt_cmd(&tilt, 0, f, sizeof f, &n), PROTO_ERR_RANGE);
    proto_uc_status_t st;
    memset(&st, 0, sizeof st);
    st.state = 5;
    CHECK_EQ(proto_encode_uc_status(&st, 0, f, sizeof f, &n), PROTO_ERR_RANGE);
    st.state = PROTO_UC_STOPPED_KILL;
    st.rc_kill = 2;
    CHECK_EQ(proto_encode_uc_status(&st, 0, f, sizeof f, &n), PROTO_ERR_RANGE);
    CHECK_EQ(proto_encode_disarm(0, f, 7, &n), PROTO_ERR_CAPACITY);
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = 0x7F;
    CHECK_EQ(proto_encode_frame(&m, f, sizeof f, &n), PROTO_ERR_UNKNOWN_TYPE);
}

static void test_roundtrip_all_types(void)
{
    static const uint8_t types[] = {PROTO_T_IMU_DATA, PROTO_T_IMU_STATUS, PROTO_T_SPIN_CMD,
                                    PROTO_T_TILT_CMD, PROTO_T_ARM,        PROTO_T_DISARM,
                                    PROTO_T_STOP,     PROTO_T_UC_STATUS};
    CHECK_EQ(sizeof types, PROTO_IX_COUNT);
    proto_decoder_t d;
    proto_decoder_init(&d);
    sink_t sink = {.n = 0};
    for (unsigned i = 0; i < sizeof types; ++i) {
        proto_msg_t m;
        memset(&m, 0, sizeof m);
        m.type = types[i];
        m.seq = (uint8_t)i;
        if (m.type == PROTO_T_ARM) {
            m.u.arm.magic[0] = PROTO_ARM_MAGIC0;
            m.u.arm.magic[1] = PROTO_ARM_MAGIC1;
        } else if (m.type == PROTO_T_IMU_DATA) {
            for (unsigned k = 0; k < 4; ++k) {
                m.u.imu_data.alpha_code[k] = (uint16_t)(1023 - 100 * k);
                m.u.imu_data.spin_code[k] = (uint8_t)(200 + k);
            }
            for (unsigned k = 0; k < 3; ++k) {
                m.u.imu_data.gyro_code[k] = (uint16_t)(511 + k);
            }
        } else if (m.type == PROTO_T_UC_STATUS) {
            m.u.uc_status.state = PROTO_UC_ARMED;
            m.u.uc_status.rx_ok = 65535;
        }
        uint8_t f[PROTO_MAX_FRAME];
        size_t n = 0;
        CHECK_EQ(proto_encode_frame(&m, f, sizeof f, &n), PROTO_OK);
        CHECK_EQ(n, PROTO_OVERHEAD + (size_t)proto_payload_len(m.type));
        size_t before = sink.n;
        /* byte by byte: the decoder must not care how the stream is cut */
        for (size_t k = 0; k < n; ++k) {
            proto_decoder_feed(&d, &f[k], 1, sink_cb, &sink);
        }
        CHECK_EQ(sink.n, before + 1);
        CHECK_EQ(sink.msgs[before].type, m.type);
        CHECK_EQ(sink.msgs[before].seq, m.seq);
        CHECK(memcmp(&sink.msgs[before].u, &m.u, sizeof m.u) == 0);
        CHECK(proto_type_name(m.type) != NULL);
    }
    CHECK_EQ(d.c.ok, sizeof types);
    CHECK_EQ(d.c.lost, 0);
    CHECK_EQ(d.c.resyncs, 0);
}

static size_t frame(uint8_t *out, uint8_t type, uint8_t seq)
{
    size_t n = 0;
    proto_msg_t m;
    memset(&m, 0, sizeof m);
    m.type = type;
    m.seq = seq;
    if (type == PROTO_T_ARM) {
        m.u.arm.magic[0] = PROTO_ARM_MAGIC0;
        m.u.arm.magic[1] = PROTO_ARM_MAGIC1;
    }
    if (proto_encode_frame(&m, out, PROTO_MAX_FRAME, &n) != PROTO_OK) {
        return 0;
    }
    return n;
}

static void test_garbage_and_resync(void)
{
    uint8_t s[128];
    size_t n = 0;
    s[n++] = 0x00;
    s[n++] = PROTO_SYNC0; /* a lone SYNC0 followed by a non-SYNC1 */
    s[n++] = 0x13;
    n += frame(&s[n], PROTO_T_DISARM, 1);
    s[n++] = PROTO_SYNC0; /* SYNC0 SYNC0 SYNC1: the second one is the frame */
    n += frame(&s[n], PROTO_T_STOP, 2);
    proto_decoder_t d;
    proto_decoder_init(&d);
    sink_t sink = {.n = 0};
    proto_decoder_feed(&d, s, n, sink_cb, &sink);
    CHECK_EQ(sink.n, 2);
    CHECK_EQ(sink.msgs[0].type, PROTO_T_DISARM);
    CHECK_EQ(sink.msgs[1].type, PROTO_T_STOP);
    CHECK_EQ(d.c.garbage_bytes, 4);
    CHECK_EQ(d.c.resyncs, 2);
    CHECK_EQ(d.c.ok, 2);
}

static void test_bad_crc_drops_only_sync0(void)
{
    /*
     * A SPIN_CMD whose payload carries a complete DISARM frame: with a bad CRC
     * the decoder drops SYNC0 only and finds the DISARM inside.
     */
    uint8_t inner[PROTO_MAX_FRAME];
    size_t ni = frame(inner, PROTO_T_DISARM, 5); /* 8 bytes */
    uint8_t s[64];
    size_t n = 0;
    s[n++] = PROTO_SYNC0;
    s[n++] = PROTO_SYNC1;
    s[n++] = PROTO_VERSION;
    s[n++] = PROTO_T_TILT_CMD;
    s[n++] = 4;
    s[n++] = PROTO_LEN_TILT_CMD;
    memcpy(&s[n], inner, 5); /* 5 payload bytes = the start of the DISARM */
    n += 5;
    s[n++] = inner[5]; /* "CRC" = rest of the DISARM */
    s[n++] = inner[6];
    s[n++] = inner[7];
    CHECK_EQ(n, 6 + 5 + 3);
    CHECK_EQ(ni, 8);
    n += frame(&s[n], PROTO_T_STOP, 6);
    proto_decoder_t d;
    proto_decoder_init(&d);
    sink_t sink = {.n = 0};
    proto_decoder_feed(&d, s, n, sink_cb, &sink);
    CHECK_EQ(d.c.crc_errors, 1);
    CHECK_EQ(sink.n, 2);
    CHECK_EQ(sink.msgs[0].type, PROTO_T_DISARM);
    CHECK_EQ(sink.msgs[0].seq, 5);
    CHECK_EQ(sink.msgs[1].type, PROTO_T_STOP);
    CHECK_EQ(d.c.lost, 0);
}

static void test_bad_headers_do_not_swallow(void)
{
    struct {
        uint8_t version, type, len;
        size_t counter_index;
    } cases[] = {
        {0x01, PROTO_T_DISARM, 0, 8},            /* version_mismatch (the v1 protocol) */
        {PROTO_VERSION, PROTO_T_DISARM, 33, 6},  /* oversize */
        {PROTO_VERSION, PROTO_T_SPIN_CMD, 5, 7}, /* bad_length */
    };
    CHECK(strcmp(proto_counter_names[8], "version_mismatch") == 0);
    CHECK(strcmp(proto_counter_names[6], "oversize") == 0);
    CHECK(strcmp(proto_counter_names[7], "bad_length") == 0);
    for (unsigned c = 0; c < sizeof cases / sizeof cases[0]; ++c) {
        uint8_t s[64];
        size_t n = 0;
        s[n++] = PROTO_SYNC0;
        s[n++] = PROTO_SYNC1;
        s[n++] = cases[c].version;
        s[n++] = cases[c].type;
        s[n++] = 0;
        s[n++] = cases[c].len;
        /* the good frame right behind the bad header */
        n += frame(&s[n], PROTO_T_STOP, 1);
        proto_decoder_t d;
        proto_decoder_init(&d);
        sink_t sink = {.n = 0};
        proto_decoder_feed(&d, s, n, sink_cb, &sink);
        CHECK_EQ(proto_counter_get(&d.c, (unsigned)cases[c].counter_index), 1);
        CHECK_EQ(sink.n, 1);
        CHECK_EQ(sink.msgs[0].type, PROTO_T_STOP);
        CHECK_EQ(d.c.crc_errors, 0);
        CHECK_EQ(d.c.resyncs, 1); /* the hunt after the dropped SYNC0 skipped 5 bytes */
    }
}

static void put_raw_frame(uint8_t *s, size_t *n, uint8_t type, uint8_t seq, const uint8_t *p,
                          uint8_t len)
{
    size_t k = *n;
    s[k++] = PROTO_SYNC0;
    s[k++] = PROTO_SYNC1;
    s[k++] = PROTO_VERSION;
    s[k++] = type;
    s[k++] = seq;
    s[k++] = len;
    memcpy(&s[k], p, len);
    k += len;
    uint16_t crc = proto_crc16(&s[*n + 2], 4u + len);
    s[k++] = (uint8_t)(crc >> 8);
    s[k++] = (uint8_t)crc;
    *n = k;
}

static void test_unknown_type_and_bad_payload(void)
{
    uint8_t s[128];
    size_t n = 0;
    const uint8_t junk[6] = {PROTO_SYNC0, PROTO_SYNC1, 1, PROTO_T_STOP, 9, 0}; /* inside! */
    /* unknown TYPE: refused at its header (issue 24), the hunt goes on inside it and
     * refuses the false header there too (VERSION 1) */
    put_raw_frame(s, &n, 0x7E, 1, junk, sizeof junk);
    uint8_t imu[PROTO_LEN_IMU_DATA] = {0};
    imu[12] = 0x40;                                    /* padding bit 102 set */
    put_raw_frame(s, &n, PROTO_T_IMU_DATA, 2, imu, sizeof imu);
    const uint8_t bad_magic[2] = {'A', 'X'};
    put_raw_frame(s, &n, PROTO_T_ARM, 3, bad_magic, 2);
    uint8_t ucs[PROTO_LEN_UC_STATUS] = {0};
    ucs[0] = 5;                                        /* state out of range */
    put_raw_frame(s, &n, PROTO_T_UC_STATUS, 4, ucs, sizeof ucs);
    n += frame(&s[n], PROTO_T_DISARM, 5);
    proto_decoder_t d;
    proto_decoder_init(&d);
    sink_t sink = {.n = 0};
    proto_decoder_feed(&d, s, n, sink_cb, &sink);
    CHECK_EQ(d.c.unknown_type, 1);
    CHECK_EQ(d.c.bad_payload, 3);
    CHECK_EQ(sink.n, 1);
    CHECK_EQ(sink.msgs[0].type, PROTO_T_DISARM);
    CHECK_EQ(d.c.ok, 1);
    CHECK_EQ(d.c.version_mismatch, 1);
    CHECK_EQ(d.c.resyncs, 2);
}

/* A junk header (unknown TYPE, LEN 32) and the STOP right behind it, nothing after: the
 * STOP is decoded in the same feed (it used to wait for LEN + 8 bytes; issue 24). */
static void test_stop_behind_a_junk_header(void)
{
    uint8_t s[64];
    size_t n = 0;
    const uint8_t hdr[6] = {PROTO_SYNC0, PROTO_SYNC1, PROTO_VERSION, 0x7F, 11, 32};
    memcpy(s, hdr, sizeof hdr);
    n += sizeof hdr;
    n += frame(&s[n], PROTO_T_STOP, 12);
    proto_decoder_t d;
    proto_decoder_init(&d);
    sink_t sink = {.n = 0};
    proto_decoder_feed(&d, s, n, sink_cb, &sink);
    CHECK_EQ(sink.n, 1);
    CHECK_EQ(sink.msgs[0].type, PROTO_T_STOP);
    CHECK_EQ(d.c.unknown_type, 1);
    CHECK_EQ(d.c.resyncs, 1);
}

static void test_sequence_lost_wrap_duplicates(void)
{
    const uint8_t seqs[] = {250, 251, 251, 254, 1, 1, 1, 2};
    uint8_t s[256];
    size_t n = 0;
    for (unsigned i = 0; i < sizeof seqs; ++i) {
        n += frame(&s[n], PROTO_T_TILT_CMD, seqs[i]);
    }
    proto_decoder_t d;
    proto_decoder_init(&d);
    sink_t sink = {.n = 0};
    proto_decoder_feed(&d, s, n, sink_cb, &sink);
    CHECK_EQ(d.c.duplicates, 3);
    /* 251 -> 254: 2 lost; 254 -> 1 wraps: 255, 0 lost */
    CHECK_EQ(d.c.lost, 4);
    CHECK_EQ(d.c.ok, 5);
    CHECK_EQ(sink.n, 5);
}

static void test_truncated_frame_then_good(void)
{
    /* A frame cut off mid-payload by a new frame: the cut one fails its CRC later. */
    uint8_t s[128];
    size_t n = 0;
    uint8_t tmp[PROTO_MAX_FRAME];
    size_t nt = frame(tmp, PROTO_T_IMU_DATA, 1);
    memcpy(s, tmp, 10);
    n = 10;
    n += frame(&s[n], PROTO_T_STOP, 2);
    n += frame(&s[n], PROTO_T_STOP, 3);
    n += frame(&s[n], PROTO_T_STOP, 4);
    (void)nt;
    proto_decoder_t d;
    proto_decoder_init(&d);
    sink_t sink = {.n = 0};
    proto_decoder_feed(&d, s, n, sink_cb, &sink);
    CHECK_EQ(d.c.crc_errors, 1);
    CHECK_EQ(sink.n, 3); /* 10 + 3*8 = 34 >= 21: the IMU_DATA candidate is judged at byte 21 */
    CHECK_EQ(sink.msgs[0].seq, 2);
}

/* DISARM and STOP are never duplicates (rule 4): a host restarted at SEQ 0 opens with
 * one of them, so its first frame is not dropped even if the board's last SEQ was 0. */
static void test_stop_and_disarm_are_never_duplicates(void)
{
    uint8_t s[128];
    size_t n = 0;
    n += frame(&s[n], PROTO_T_TILT_CMD, 0); /* the old host's last frame */
    n += frame(&s[n], PROTO_T_STOP, 0);     /* the restarted host's first */
    n += frame(&s[n], PROTO_T_DISARM, 0);
    n += frame(&s[n], PROTO_T_ARM, 1);
    n += frame(&s[n], PROTO_T_ARM, 1);      /* a real duplicate: dropped */
    proto_decoder_t d;
    proto_decoder_init(&d);
    sink_t sink = {.n = 0};
    proto_decoder_feed(&d, s, n, sink_cb, &sink);
    CHECK_EQ(sink.n, 4);
    CHECK_EQ(sink.msgs[1].type, PROTO_T_STOP);
    CHECK_EQ(sink.msgs[2].type, PROTO_T_DISARM);
    CHECK_EQ(sink.msgs[3].type, PROTO_T_ARM);
    CHECK_EQ(d.c.duplicates, 1);
    CHECK_EQ(d.c.lost, 0);
}

/* Finds SPIN_CMD codes whose frame at seq ends with `tail` (1 or 2 bytes). */
static size_t spin_frame_ending(uint8_t *out, uint8_t seq, const uint8_t *tail, size_t ntail)
{
    for (uint32_t k = 0; k < (1u << 24); ++k) {
        proto_spin_cmd_t m = {{(uint8_t)k, (uint8_t)(k >> 8), (uint8_t)(k >> 16), 0}};
        size_t n = 0;
        proto_encode_spin_cmd(&m, seq, out, PROTO_MAX_FRAME, &n);
        if (memcmp(&out[n - ntail], tail, ntail) == 0) {
            return n;
        }
    }
    return 0;
}

/* Rule 6: a frame cut short by exactly its last byte, that byte SYNC0 (or by its last
 * two, SYNC0 SYNC1): the next frame's sync completes it and must still start the next
 * frame. Before the fix the STOP behind such a cut was lost. */
static void test_cut_by_its_sync_valued_tail(void)
{
    static const uint8_t tails[2][2] = {{PROTO_SYNC0, 0}, {PROTO_SYNC0, PROTO_SYNC1}};
    for (unsigned t = 0; t < 2; ++t) {
        size_t ntail = t + 1u;
        uint8_t cut[PROTO_MAX_FRAME];
        size_t ncut = spin_frame_ending(cut, 20, tails[t], ntail);
        CHECK(ncut == 12);
        for (unsigned whole = 0; whole < 2; ++whole) {
            uint8_t s[128];
            size_t n = whole ? ncut : ncut - ntail; /* whole: the tail bytes are just data */
            memcpy(s, cut, n);
            n += frame(&s[n], PROTO_T_STOP, 21);
            n += frame(&s[n], PROTO_T_DISARM, 22);
            for (size_t chunk = 1; chunk <= n; chunk += n - 1u) { /* byte by byte, whole */
                proto_decoder_t d;
                proto_decoder_init(&d);
                sink_t sink = {.n = 0};
                for (size_t k = 0; k < n; k += chunk) {
                    proto_decoder_feed(&d, &s[k], n - k < chunk ? n - k : chunk, sink_cb, &sink);
                }
                CHECK_EQ(sink.n, 3);
                CHECK_EQ(sink.msgs[0].type, PROTO_T_SPIN_CMD);
                CHECK_EQ(sink.msgs[1].type, PROTO_T_STOP);
                CHECK_EQ(sink.msgs[2].type, PROTO_T_DISARM);
                /* the shared bytes are counted once, nothing as an error */
                CHECK_EQ(d.c.garbage_bytes + d.c.resyncs + d.c.crc_errors + d.c.lost +
                             d.c.version_mismatch, 0);
                CHECK_EQ(d.len, 0);
            }
        }
    }
}

int main(void)
{
    RUN(test_crc);
    RUN(test_bits);
    RUN(test_encode_known_frames);
    RUN(test_encode_refuses);
    RUN(test_roundtrip_all_types);
    RUN(test_garbage_and_resync);
    RUN(test_bad_crc_drops_only_sync0);
    RUN(test_bad_headers_do_not_swallow);
    RUN(test_unknown_type_and_bad_payload);
    RUN(test_stop_behind_a_junk_header);
    RUN(test_sequence_lost_wrap_duplicates);
    RUN(test_truncated_frame_then_good);
    RUN(test_stop_and_disarm_are_never_duplicates);
    RUN(test_cut_by_its_sync_valued_tail);
    return check_summary("test_protocol");
}
