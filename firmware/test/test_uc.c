/*
 * uC board: state machine (uc_logic) with explicit time, then the app wired
 * to the fake HAL (uc_app + hal_host).
 */
#include <string.h>

#include "../common/blctrl.h"
#include "../hal/host/hal_host.h"
#include "../uc_board/uc_app.h"
#include "../uc_board/uc_logic.h"
#include "check.h"

/* ------------------------------------------------------------ helpers -- */

static uint8_t host_seq; /* the onboard computer's SEQ counter */

static size_t enc_spin(uint8_t *f, uint8_t a, uint8_t b, uint8_t c, uint8_t d)
{
    proto_spin_cmd_t m = {{a, b, c, d}};
    size_t n = 0;
    proto_encode_spin_cmd(&m, host_seq++, f, PROTO_MAX_FRAME, &n);
    return n;
}

static size_t enc_tilt(uint8_t *f, uint16_t a, uint16_t b, uint16_t c, uint16_t d)
{
    proto_tilt_cmd_t m = {{a, b, c, d}};
    size_t n = 0;
    proto_encode_tilt_cmd(&m, host_seq++, f, PROTO_MAX_FRAME, &n);
    return n;
}

static size_t enc_arm(uint8_t *f)
{
    size_t n = 0;
    proto_encode_arm(host_seq++, f, PROTO_MAX_FRAME, &n);
    return n;
}

static size_t enc_disarm(uint8_t *f)
{
    size_t n = 0;
    proto_encode_disarm(host_seq++, f, PROTO_MAX_FRAME, &n);
    return n;
}

static size_t enc_stop(uint8_t *f)
{
    size_t n = 0;
    proto_encode_stop(host_seq++, f, PROTO_MAX_FRAME, &n);
    return n;
}

/* What the board did over one or more uc_step calls. */
typedef struct {
    bool wrote_motors;
    uint8_t motor[UC_MOTORS];
    bool servo_changed;
    uint16_t servo[UC_MOTORS];
    proto_uc_status_t status[32];
    size_t nstatus;
    proto_decoder_t dec; /* the onboard computer's decoder of UC_STATUS */
} seen_t;

static void status_cb(void *ctx, const proto_msg_t *m)
{
    seen_t *s = (seen_t *)ctx;
    if (m->type == PROTO_T_UC_STATUS && s->nstatus < 32) {
        s->status[s->nstatus] = m->u.uc_status;
    }
    s->nstatus++;
}

static void seen_init(seen_t *s)
{
    memset(s, 0, sizeof *s);
    proto_decoder_init(&s->dec);
}

/* Steps the board at now_ms with rx (all of it), collecting outputs into seen. */
static void step(uc_state_t *st, uint32_t now_ms, const uint8_t *rx, size_t n, seen_t *seen)
{
    size_t off = 0;
    do {
        uc_out_t out;
        off += uc_step(st, now_ms, rx + off, n - off, &out);
        seen->wrote_motors |= out.write_motors;
        memcpy(seen->motor, out.motor_code, sizeof seen->motor);
        seen->servo_changed |= out.servo_changed;
        memcpy(seen->servo, out.servo_tenth_us, sizeof seen->servo);
        proto_decoder_feed(&seen->dec, out.tx, out.tx_len, status_cb, seen);
    } while (off < n);
}

static bool motors_are(const seen_t *s, uint8_t a, uint8_t b, uint8_t c, uint8_t d)
{
    return s->motor[0] == a && s->motor[1] == b && s->motor[2] == c && s->motor[3] == d;
}

static uint8_t last_state(const seen_t *s)
{
    return s->nstatus ? s->status[(s->nstatus - 1) % 32].state : 0xFF;
}

/* A board armed at t = 0 (reset cause 0), its outputs collected in seen. */
static void start_armed(uc_state_t *st, seen_t *seen)
{
    uint8_t f[PROTO_MAX_FRAME];
    seen_init(seen);
    uc_init(st, 0, 0);
    size_t n = enc_arm(f);
    step(st, 0, f, n, seen);
}

/* -------------------------------------------------------------- logic -- */

