/* IMU board: logic with explicit time and inputs, then the app on the fake HAL. */
#include <string.h>

#include "../common/blctrl.h"
#include "../hal/host/hal_host.h"
#include "../imu_board/imu_app.h"
#include "../imu_board/imu_logic.h"
#include "check.h"

typedef struct {
    proto_imu_data_t data[300];
    size_t ndata;
    proto_imu_status_t status[20];
    size_t nstatus;
    proto_decoder_t dec;
} rx_t;

static void rx_cb(void *ctx, const proto_msg_t *m)
{
    rx_t *r = (rx_t *)ctx;
    if (m->type == PROTO_T_IMU_DATA && r->ndata < 300) {
        r->data[r->ndata++] = m->u.imu_data;
    } else if (m->type == PROTO_T_IMU_STATUS && r->nstatus < 20) {
        r->status[r->nstatus++] = m->u.imu_status;
    }
}

static void inputs(imu_inputs_t *in, uint8_t sweeps, uint8_t ok_mask)
{
    memset(in, 0, sizeof *in);
    in->adc_sweeps = sweeps;
    for (unsigned i = 0; i < IMU_SERVOS; ++i) {
        in->adc[i] = (uint16_t)(100u * (i + 1u));
        in->spin_code[i] = (uint8_t)(110u + i);
    }
    in->adc[4] = 512;
    in->adc[5] = 0;
    in->adc[6] = 1023;
    in->spin_ok_mask = ok_mask;
}

static void run(imu_state_t *s, uint32_t from, uint32_t to, const imu_inputs_t *in, rx_t *r)
{
    for (uint32_t t = from; t < to; ++t) {
        if (imu_tick_due(s, t)) {
            uint8_t tx[IMU_TX_MAX];
            size_t n = imu_tick(s, t, in, tx, sizeof tx);
            CHECK(n > 0);
            proto_decoder_feed(&r->dec, tx, n, rx_cb, r);
        }
    }
}

static void test_rates_and_content(void)
{
    imu_state_t s;
    rx_t r;
    memset(&r, 0, sizeof r);
    proto_decoder_init(&r.dec);
    imu_init(&s, PROTO_RESET_EXTRF, 0);
    imu_inputs_t in;
    inputs(&in, 7, 0x0F);
    run(&s, 0, 1000, &in, &r);
    CHECK_EQ(r.ndata, 249); /* t = 4, 8, ..., 996: one period is left for the first sweeps */
    CHECK_EQ(r.nstatus, 10);
    CHECK_EQ(r.dec.c.lost, 0);
    CHECK_EQ(r.dec.c.ok, 259);
    const proto_imu_data_t *d = &r.data[0];
    CHECK_EQ(d->alpha_code[0], 100);
    CHECK_EQ(d->alpha_code[3], 400);
    CHECK_EQ(d->spin_code[0], 110);
    CHECK_EQ(d->spin_code[3], 113);
    CHECK_EQ(d->gyro_code[0], 512);
    CHECK_EQ(d->gyro_code[1], 0);
    CHECK_EQ(d->gyro_code[2], 1023);
    const proto_imu_status_t *st = &r.status[9];
    CHECK_EQ(st->reset_cause, PROTO_RESET_EXTRF);
    CHECK_EQ(st->fw_version, IMU_FW_VERSION);
    CHECK_EQ(st->uptime_ms, 904); /* statuses at 4, 104, ..., 904 */
    CHECK_EQ(st->i2c_errors, 0);
    CHECK_EQ(st->adc_overruns, 0);
    CHECK_EQ(st->frames_sent, 226 + 9); /* IMU_DATA at 4..904 and 9 earlier statuses */
}

static void test_i2c_errors_and_adc_overruns(void)
{
    imu_state_t s;
    rx_t r;
    memset(&r, 0, sizeof r);
    proto_decoder_init(&r.dec);
    imu_init(&s, 0, 0);
    imu_inputs_t in;
    inputs(&in, 7, 0x0F);
    run(&s, 0, 10, &in, &r); /* ticks at 4 and 8 */
    imu_inputs_t bad;
    inputs(&bad, 0, 0x0D); /* BL-Ctrl 1 silent, no ADC sweep */
    bad.adc[0] = 999;      /* must not be used: no sweep completed */
    bad.spin_code[1] = 0;
    run(&s, 10, 14, &bad, &r); /* tick at 12 */
    CHECK_EQ(s.i2c_errors, 1);
    CHECK_EQ(s.adc_overruns, 1);
    const proto_imu_data_t *d = &r.data[r.ndata - 1];
    CHECK_EQ(d->alpha_code[0], 100); /* last good sample */
    CHECK_EQ(d->spin_code[1], 111);  /* last good speed */
    inputs(&bad, IMU_ADC_MAX_SWEEPS, 0x0F); /* accumulator full: the loop stalled */
    run(&s, 14, 18, &bad, &r);
    CHECK_EQ(s.adc_overruns, 2);
    run(&s, 18, 120, &in, &r);
    CHECK(r.nstatus >= 2);
    CHECK_EQ(r.status[r.nstatus - 1].i2c_errors, 1);
    CHECK_EQ(r.status[r.nstatus - 1].adc_overruns, 2);
}

