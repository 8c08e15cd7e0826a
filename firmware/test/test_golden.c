/*
 * C codec against tests/golden/protocol_vectors.json, the vectors the Python
 * codec is pinned by (converted to golden_vectors.h by tools/golden2c.py):
 * identical CRCs, identical encoded bytes, identical decoded frames and
 * decoder counters, whatever the chunking of the stream.
 */
#include <string.h>

#include "../common/protocol.h"
#include "check.h"
#include "golden_vectors.h"

#if GOLDEN_AVAILABLE

enum { F_ALPHA, F_SPIN, F_GYRO, F_MAGIC, F_STATE, F_RESET, F_FW, F_LASTSEQ, F_RXOK, F_RXCRC,
       F_TIMEOUTS, F_UPTIME, F_I2C, F_ADC, F_SENT, F_VBAT, F_RCKILL, F_KILLS, F_COUNT };

/* golden fields -> message; false if the type is not one we know. */
static bool msg_from_fields(const golden_frame_t *g, proto_msg_t *m)
{
    const golden_fields_t *f = &g->fields;
    memset(m, 0, sizeof *m);
    m->type = (uint8_t)g->type;
    m->seq = (uint8_t)g->seq;
    switch (g->type) {
    case PROTO_T_IMU_DATA:
        for (int i = 0; i < 4; ++i) {
            m->u.imu_data.alpha_code[i] = (uint16_t)f->alpha_code[i];
            m->u.imu_data.spin_code[i] = (uint8_t)f->spin_code[i];
        }
        for (int i = 0; i < 3; ++i) {
            m->u.imu_data.gyro_code[i] = (uint16_t)f->gyro_code[i];
        }
        return true;
    case PROTO_T_IMU_STATUS:
        m->u.imu_status.reset_cause = (uint8_t)f->reset_cause;
        m->u.imu_status.fw_version = (uint8_t)f->fw_version;
        m->u.imu_status.uptime_ms = (uint32_t)f->uptime_ms;
        m->u.imu_status.i2c_errors = (uint16_t)f->i2c_errors;
        m->u.imu_status.adc_overruns = (uint16_t)f->adc_overruns;
        m->u.imu_status.frames_sent = (uint16_t)f->frames_sent;
        return true;
    case PROTO_T_SPIN_CMD:
        for (int i = 0; i < 4; ++i) {
            m->u.spin_cmd.spin_code[i] = (uint8_t)f->spin_code[i];
        }
        return true;
    case PROTO_T_TILT_CMD:
        for (int i = 0; i < 4; ++i) {
            m->u.tilt_cmd.alpha_code[i] = (uint16_t)f->alpha_code[i];
        }
        return true;
    case PROTO_T_ARM:
        m->u.arm.magic[0] = (uint8_t)f->magic[0];
        m->u.arm.magic[1] = (uint8_t)f->magic[1];
        return true;
    case PROTO_T_DISARM:
    case PROTO_T_STOP:
        return true;
    case PROTO_T_UC_STATUS:
        m->u.uc_status.state = (uint8_t)f->state;
        m->u.uc_status.reset_cause = (uint8_t)f->reset_cause;
        m->u.uc_status.fw_version = (uint8_t)f->fw_version;
        m->u.uc_status.last_rx_seq = (uint8_t)f->last_rx_seq;
        m->u.uc_status.rx_ok = (uint16_t)f->rx_ok;
        m->u.uc_status.rx_crc_errors = (uint16_t)f->rx_crc_errors;
        m->u.uc_status.timeouts = (uint16_t)f->timeouts;
        m->u.uc_status.i2c_errors = (uint16_t)f->i2c_errors;
        m->u.uc_status.vbat_mv = (uint16_t)f->vbat_mv;
        m->u.uc_status.rc_kill = (uint8_t)f->rc_kill;
        m->u.uc_status.kills = (uint8_t)f->kills;
        return true;
    default:
        return false;
    }
}

/* A decoded message equals golden frame g: same TYPE, SEQ and every field. */
static bool msg_matches(const proto_msg_t *m, const golden_frame_t *g)
{
    proto_msg_t want;
    if (!msg_from_fields(g, &want)) {
        return false;
    }
    return m->type == want.type && m->seq == want.seq &&
           memcmp(&m->u, &want.u, sizeof m->u) == 0;
}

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

static void test_names_agree(void)
{
    CHECK_EQ(GOLDEN_COUNTERS, PROTO_COUNTER_COUNT);
    for (unsigned i = 0; i < PROTO_COUNTER_COUNT; ++i) {
        CHECK(strcmp(golden_counter_names[i], proto_counter_names[i]) == 0);
    }
    CHECK_EQ(sizeof golden_field_names / sizeof golden_field_names[0], F_COUNT);
}