static void test_reset_keeps_motors_stopped_until_arm(void)
{
    uc_state_t st;
    seen_t seen;
    uint8_t f[PROTO_MAX_FRAME];
    seen_init(&seen);
    uc_init(&st, PROTO_RESET_WDRF | 0x10 /* JTRF: masked */, 0);
    step(&st, 0, NULL, 0, &seen);
    CHECK_EQ(seen.nstatus, 1); /* status at boot */
    CHECK_EQ(seen.status[0].state, PROTO_UC_DISARMED);
    CHECK_EQ(seen.status[0].reset_cause, PROTO_RESET_WDRF);
    CHECK_EQ(seen.status[0].fw_version, UC_FW_VERSION);
    CHECK(seen.wrote_motors); /* zeros go out at once */
    CHECK(motors_are(&seen, 0, 0, 0, 0));
    /* SPIN_CMD without ARM: nothing moves, for a long time */
    for (uint32_t t = 1; t < 1000; t += 4) {
        size_t n = enc_spin(f, 100, 100, 100, 100);
        step(&st, t, f, n, &seen);
        CHECK(motors_are(&seen, 0, 0, 0, 0));
    }
    CHECK_EQ(st.state, PROTO_UC_DISARMED);
    step(&st, 1000, NULL, 0, &seen); /* the periodic status of t = 1000 */
    /* ARM: armed, motors at 0 until the first SPIN_CMD after it */
    size_t before = seen.nstatus;
    size_t n = enc_arm(f);
    step(&st, 1001, f, n, &seen); /* off the 10 Hz grid */
    CHECK_EQ(st.state, PROTO_UC_ARMED);
    CHECK_EQ(seen.nstatus, before + 1); /* a state change sends UC_STATUS at once */
    CHECK_EQ(last_state(&seen), PROTO_UC_ARMED);
    CHECK(motors_are(&seen, 0, 0, 0, 0));
    n = enc_spin(f, 10, 20, 30, 40);
    step(&st, 1002, f, n, &seen);
    CHECK(motors_are(&seen, 10, 20, 30, 40));
}

static void test_timeout_100ms_without_commands(void)
{
    uc_state_t st;
    seen_t seen;
    uint8_t f[PROTO_MAX_FRAME];
    seen_init(&seen);
    uc_init(&st, PROTO_RESET_PORF, 0);
    size_t n = enc_arm(f);
    step(&st, 5, f, n, &seen);
    n = enc_spin(f, 50, 60, 70, 80);
    step(&st, 10, f, n, &seen); /* last accepted SPIN_CMD at t = 10 */
    for (uint32_t t = 11; t < 110; ++t) {
        step(&st, t, NULL, 0, &seen);
        CHECK(motors_are(&seen, 50, 60, 70, 80));
    }
    CHECK_EQ(st.state, PROTO_UC_ARMED);
    seen.wrote_motors = false;
    size_t before = seen.nstatus;
    step(&st, 110, NULL, 0, &seen); /* 100 ms after the last SPIN_CMD */
    CHECK_EQ(st.state, PROTO_UC_STOPPED_TIMEOUT);
    CHECK(seen.wrote_motors); /* zeros written immediately, not at the next tick */
    CHECK(motors_are(&seen, 0, 0, 0, 0));
    CHECK_EQ(seen.nstatus, before + 1);
    CHECK_EQ(last_state(&seen), PROTO_UC_STOPPED_TIMEOUT);
    CHECK_EQ(seen.status[(seen.nstatus - 1) % 32].timeouts, 1);
    /* SPIN_CMD after the timeout does not restart the motors: ARM must */
    n = enc_spin(f, 50, 60, 70, 80);
    step(&st, 120, f, n, &seen);
    CHECK_EQ(st.state, PROTO_UC_STOPPED_TIMEOUT);
    CHECK(motors_are(&seen, 0, 0, 0, 0));
    n = enc_arm(f);
    step(&st, 130, f, n, &seen);
    CHECK_EQ(st.state, PROTO_UC_ARMED);
    CHECK(motors_are(&seen, 0, 0, 0, 0));
}

static void test_timeout_after_arm_alone(void)
{
    uc_state_t st;
    seen_t seen;
    uint8_t f[PROTO_MAX_FRAME];
    seen_init(&seen);
    uc_init(&st, 0, 1000);
    size_t n = enc_arm(f);
    step(&st, 1000, f, n, &seen);
    step(&st, 1099, NULL, 0, &seen);
    CHECK_EQ(st.state, PROTO_UC_ARMED);
    step(&st, 1100, NULL, 0, &seen);
    CHECK_EQ(st.state, PROTO_UC_STOPPED_TIMEOUT);
}