static void test_stall_skips_ticks(void)
{
    imu_state_t s;
    imu_init(&s, 0, 0);
    CHECK(!imu_tick_due(&s, 3));
    CHECK(imu_tick_due(&s, 4));
    CHECK(!imu_tick_due(&s, 7));
    CHECK(imu_tick_due(&s, 30)); /* late by 6 periods: one tick, not a burst */
    CHECK(!imu_tick_due(&s, 31));
    CHECK_EQ(s.late_ticks, 1);
    CHECK(imu_tick_due(&s, 34));
}

static void test_alpha_calibration(void)
{
    imu_alpha_cal_t id = {0, 1023};
    CHECK_EQ(imu_alpha_code(&id, 0), 0);
    CHECK_EQ(imu_alpha_code(&id, 777), 777);
    CHECK_EQ(imu_alpha_code(&id, 1023), 1023);
    imu_alpha_cal_t narrow = {200, 800}; /* end stops at ADC 200 and 800 */
    CHECK_EQ(imu_alpha_code(&narrow, 200), 0);
    CHECK_EQ(imu_alpha_code(&narrow, 800), 1023);
    CHECK_EQ(imu_alpha_code(&narrow, 500), 512); /* 511.5 rounds up */
    CHECK_EQ(imu_alpha_code(&narrow, 100), 0);   /* saturated */
    CHECK_EQ(imu_alpha_code(&narrow, 900), 1023);
    imu_alpha_cal_t reversed = {800, 200};
    CHECK_EQ(imu_alpha_code(&reversed, 800), 0);
    CHECK_EQ(imu_alpha_code(&reversed, 200), 1023);
    CHECK_EQ(imu_alpha_code(&reversed, 1000), 0);
    imu_alpha_cal_t broken = {300, 300};
    CHECK_EQ(imu_alpha_code(&broken, 300), 511);
}

static void test_app_on_fake_hal(void)
{
    fake_reset(PROTO_RESET_BORF);
    for (uint8_t i = 0; i < BLCTRL_COUNT; ++i) {
        fake.i2c[BLCTRL_ADDR7(i)].read_value = (uint8_t)(200u + i);
    }
    fake.adc[4] = 600;
    imu_app_init();
    CHECK(fake.wdt_enabled);
    while (fake.now_ms < 1000) {
        fake.adc_sweeps = 7; /* the ADC ISR completes sweeps in the background */
        imu_app_poll();
        fake.now_ms++;
    }
    CHECK(fake.wdt_max_gap_ms <= 1);
    CHECK_EQ(fake.i2c[0x29].reads, 250); /* once at init, then after each of 249 frames */
    uint8_t tx[FAKE_TX_CAP];
    size_t n = fake_tx_take(tx, sizeof tx);
    rx_t r;
    memset(&r, 0, sizeof r);
    proto_decoder_init(&r.dec);
    proto_decoder_feed(&r.dec, tx, n, rx_cb, &r);
    CHECK_EQ(r.ndata, 249);
    CHECK_EQ(r.nstatus, 10);
    CHECK_EQ(r.data[10].spin_code[2], 202);
    CHECK_EQ(r.data[10].gyro_code[0], 600);
    CHECK_EQ(r.status[0].reset_cause, PROTO_RESET_BORF);
    CHECK_EQ(imu_app_state()->tx_dropped, 0);
    /* a speed read after a frame goes out with the next one */
    fake.i2c[0x2A].read_value = 77;
    for (unsigned frames = 0; frames < 2;) {
        fake.adc_sweeps = 7;
        size_t before = fake.tx_len;
        imu_app_poll();
        fake.now_ms++;
        frames += fake.tx_len != before;
    }
    n = fake_tx_take(tx, sizeof tx);
    memset(&r, 0, sizeof r);
    proto_decoder_init(&r.dec);
    proto_decoder_feed(&r.dec, tx, n, rx_cb, &r);
    CHECK_EQ(r.ndata, 2);
    CHECK_EQ(r.data[0].spin_code[1], 201); /* read before the change */
    CHECK_EQ(r.data[1].spin_code[1], 77);
    /* a BL-Ctrl that NACKs is counted once per 4 ms tick, from the frame after the
     * first failed read */
    fake.i2c[0x2B].fail = HAL_I2C_NACK;
    unsigned frames = 0;
    while (fake.now_ms < 1100) {
        fake.adc_sweeps = 7;
        uint16_t sent = imu_app_state()->frames_sent;
        imu_app_poll();
        fake.now_ms++;
        frames += imu_app_state()->frames_sent != sent;
    }
    CHECK(frames >= 23);
    CHECK_EQ(imu_app_state()->i2c_errors, frames - 1u);
}

int main(void)
{
    RUN(test_rates_and_content);
    RUN(test_i2c_errors_and_adc_overruns);
    RUN(test_stall_skips_ticks);
    RUN(test_alpha_calibration);
    RUN(test_app_on_fake_hal);
    return check_summary("test_imu");
}