static void test_crc(void)
{
    CHECK(GOLDEN_NCRC > 0);
    for (unsigned i = 0; i < GOLDEN_NCRC; ++i) {
        CHECK_EQ(proto_crc16(golden_crc[i].data, golden_crc[i].len), golden_crc[i].crc);
    }
}

static void test_frames(void)
{
    CHECK(GOLDEN_NFRAMES > 0);
    for (unsigned i = 0; i < GOLDEN_NFRAMES; ++i) {
        const golden_frame_t *g = &golden_frames[i];
        proto_msg_t m;
        if (!msg_from_fields(g, &m)) {
            fprintf(stderr, "frame %s: TYPE 0x%02x unknown to C\n", g->name, (unsigned)g->type);
            CHECK(false);
            continue;
        }
        uint8_t payload[PROTO_MAX_PAYLOAD];
        uint8_t plen = 0;
        CHECK_EQ(proto_encode_payload(&m, payload, &plen), PROTO_OK);
        CHECK_EQ(plen, g->payload_len);
        CHECK(memcmp(payload, g->payload, g->payload_len) == 0);

        uint8_t f[PROTO_MAX_FRAME];
        size_t flen = 0;
        CHECK_EQ(proto_encode_frame(&m, f, sizeof f, &flen), PROTO_OK);
        CHECK_EQ(flen, g->frame_len);
        bool same = flen == g->frame_len && memcmp(f, g->frame, flen) == 0;
        if (!same) {
            fprintf(stderr, "frame %s: C encodes different bytes\n", g->name);
        }
        CHECK(same);

        proto_decoder_t d;
        proto_decoder_init(&d);
        sink_t sink = {.n = 0};
        proto_decoder_feed(&d, g->frame, g->frame_len, sink_cb, &sink);
        CHECK_EQ(sink.n, 1);
        CHECK(sink.n == 1 && msg_matches(&sink.msgs[0], g));
    }
}

/* Feeds a stream in chunks of `chunk` bytes (0: all at once); checks frames and counters. */
static void check_stream(const golden_stream_t *s, size_t chunk)
{
    proto_decoder_t d;
    proto_decoder_init(&d);
    sink_t sink = {.n = 0};
    if (chunk == 0) {
        proto_decoder_feed(&d, s->bytes, s->len, sink_cb, &sink);
    } else {
        for (size_t off = 0; off < s->len; off += chunk) {
            size_t n = s->len - off < chunk ? s->len - off : chunk;
            proto_decoder_feed(&d, s->bytes + off, n, sink_cb, &sink);
        }
    }
    int before = check_failures;
    CHECK_EQ(sink.n, s->nframes);
    for (size_t k = 0; k < s->nframes && k < sink.n; ++k) {
        CHECK(msg_matches(&sink.msgs[k], &golden_frames[s->frames[k]]));
    }
    for (unsigned c = 0; c < GOLDEN_COUNTERS; ++c) {
        if (s->expect[c] >= 0) {
            long long got = (long long)proto_counter_get(&d.c, c);
            if (got != s->expect[c]) {
                fprintf(stderr, "stream %s (chunk %zu): %s = %lld, golden %lld\n", s->name, chunk,
                        golden_counter_names[c], got, s->expect[c]);
            }
            CHECK_EQ(got, s->expect[c]);
        }
    }
    if (check_failures != before) {
        fprintf(stderr, "  in stream %s, chunk %zu\n", s->name, chunk);
    }
}

static void test_streams(void)
{
    CHECK(GOLDEN_NSTREAMS > 0);
    static const size_t chunks[] = {0, 1, 2, 3, 7, 13};
    for (unsigned i = 0; i < GOLDEN_NSTREAMS; ++i) {
        for (unsigned c = 0; c < sizeof chunks / sizeof chunks[0]; ++c) {
            check_stream(&golden_streams[i], chunks[c]);
        }
    }
}

int main(void)
{
    RUN(test_names_agree);
    RUN(test_crc);
    RUN(test_frames);
    RUN(test_streams);
    printf("golden vectors: %d crc, %d frames, %d streams\n", GOLDEN_NCRC, GOLDEN_NFRAMES,
           GOLDEN_NSTREAMS);
    return check_summary("test_golden");
}

#else

int main(void)
{
    printf("test_golden: SKIP (tests/golden/protocol_vectors.json not found)\n");
    return 0;
}

#endif