static void test_only_corrupted_frames_stop_the_motors(void)
{
    uc_state_t st;
    seen_t seen;
    uint8_t f[PROTO_MAX_FRAME];
    start_armed(&st, &seen);
    size_t n = enc_spin(f, 90, 90, 90, 90);
    step(&st, 2, f, n, &seen); /* last good SPIN_CMD at t = 2 */
    uint8_t dup_seq = (uint8_t)(host_seq - 1u);
    /* Then, every 4 ms, a stream of bad frames of every kind. */
    for (uint32_t t = 6; t < 102; t += 4) {
        n = enc_spin(f, 200, 200, 200, 200);
        f[n - 1] ^= 0x01; /* CRC */
        step(&st, t, f, n, &seen);
        n = enc_spin(f, 200, 200, 200, 200);
        f[6] ^= 0x80; /* payload bit: CRC fails */
        step(&st, t, f, n, &seen);
        n = enc_spin(f, 200, 200, 200, 200);
        f[2] = 0x01; /* version (the v1 protocol) */
        step(&st, t, f, n, &seen);
        n = enc_spin(f, 200, 200, 200, 200);
        f[5] = 5;    /* bad_length */
        step(&st, t, f, n, &seen);
        /* a duplicate of the last good frame: valid CRC, but not new */
        proto_spin_cmd_t m = {{200, 200, 200, 200}};
        proto_encode_spin_cmd(&m, dup_seq, f, sizeof f, &n);
        step(&st, t, f, n, &seen);
        CHECK_EQ(st.state, PROTO_UC_ARMED);
        CHECK(motors_are(&seen, 90, 90, 90, 90));
    }
    step(&st, 102, NULL, 0, &seen);
    CHECK_EQ(st.state, PROTO_UC_STOPPED_TIMEOUT);
    CHECK(motors_are(&seen, 0, 0, 0, 0));
    CHECK(st.dec.c.crc_errors >= 48);
    CHECK(st.dec.c.duplicates >= 24);
    const proto_uc_status_t *last = &seen.status[(seen.nstatus - 1) % 32];
    CHECK_EQ(last->rx_crc_errors, st.dec.c.crc_errors);
    CHECK_EQ(last->rx_ok, 2);
}

static void test_tilt_alone_does_not_keep_motors_alive(void)
{
    uc_state_t st;
    seen_t seen;
    uint8_t f[PROTO_MAX_FRAME];
    start_armed(&st, &seen);
    size_t n = enc_spin(f, 1, 2, 3, 4);
    step(&st, 1, f, n, &seen);
    for (uint32_t t = 19; t < 101; t += 18) { /* TILT_CMD at 55 Hz, no SPIN_CMD */
        n = enc_tilt(f, 500, 500, 500, 500);
        step(&st, t, f, n, &seen);
    }
    step(&st, 101, NULL, 0, &seen);
    CHECK_EQ(st.state, PROTO_UC_STOPPED_TIMEOUT);
}

static void test_stale_bytes_do_not_excuse_a_stall(void)
{
    uc_state_t st;
    seen_t seen;
    uint8_t f[PROTO_MAX_FRAME];
    start_armed(&st, &seen);
    /* the loop stalls 150 ms; a SPIN_CMD waited in the RX ring meanwhile */
    size_t n = enc_spin(f, 9, 9, 9, 9);
    step(&st, 150, f, n, &seen);
    CHECK_EQ(st.state, PROTO_UC_STOPPED_TIMEOUT);
    CHECK(motors_are(&seen, 0, 0, 0, 0));
}

static void test_stop_latches_until_arm(void)
{
    uc_state_t st;
    seen_t seen;
    uint8_t f[PROTO_MAX_FRAME];
    start_armed(&st, &seen);
    size_t n = enc_spin(f, 100, 100, 100, 100);
    step(&st, 4, f, n, &seen);
    CHECK(motors_are(&seen, 100, 100, 100, 100));
    seen.wrote_motors = false;
    n = enc_stop(f);
    step(&st, 5, f, n, &seen);
    CHECK_EQ(st.state, PROTO_UC_STOPPED_CMD);
    CHECK(seen.wrote_motors);
    CHECK(motors_are(&seen, 0, 0, 0, 0));
    CHECK_EQ(last_state(&seen), PROTO_UC_STOPPED_CMD);
    /* DISARM and SPIN_CMD do not leave the latch */
    n = enc_disarm(f);
    step(&st, 6, f, n, &seen);
    CHECK_EQ(st.state, PROTO_UC_STOPPED_CMD);
    for (uint32_t t = 8; t < 300; t += 4) {
        n = enc_spin(f, 100, 100, 100, 100);
        step(&st, t, f, n, &seen);
        CHECK(motors_are(&seen, 0, 0, 0, 0));
    }
    CHECK_EQ(st.state, PROTO_UC_STOPPED_CMD); /* no timeout out of a latched STOP either */
    n = enc_arm(f);
    step(&st, 300, f, n, &seen);
    CHECK_EQ(st.state, PROTO_UC_ARMED);
    n = enc_spin(f, 7, 7, 7, 7);
    step(&st, 301, f, n, &seen);
    CHECK(motors_are(&seen, 7, 7, 7, 7));
    /* DISARM from ARMED */
    n = enc_disarm(f);
    step(&st, 302, f, n, &seen);
    CHECK_EQ(st.state, PROTO_UC_DISARMED);
    CHECK(motors_are(&seen, 0, 0, 0, 0));
}

