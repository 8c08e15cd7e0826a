/*
 * holofc serial protocol, version 3: the one C implementation shared by the
 * IMU board, the uC board and the host tests. Byte layouts: docs/protocol.md
 * (pinned by tests/golden/protocol_vectors.json, the same vectors the Python
 * codec passes).
 *
 * No malloc, no I/O, fixed buffers: the decoder is a plain struct fed bytes,
 * frames come out through a callback (paper Sect. IV-B: two 8N1 serial links).
 */
#ifndef HOLOFC_PROTOCOL_H
#define HOLOFC_PROTOCOL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

/* C99 has no _Static_assert; a negative array size stops the build instead. */
#define PROTO_CAT_(a, b) a##b
#define PROTO_CAT(a, b) PROTO_CAT_(a, b)
#define PROTO_STATIC_ASSERT(cond, tag) \
    typedef char PROTO_CAT(static_assert_##tag##_, __LINE__)[(cond) ? 1 : -1]

#define PROTO_SYNC0 0xA5u
#define PROTO_SYNC1 0x5Au
#define PROTO_VERSION 0x03u       /* 3: UC_STATUS vbat_mv, rc_kill, kills, STOPPED_KILL
                                  * (2: i2c_errors; v1: reserved = 0) */
#define PROTO_HEADER_LEN 6u      /* SYNC0 SYNC1 VERSION TYPE SEQ LEN */
#define PROTO_CRC_LEN 2u
#define PROTO_OVERHEAD (PROTO_HEADER_LEN + PROTO_CRC_LEN)
#define PROTO_MAX_PAYLOAD 32u
#define PROTO_MAX_FRAME (PROTO_OVERHEAD + PROTO_MAX_PAYLOAD)
#define PROTO_MIN_FRAME PROTO_OVERHEAD  /* DISARM, STOP */
/* Bytes an accepted frame may share with the next one (decoder rule 6: its last
 * byte(s) read SYNC0 [SYNC1] and start the next frame too). */
#define PROTO_MAX_SHARED 2u

#define PROTO_ARM_MAGIC0 0x41u   /* 'A' */
#define PROTO_ARM_MAGIC1 0x52u   /* 'R' */

/* TYPE byte values (docs/protocol.md, "Messages"). */
typedef enum {
    PROTO_T_IMU_DATA = 0x01,
    PROTO_T_IMU_STATUS = 0x02,
    PROTO_T_SPIN_CMD = 0x10,
    PROTO_T_TILT_CMD = 0x11,
    PROTO_T_ARM = 0x20,
    PROTO_T_DISARM = 0x21,
    PROTO_T_STOP = 0x22,
    PROTO_T_UC_STATUS = 0x30
} proto_type_t;

/* Dense index of the known types, for the length/name table. */
typedef enum {
    PROTO_IX_IMU_DATA,
    PROTO_IX_IMU_STATUS,
    PROTO_IX_SPIN_CMD,
    PROTO_IX_TILT_CMD,
    PROTO_IX_ARM,
    PROTO_IX_DISARM,
    PROTO_IX_STOP,
    PROTO_IX_UC_STATUS,
    PROTO_IX_COUNT
} proto_index_t;

/* Payload lengths (LEN). */
#define PROTO_LEN_IMU_DATA 13u
#define PROTO_LEN_IMU_STATUS 12u
#define PROTO_LEN_SPIN_CMD 4u
#define PROTO_LEN_TILT_CMD 5u
#define PROTO_LEN_ARM 2u
#define PROTO_LEN_DISARM 0u
#define PROTO_LEN_STOP 0u
#define PROTO_LEN_UC_STATUS 16u

#define PROTO_ALPHA_BITS 10u
#define PROTO_SPIN_BITS 8u
#define PROTO_GYRO_BITS 10u
#define PROTO_CODE10_MAX 1023u

/* UC_STATUS.state codes. */
typedef enum {
    PROTO_UC_DISARMED = 0,
    PROTO_UC_ARMED = 1,
    PROTO_UC_STOPPED_TIMEOUT = 2,
    PROTO_UC_STOPPED_CMD = 3,
    PROTO_UC_STOPPED_KILL = 4, /* the RC kill input: latched until released and ARM */
    PROTO_UC_STATE_COUNT
} proto_uc_state_t;

/* reset_cause bits = AVR MCUSR bits 0..3. */
#define PROTO_RESET_PORF (1u << 0)
#define PROTO_RESET_EXTRF (1u << 1)
#define PROTO_RESET_BORF (1u << 2)
#define PROTO_RESET_WDRF (1u << 3)
#define PROTO_RESET_MASK 0x0Fu

typedef struct {
    uint16_t alpha_code[4]; /* 10 bit: tilt angle of propeller group i */
    uint8_t spin_code[4];   /* 8 bit: |wbar_i| / 4 rad/s */
    uint16_t gyro_code[3];  /* 10 bit: omega_B X Y Z, zero at 512 */
} proto_imu_data_t;

typedef struct {
    uint8_t reset_cause;
    uint8_t fw_version;
    uint32_t uptime_ms;
    uint16_t i2c_errors;
    uint16_t adc_overruns;
    uint16_t frames_sent;
} proto_imu_status_t;

typedef struct {
    uint8_t spin_code[4];
} proto_spin_cmd_t;

typedef struct {
    uint16_t alpha_code[4];
} proto_tilt_cmd_t;

typedef struct {
    uint8_t magic[2];
} proto_arm_t;

typedef struct {
    uint8_t state;
    uint8_t reset_cause;
    uint8_t fw_version;
    uint8_t last_rx_seq;
    uint16_t rx_ok;
    uint16_t rx_crc_errors;
    uint16_t timeouts;
    uint16_t i2c_errors; /* BL-Ctrl transfers that failed (wraps) */
    uint16_t vbat_mv;    /* pack voltage, mean over the status period; 0 = not measured */
    uint8_t rc_kill;     /* 1: the RC kill input is asserted now (debounced), else 0 */
    uint8_t kills;       /* RC kill events since reset (wraps) */
} proto_uc_status_t;

/* One decoded message; DISARM and STOP carry no payload. */
typedef struct {
    uint8_t type; /* proto_type_t */
    uint8_t seq;
    union {
        proto_imu_data_t imu_data;
        proto_imu_status_t imu_status;
        proto_spin_cmd_t spin_cmd;
        proto_tilt_cmd_t tilt_cmd;
        proto_arm_t arm;
        proto_uc_status_t uc_status;
    } u;
} proto_msg_t;

/* ---- CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no xorout ---- */
#define PROTO_CRC_INIT 0xFFFFu
#define PROTO_CRC_POLY 0x1021u
/* Table-driven, one lookup per byte (the table is in flash on the AVR). */
uint16_t proto_crc16_update(uint16_t crc, uint8_t byte);
uint16_t proto_crc16(const uint8_t *data, size_t len);
/* Entry i of the table, for the tests (checked against the bitwise definition). */
uint16_t proto_crc16_table_entry(uint8_t i);

/* ---- LSB-first bit packing: bit j of the payload is bit (j % 8) of byte (j / 8) ---- */
/* Writes the low nbits (1..16) of value at *bitpos and advances it; buf must be zeroed. */
void proto_bits_put(uint8_t *buf, uint16_t *bitpos, uint16_t value, uint8_t nbits);
uint16_t proto_bits_get(const uint8_t *buf, uint16_t *bitpos, uint8_t nbits);

/* ---- message table ---- */
/* LEN of a known TYPE, or -1. */
int proto_payload_len(uint8_t type);
/* Name ("IMU_DATA") of a known TYPE, or NULL. */
const char *proto_type_name(uint8_t type);

/* ---- encoders ---- */
typedef enum {
    PROTO_OK = 0,
    PROTO_ERR_UNKNOWN_TYPE,
    PROTO_ERR_RANGE,     /* a code above its bit width, a bad magic or state */
    PROTO_ERR_LENGTH,    /* payload length differs from the table */
    PROTO_ERR_PADDING,   /* non-zero padding bits */
    PROTO_ERR_CAPACITY   /* output buffer too small */
} proto_result_t;

/* Payload of msg into payload[PROTO_MAX_PAYLOAD]; *len receives LEN. */
proto_result_t proto_encode_payload(const proto_msg_t *msg, uint8_t *payload, uint8_t *len);
/* Whole frame (sync, header, payload, CRC) into out[cap]; *frame_len receives its size. */
proto_result_t proto_encode_frame(const proto_msg_t *msg, uint8_t *out, size_t cap,
                                  size_t *frame_len);
/* Payload of a known TYPE into msg->u (msg->type is set, msg->seq is not touched). */
proto_result_t proto_decode_payload(uint8_t type, const uint8_t *payload, uint8_t len,
                                    proto_msg_t *msg);

/* Convenience encoders for the boards: one per message. */
proto_result_t proto_encode_imu_data(const proto_imu_data_t *m, uint8_t seq, uint8_t *out,
                                     size_t cap, size_t *frame_len);
proto_result_t proto_encode_imu_status(const proto_imu_status_t *m, uint8_t seq, uint8_t *out,
                                       size_t cap, size_t *frame_len);
proto_result_t proto_encode_spin_cmd(const proto_spin_cmd_t *m, uint8_t seq, uint8_t *out,
                                     size_t cap, size_t *frame_len);
proto_result_t proto_encode_tilt_cmd(const proto_tilt_cmd_t *m, uint8_t seq, uint8_t *out,
                                     size_t cap, size_t *frame_len);
proto_result_t proto_encode_arm(uint8_t seq, uint8_t *out, size_t cap, size_t *frame_len);
proto_result_t proto_encode_disarm(uint8_t seq, uint8_t *out, size_t cap, size_t *frame_len);
proto_result_t proto_encode_stop(uint8_t seq, uint8_t *out, size_t cap, size_t *frame_len);
proto_result_t proto_encode_uc_status(const proto_uc_status_t *m, uint8_t seq, uint8_t *out,
                                      size_t cap, size_t *frame_len);

/* ---- streaming decoder (rules: docs/protocol.md, "Decoder rules") ---- */
typedef struct {
    uint32_t ok;
    uint32_t crc_errors;
    uint32_t resyncs;
    uint32_t garbage_bytes;
    uint32_t lost;
    uint32_t duplicates;
    uint32_t oversize;
    uint32_t bad_length;
    uint32_t version_mismatch;
    uint32_t unknown_type;
    uint32_t bad_payload;
} proto_counters_t;

#define PROTO_COUNTER_COUNT 11u
PROTO_STATIC_ASSERT(sizeof(proto_counters_t) == PROTO_COUNTER_COUNT * sizeof(uint32_t),
                    counters_are_plain_u32);
/* Names in field order, e.g. for tests and debug dumps. */
extern const char *const proto_counter_names[PROTO_COUNTER_COUNT];
uint32_t proto_counter_get(const proto_counters_t *c, unsigned index);

typedef void (*proto_frame_cb)(void *ctx, const proto_msg_t *msg);

/* Twice a frame: bytes dropped from the front cost nothing until the end is reached,
 * then one move (hostile bytes used to cost a move of the candidate per byte). */
#define PROTO_DEC_BUF (2u * PROTO_MAX_FRAME)

typedef struct {
    uint8_t buf[PROTO_DEC_BUF];   /* the candidate is buf[start .. start + len) */
    uint8_t start;
    uint8_t len;
    uint8_t need;                 /* bytes the candidate needs before it is parsed again */
    uint8_t shared;               /* leading bytes that also ended the last good frame */
    bool hunting;                 /* inside a hunt that has skipped a byte */
    bool have_last_seq;
    uint8_t last_seq;
    proto_counters_t c;
} proto_decoder_t;

void proto_decoder_init(proto_decoder_t *d);
/* Feeds n bytes; every accepted frame is passed to cb (in stream order; NULL: count only). */
void proto_decoder_feed(proto_decoder_t *d, const uint8_t *data, size_t n, proto_frame_cb cb,
                        void *ctx);

#endif /* HOLOFC_PROTOCOL_H */