static void test_arm_stop_in_one_chunk_reports_both(void)
{
    uc_state_t st;
    seen_t seen;
    uint8_t f[4 * PROTO_MAX_FRAME];
    seen_init(&seen);
    uc_init(&st, 0, 0);
    step(&st, 0, NULL, 0, &seen);
    size_t n = enc_arm(f);
    n += enc_stop(f + n);
    n += enc_arm(f + n);
    n += enc_disarm(f + n);
    size_t before = seen.nstatus;
    step(&st, 1, f, n, &seen);
    CHECK_EQ(seen.nstatus, before + 4);
    CHECK_EQ(seen.status[before].state, PROTO_UC_ARMED);
    CHECK_EQ(seen.status[before + 1].state, PROTO_UC_STOPPED_CMD);
    CHECK_EQ(seen.status[before + 2].state, PROTO_UC_ARMED);
    CHECK_EQ(seen.status[before + 3].state, PROTO_UC_DISARMED);
    CHECK_EQ(seen.dec.c.lost, 0);
    CHECK_EQ(st.tx_dropped, 0);
}

static void test_schedules_250hz_motors_10hz_status(void)
{
    uc_state_t st;
    uc_init(&st, 0, 0);
    unsigned writes = 0, statuses = 0;
    proto_decoder_t dec;
    proto_decoder_init(&dec);
    for (uint32_t t = 0; t < 1000; ++t) {
        uc_out_t out;
        uc_step(&st, t, NULL, 0, &out);
        writes += out.write_motors;
        statuses += (unsigned)(out.tx_len / UC_STATUS_FRAME_LEN);
        proto_decoder_feed(&dec, out.tx, out.tx_len, NULL, NULL);
    }
    CHECK_EQ(writes, 250);
    CHECK_EQ(statuses, 10);
    CHECK_EQ(dec.c.ok, 10); /* NULL callback: counting only */
    CHECK_EQ(dec.c.lost, 0);
}

static void test_servo_pwm_mapping(void)
{
    CHECK_EQ(uc_servo_pulse_tenth_us(0), 10000);    /* 1000.0 us */
    CHECK_EQ(uc_servo_pulse_tenth_us(1023), 20000); /* 2000.0 us */
    CHECK_EQ(uc_servo_pulse_tenth_us(511), 14995);  /* 1499.5 us */
    CHECK_EQ(uc_servo_pulse_tenth_us(512), 15005);  /* 1500.5 us */
    CHECK_EQ(uc_servo_pulse_tenth_us(2000), 20000); /* saturated */
    for (uint16_t c = 1; c <= 1023; ++c) {
        uint16_t a = uc_servo_pulse_tenth_us((uint16_t)(c - 1u));
        uint16_t b = uc_servo_pulse_tenth_us(c);
        /* strictly increasing, also after the AVR's 0.4 us timer quantisation */
        CHECK(b > a);
        CHECK(b / 4u > a / 4u);
        /* linear: within 0.05 us of 1000 + c * 1000 / 1023 us */
        long long exact_x100 = 100000LL + (long long)c * 100000LL / 1023LL; /* 0.01 us */
        long long got_x100 = (long long)b * 10LL;
        CHECK(got_x100 - exact_x100 <= 5 && exact_x100 - got_x100 <= 5);
    }

    uc_state_t st;
    seen_t seen;
    uint8_t f[PROTO_MAX_FRAME];
    seen_init(&seen);
    uc_init(&st, 0, 0);
    step(&st, 0, NULL, 0, &seen);
    CHECK(!seen.servo_changed);
    CHECK_EQ(seen.servo[0], 0); /* no pulse before the first TILT_CMD */
    size_t n = enc_tilt(f, 0, 1023, 511, 512);
    step(&st, 1, f, n, &seen);
    CHECK(seen.servo_changed);
    CHECK_EQ(seen.servo[0], 10000);
    CHECK_EQ(seen.servo[1], 20000);
    CHECK_EQ(seen.servo[2], 14995);
    CHECK_EQ(seen.servo[3], 15005);
}

/* ---------------------------------------------------- app + fake HAL -- */

static void app_run(uint32_t until_ms)
{
    while (fake.now_ms < until_ms) {
        uc_app_poll();
        fake.now_ms++;
    }
}

static void app_push(size_t (*enc)(uint8_t *))
{
    uint8_t f[PROTO_MAX_FRAME];
    size_t n = enc(f);
    CHECK(fake_rx_push(f, n));
}

static size_t enc_spin_42(uint8_t *f)
{
    return enc_spin(f, 42, 43, 44, 45);
}

static void test_app_on_fake_hal(void)
{
    fake_reset(PROTO_RESET_PORF);
    uc_app_init();
    CHECK(fake.inited);
    CHECK(fake.wdt_enabled);
    app_run(100);
    for (uint8_t i = 0; i < BLCTRL_COUNT; ++i) {
        CHECK_EQ(fake.i2c[BLCTRL_ADDR7(i)].writes, 25); /* 250 Hz */
        CHECK_EQ(fake.i2c[BLCTRL_ADDR7(i)].last_written, 0);
    }
    app_push(enc_arm);
    app_push(enc_spin_42);
    app_run(110);
    CHECK_EQ(uc_app_state()->state, PROTO_UC_ARMED);
    CHECK_EQ(fake.i2c[0x29].last_written, 42);
    CHECK_EQ(fake.i2c[0x2C].last_written, 45);
    CHECK(fake.wdt_max_gap_ms <= 1);
    /* one BL-Ctrl stops answering: counted, the others still get setpoints */
    fake.i2c[0x2A].fail = HAL_I2C_NACK;
    app_push(enc_spin_42);
    app_run(130);
    CHECK(uc_app_state()->i2c_errors >= 4);
    CHECK(fake.i2c[0x29].last_write_ms >= 126);
    /* status frames reached the UART with the reset cause */
    uint8_t tx[FAKE_TX_CAP];
    size_t ntx = fake_tx_take(tx, sizeof tx);
    seen_t seen;
    seen_init(&seen);
    proto_decoder_feed(&seen.dec, tx, ntx, status_cb, &seen);
    CHECK(seen.nstatus >= 3);
    CHECK_EQ(seen.status[0].reset_cause, PROTO_RESET_PORF);
    CHECK_EQ(last_state(&seen), PROTO_UC_ARMED);
    /* the failed transfers are in UC_STATUS (the periodic one of t = 100 ms saw none;
     * a state change reports them at once) */
    uint16_t errors_before = uc_app_state()->i2c_errors;
    CHECK(errors_before >= 4);
    app_push(enc_stop);
    app_run(131);
    ntx = fake_tx_take(tx, sizeof tx);
    seen_init(&seen);
    proto_decoder_feed(&seen.dec, tx, ntx, status_cb, &seen);
    CHECK_EQ(last_state(&seen), PROTO_UC_STOPPED_CMD);
    CHECK(seen.status[(seen.nstatus - 1) % 32].i2c_errors >= errors_before);
    app_push(enc_arm);
    app_push(enc_spin_42);
    app_run(132);
    /* no commands: the app stops the motors 100 ms after the last SPIN_CMD */
    app_run(300);
    CHECK_EQ(uc_app_state()->state, PROTO_UC_STOPPED_TIMEOUT);
    CHECK_EQ(fake.i2c[0x29].last_written, 0);
}

static void test_app_after_watchdog_reset(void)
{
    fake_reset(PROTO_RESET_WDRF);
    uc_app_init();
    app_run(2);
    for (uint32_t t = 2; t < 400; t += 4) {
        app_push(enc_spin_42); /* the host keeps streaming as if nothing happened */
        app_run(t + 4);
        for (uint8_t i = 0; i < BLCTRL_COUNT; ++i) {
            CHECK_EQ(fake.i2c[BLCTRL_ADDR7(i)].last_written, 0);
        }
    }
    CHECK_EQ(uc_app_state()->state, PROTO_UC_DISARMED);
    CHECK_EQ(uc_app_state()->reset_cause, PROTO_RESET_WDRF);
    app_push(enc_arm);
    app_push(enc_spin_42);
    app_run(410);
    CHECK_EQ(fake.i2c[0x29].last_written, 42);
}

/* A SPIN_CMD accepted while ARMED is written to the BL-Ctrls in the same step (not at the
 * next 4 ms refresh: that wait added up to 4 ms of spin latency, issue 4); the refresh
 * restarts from it, so a 250 Hz command stream gives 250 writes a second, and with no
 * command the refresh keeps its 4 ms. Before ARM a SPIN_CMD writes nothing. */
static void test_spin_cmd_is_written_when_it_arrives(void)
{
    uc_state_t st;
    uint8_t f[PROTO_MAX_FRAME];
    uc_init(&st, 0, 0);
    uc_out_t out;
    uc_step(&st, 0, NULL, 0, &out); /* zeros at boot, refresh due at 4 */
    size_t n = enc_spin(f, 9, 9, 9, 9);
    uc_step(&st, 1, f, n, &out);
    CHECK(!out.write_motors); /* DISARMED: not written */
    n = enc_arm(f);
    uc_step(&st, 2, f, n, &out);
    n = enc_spin(f, 10, 20, 30, 40);
    uc_step(&st, 3, f, n, &out); /* off the 4 ms grid (4, 8, ...) */
    CHECK(out.write_motors);
    CHECK_EQ(out.motor_code[0], 10);
    CHECK_EQ(out.motor_code[3], 40);
    uc_step(&st, 4, NULL, 0, &out);
    CHECK(!out.write_motors); /* the grid's 4 ms restarted at 3 */
    uc_step(&st, 6, NULL, 0, &out);
    CHECK(!out.write_motors);
    uc_step(&st, 7, NULL, 0, &out);
    CHECK(out.write_motors); /* refreshed 4 ms after the last write */
    /* a command stream every 4 ms, phase 1: written on arrival, never twice a period */
    unsigned writes = 0;
    for (uint32_t t = 8; t < 1008; ++t) {
        n = (t % 4u == 1u) ? enc_spin(f, 50, 50, 50, 50) : 0;
        uc_step(&st, t, n ? f : NULL, n, &out);
        writes += out.write_motors;
        if (n) {
            CHECK(out.write_motors);
        }
    }
    CHECK_EQ(writes, 250);
    CHECK_EQ(st.state, PROTO_UC_ARMED);
}

/* ARM while ARMED does nothing: only SPIN_CMD keeps the window open, so a host that
 * retries ARM cannot keep the motors on their last setpoints. */
static void test_arm_while_armed_does_not_refresh_the_window(void)
{
    uc_state_t st;
    seen_t seen;
    uint8_t f[PROTO_MAX_FRAME];
    start_armed(&st, &seen);
    size_t n = enc_spin(f, 60, 60, 60, 60);
    step(&st, 10, f, n, &seen); /* last SPIN_CMD at t = 10 */
    uint32_t changes = st.state_changes;
    for (uint32_t t = 20; t < 110; t += 10) {
        n = enc_arm(f);
        step(&st, t, f, n, &seen);
        CHECK_EQ(st.state, PROTO_UC_ARMED);
        CHECK(motors_are(&seen, 60, 60, 60, 60)); /* no state change: setpoints kept */
    }
    CHECK_EQ(st.state_changes, changes);
    step(&st, 110, NULL, 0, &seen);
    CHECK_EQ(st.state, PROTO_UC_STOPPED_TIMEOUT);
    CHECK(motors_are(&seen, 0, 0, 0, 0));
}

/*
 * BL-Ctrl writes per second with the bytes arriving as on the wire: one byte every
 * 40 us (250000 baud 8N1; 80 us at 125000 gives the same counts), the main loop every 50 us, the ms clock advanced by the
 * 0.8 ms tick (+1 ms on 4 of 5 ticks, hal_avr_core.c), a SPIN_CMD every 4 ms with
 * +-0.4 ms of jitter and a TILT_CMD behind every 4.5th. Before the refresh waited for
 * a frame that is arriving, a command completing just after the 4 ms deadline meant
 * a second write in that period (410-482 writes a second measured in simavr).
 */
static unsigned writes_in_a_second(uint32_t phase_us, unsigned jitter_us, uint32_t byte_us)
{
    uc_state_t st;
    uc_init(&st, 0, 0);
    uint8_t line[64 * 1024];
    uint32_t line_t_us[sizeof line];
    size_t nline = 0;
    uint32_t seed = 12345u + phase_us;
    uint32_t free_us = 0;
    for (unsigned k = 0; k < 320 && nline + 40 < sizeof line; ++k) {
        seed = seed * 1103515245u + 12345u;
        uint32_t t_us = phase_us + 4000u * k + (seed >> 16) % (2u * jitter_us + 1u);
        t_us = t_us > jitter_us ? t_us - jitter_us : 0;
        uint8_t f[2 * PROTO_MAX_FRAME];
        size_t n = k == 0 ? enc_arm(f) : enc_spin(f, 50, 50, 50, 50);
        if (k % 9 == 4 || k % 9 == 8) {
            n += enc_tilt(&f[n], 500, 500, 500, 500);
        }
        uint32_t start = t_us > free_us ? t_us : free_us;
        for (size_t b = 0; b < n; ++b) {
            line[nline] = f[b];
            line_t_us[nline++] = start + byte_us * (uint32_t)(b + 1u); /* stop bit done */
        }
        free_us = start + byte_us * (uint32_t)n;
    }
    unsigned writes = 0;
    size_t next = 0;
    uint32_t ms = 0;
    uint8_t frac = 0;
    for (uint32_t t_us = 0; t_us < 1300000u; t_us += 50u) {
        if (t_us % 800u == 0u && t_us > 0u) {
            frac = (uint8_t)(frac + 4u);
            if (frac >= 5u) {
                frac = (uint8_t)(frac - 5u);
                ms++;
            }
        }
        size_t first = next;
        while (next < nline && line_t_us[next] <= t_us && next - first < UC_RX_CHUNK) {
            next++;
        }
        uc_out_t out;
        uc_step(&st, ms, &line[first], next - first, &out);
        if (t_us >= 200000u && t_us < 1200000u) {
            writes += out.write_motors;
        }
    }
    CHECK_EQ(st.state, PROTO_UC_ARMED);
    CHECK_EQ(st.timeouts, 0);
    return writes;
}

static void test_250_writes_a_second_with_jittery_commands(void)
{
    /* the host's SEQ changes the frames' CRC bytes, hence rule 6's shared bytes */
    for (unsigned seq0 = 0; seq0 < 256; seq0 += 51) {
    for (uint32_t byte_us = 40u; byte_us <= 80u; byte_us += 40u) {
        for (uint32_t phase = 0; phase < 4000u; phase += 130u) {
            host_seq = (uint8_t)seq0;
            unsigned w = writes_in_a_second(phase, 400u, byte_us);
            CHECK(w >= 249u && w <= 251u); /* 250 commands in the second, +-1 at its ends */
            if (w < 249u || w > 251u) {
                printf("SEQ %u, phase %u us, %u us a byte: %u writes\n", seq0, (unsigned)phase,
                       (unsigned)byte_us, w);
            }
        }
    }
    }
}

/*
 * The worst step for UC_STATUS: a false header held PROTO_MAX_FRAME - 1 bytes with
 * state-changing frames behind it; the chunk that fails its CRC releases them all in
 * one uc_step, with the timeout and the periodic status of that ms. All reach the host.
 */
static void test_tx_holds_every_status_of_the_worst_step(void)
{
    /* The longest a candidate can be held is a false header of the longest known frame
     * (IMU_DATA, 21 bytes: an unknown TYPE or a LEN over 32 is refused at its header,
     * issue 24); the frames held behind it all act in the step that fails its CRC. */
    uc_state_t st;
    seen_t seen;
    uint8_t f[128];
    seen_init(&seen);
    uc_init(&st, 0, 0);
    size_t n = enc_arm(f);
    step(&st, 0, f, n, &seen); /* ARMED, window open from t = 0 */
    const size_t held = PROTO_OVERHEAD + PROTO_LEN_IMU_DATA - 1u;
    size_t m = 0;
    const uint8_t false_header[6] = {PROTO_SYNC0, PROTO_SYNC1, PROTO_VERSION, PROTO_T_IMU_DATA,
                                     0, PROTO_LEN_IMU_DATA};
    memcpy(f, false_header, sizeof false_header); /* a known TYPE: waits for 21 bytes */
    m = sizeof false_header;
    m += enc_stop(&f[m]);
    m += enc_arm(&f[m]);
    m += enc_disarm(&f[m]);
    m += enc_stop(&f[m]); /* its first 4 bytes only reach this step */
    CHECK(m >= held + UC_RX_CHUNK);
    step(&st, 99, f, held, &seen); /* all held behind the false header */
    CHECK_EQ(st.state, PROTO_UC_ARMED);
    size_t before = seen.nstatus;
    uc_out_t out;
    size_t used = uc_step(&st, 100, &f[held], UC_RX_CHUNK, &out);
    CHECK_EQ(used, UC_RX_CHUNK);
    proto_decoder_feed(&seen.dec, out.tx, out.tx_len, status_cb, &seen);
    /* timeout, STOP, ARM, DISARM, the periodic one: all in one step */
    CHECK_EQ(seen.nstatus - before, 5);
    CHECK_EQ(out.tx_len, 5u * UC_STATUS_FRAME_LEN);
    CHECK_EQ(st.tx_dropped, 0);
    CHECK_EQ(seen.dec.c.lost, 0);
    CHECK_EQ(st.state, PROTO_UC_DISARMED);
    CHECK_EQ(st.timeouts, 1);
    CHECK(UC_TX_MAX_FRAMES >= 5u);
}


/* The RC kill: motors at zero within UC_KILL_DEBOUNCE_MS whatever the host streams;
 * ARM refused while held and for UC_KILL_RELEASE_MS after; DISARM, STOP do not leave it. */
static void test_rc_kill_stops_whatever_the_host_sends(void)
{
    uc_state_t st;
    seen_t seen;
    uint8_t f[2 * PROTO_MAX_FRAME];
    start_armed(&st, &seen);
    uint32_t t = 1;
    for (; t < 40; ++t) { /* a 1 kHz SPIN_CMD stream */
        size_t n = enc_spin(f, 100, 100, 100, 100);
        step(&st, t, f, n, &seen);
    }
    CHECK(motors_are(&seen, 100, 100, 100, 100));
    uint32_t t_kill = t;
    uint32_t t_zero = 0;
    for (; t < t_kill + 30; ++t) {
        uc_note_kill_input(&st, true);
        size_t n = enc_spin(f, 100, 100, 100, 100);
        n += enc_arm(&f[n]); /* and it keeps arming */
        seen.wrote_motors = false;
        step(&st, t, f, n, &seen);
        if (t_zero == 0 && seen.wrote_motors && motors_are(&seen, 0, 0, 0, 0)) {
            t_zero = t;
        }
        if (t_zero != 0) {
            CHECK(motors_are(&seen, 0, 0, 0, 0));
        }
    }
    CHECK_EQ(t_zero - t_kill, UC_KILL_DEBOUNCE_MS);
    CHECK_EQ(st.state, PROTO_UC_STOPPED_KILL);
    CHECK_EQ(last_state(&seen), PROTO_UC_STOPPED_KILL);
    CHECK_EQ(seen.status[(seen.nstatus - 1) % 32].rc_kill, 1);
    CHECK_EQ(seen.status[(seen.nstatus - 1) % 32].kills, 1);
    CHECK(st.arm_refused >= 27);
    /* DISARM and STOP while held: still killed */
    size_t n = enc_disarm(f);
    n += enc_stop(&f[n]);
    step(&st, t++, f, n, &seen);
    CHECK_EQ(st.state, PROTO_UC_STOPPED_KILL);
    /* let go: ARM refused for UC_KILL_RELEASE_MS, then taken */
    uint32_t t_release = t;
    for (; t < t_release + UC_KILL_RELEASE_MS + 5; ++t) {
        uc_note_kill_input(&st, false);
        n = enc_arm(f);
        step(&st, t, f, n, &seen);
        if (t < t_release + UC_KILL_RELEASE_MS) {
            CHECK_EQ(st.state, PROTO_UC_STOPPED_KILL);
        }
    }
    CHECK_EQ(st.state, PROTO_UC_ARMED);
    CHECK_EQ(st.rc_kill, false);
}

/* A glitch shorter than the debounce does nothing. */
static void test_rc_kill_glitch_is_ignored(void)
{
    uc_state_t st;
    seen_t seen;
    uint8_t f[PROTO_MAX_FRAME];
    start_armed(&st, &seen);
    for (uint32_t t = 1; t < 20; ++t) {
        uc_note_kill_input(&st, t == 10); /* 1 ms low */
        size_t n = enc_spin(f, 50, 50, 50, 50);
        step(&st, t, f, n, &seen);
    }
    CHECK_EQ(st.state, PROTO_UC_ARMED);
    CHECK_EQ(st.kills, 0);
    CHECK(motors_are(&seen, 50, 50, 50, 50));
}

/* Pack voltage: the first reading at once, then the period's mean, in mV. */
static void test_vbat_reported(void)
{
    CHECK_EQ(uc_vbat_mv(0), 0);
    CHECK_EQ(uc_vbat_mv(1023), 28472); /* 1023 * 5000 * 57 / 10240 = 28472.2 */
    CHECK_EQ(uc_vbat_mv(560), 15586);  /* 560 * 27.832 = 15585.9: a 4S pack */
    uc_state_t st;
    seen_t seen;
    seen_init(&seen);
    uc_init(&st, 0, 0);
    step(&st, 0, NULL, 0, &seen);
    CHECK_EQ(seen.status[0].vbat_mv, 0); /* nothing measured yet */
    uc_note_vbat(&st, 560, 10);
    for (uint32_t t = 1; t <= 100; ++t) {
        if (t > 1) {
            uc_note_vbat(&st, t <= 50 ? 560 : 540, 10);
        }
        step(&st, t, NULL, 0, &seen);
    }
    /* the periodic status at 100 ms: mean code of 51 x 560 and 50 x 540 = 550.1 -> 550 */
    CHECK_EQ(seen.nstatus, 2);
    CHECK_EQ(seen.status[1].vbat_mv, uc_vbat_mv(550));
}

/* The app reads PB0 and ADC7 through the HAL. */
static void test_app_kill_and_vbat(void)
{
    fake_reset(PROTO_RESET_PORF);
    uc_app_init();
    fake.vbat_code = 560;
    fake.vbat_samples = 12;
    app_run(10);
    app_push(enc_arm);
    app_push(enc_spin_42);
    app_run(20);
    CHECK_EQ(uc_app_state()->state, PROTO_UC_ARMED);
    CHECK_EQ(uc_app_state()->vbat_mv, uc_vbat_mv(560));
    fake.kill_low = true;
    app_push(enc_spin_42);
    app_run(23);
    CHECK_EQ(uc_app_state()->state, PROTO_UC_STOPPED_KILL);
    CHECK_EQ(fake.i2c[0x29].last_written, 0);
    CHECK(fake.i2c[0x29].last_write_ms <= 20 + UC_KILL_DEBOUNCE_MS + 1);
}

int main(void)
{
    RUN(test_reset_keeps_motors_stopped_until_arm);
    RUN(test_timeout_100ms_without_commands);
    RUN(test_timeout_after_arm_alone);
    RUN(test_only_corrupted_frames_stop_the_motors);
    RUN(test_tilt_alone_does_not_keep_motors_alive);
    RUN(test_stale_bytes_do_not_excuse_a_stall);
    RUN(test_stop_latches_until_arm);
    RUN(test_arm_stop_in_one_chunk_reports_both);
    RUN(test_schedules_250hz_motors_10hz_status);
    RUN(test_spin_cmd_is_written_when_it_arrives);
    RUN(test_servo_pwm_mapping);
    RUN(test_app_on_fake_hal);
    RUN(test_app_after_watchdog_reset);
    RUN(test_arm_while_armed_does_not_refresh_the_window);
    RUN(test_250_writes_a_second_with_jittery_commands);
    RUN(test_tx_holds_every_status_of_the_worst_step);
    RUN(test_rc_kill_stops_whatever_the_host_sends);
    RUN(test_rc_kill_glitch_is_ignored);
    RUN(test_vbat_reported);
    RUN(test_app_kill_and_vbat);
    return check_summary("test_uc");
}
