/* IMU board logic; see imu_logic.h. */
#include "imu_logic.h"

#include <string.h>

PROTO_STATIC_ASSERT(IMU_SERVOS == sizeof(((proto_imu_data_t *)0)->spin_code), servos_match_msg);
PROTO_STATIC_ASSERT(IMU_GYROS == sizeof(((proto_imu_data_t *)0)->gyro_code) / sizeof(uint16_t),
                    gyros_match_msg);
PROTO_STATIC_ASSERT(IMU_TX_MAX >= 2u * PROTO_OVERHEAD + PROTO_LEN_IMU_DATA + PROTO_LEN_IMU_STATUS,
                    tx_room);

uint16_t imu_alpha_code(const imu_alpha_cal_t *cal, uint16_t adc)
{
    int32_t lo = cal->adc_at_min;
    int32_t hi = cal->adc_at_max;
    if (lo == 0 && hi == (int32_t)PROTO_CODE10_MAX) {
        /* the default calibration is the identity: no 32-bit division (~800 cycles a
         * servo, in front of every IMU_DATA) */
        return adc > PROTO_CODE10_MAX ? PROTO_CODE10_MAX : adc;
    }
    if (lo == hi) {
        return PROTO_CODE10_MAX / 2u; /* unusable calibration: report mid-scale, not garbage */
    }
    /* code = (adc - lo) * 1023 / (hi - lo), rounded half away from zero, saturated. */
    int32_t num = ((int32_t)adc - lo) * (int32_t)PROTO_CODE10_MAX;
    int32_t den = hi - lo;
    if (den < 0) {
        num = -num;
        den = -den;
    }
    int32_t code = num >= 0 ? (num + den / 2) / den : -((-num + den / 2) / den);
    if (code < 0) {
        code = 0;
    }
    if (code > (int32_t)PROTO_CODE10_MAX) {
        code = PROTO_CODE10_MAX;
    }
    return (uint16_t)code;
}

void imu_init(imu_state_t *s, uint8_t reset_cause, uint32_t now_ms)
{
    memset(s, 0, sizeof *s);
    s->reset_cause = (uint8_t)(reset_cause & PROTO_RESET_MASK);
    s->boot_ms = now_ms;
    s->next_tick_ms = now_ms + IMU_PERIOD_MS; /* one period for the first ADC sweeps */
    s->next_status_ms = now_ms + IMU_PERIOD_MS;
    for (unsigned i = 0; i < IMU_SERVOS; ++i) {
        s->cal[i].adc_at_min = 0;
        s->cal[i].adc_at_max = PROTO_CODE10_MAX;
        s->adc[i] = PROTO_CODE10_MAX / 2u;
    }
    for (unsigned i = IMU_SERVOS; i < IMU_ADC_CHANNELS; ++i) {
        s->adc[i] = 512u; /* gyro zero until the first sweep */
    }
}

bool imu_tick_due(imu_state_t *s, uint32_t now_ms)
{
    if ((int32_t)(now_ms - s->next_tick_ms) < 0) {
        return false;
    }
    s->next_tick_ms += IMU_PERIOD_MS;
    if ((int32_t)(now_ms - s->next_tick_ms) >= 0) {
        /* Stalled for more than a period: skip the missed ticks, do not burst. */
        s->late_ticks++;
        s->next_tick_ms = now_ms + IMU_PERIOD_MS;
    }
    return true;
}

static size_t put_frame(imu_state_t *s, const proto_msg_t *msg, uint8_t *tx, size_t cap)
{
    size_t n = 0;
    if (proto_encode_frame(msg, tx, cap, &n) != PROTO_OK) {
        return 0;
    }
    s->tx_seq++;
    s->frames_sent++;
    return n;
}

size_t imu_tick(imu_state_t *s, uint32_t now_ms, const imu_inputs_t *in, uint8_t *tx, size_t cap)
{
    if (in->adc_sweeps == 0 || in->adc_sweeps >= IMU_ADC_MAX_SWEEPS) {
        s->adc_overruns++; /* no fresh sample this period, or the sums overflowed */
    }
    if (in->adc_sweeps > 0) {
        memcpy(s->adc, in->adc, sizeof s->adc);
    }
    for (unsigned i = 0; i < IMU_SERVOS; ++i) {
        if (in->spin_ok_mask & (1u << i)) {
            s->spin_code[i] = in->spin_code[i];
        } else {
            s->i2c_errors++;
        }
    }

    proto_msg_t msg;
    memset(&msg, 0, sizeof msg);
    msg.type = PROTO_T_IMU_DATA;
    msg.seq = s->tx_seq;
    for (unsigned i = 0; i < IMU_SERVOS; ++i) {
        msg.u.imu_data.alpha_code[i] = imu_alpha_code(&s->cal[i], s->adc[i]);
        msg.u.imu_data.spin_code[i] = s->spin_code[i];
    }
    for (unsigned k = 0; k < IMU_GYROS; ++k) {
        /* ADXRS610 ratiometric to the 5 V AVCC reference: raw code, zero at 512. */
        uint16_t g = s->adc[IMU_SERVOS + k];
        msg.u.imu_data.gyro_code[k] = g > PROTO_CODE10_MAX ? PROTO_CODE10_MAX : g;
    }
    size_t len = put_frame(s, &msg, tx, cap);
    if (len == 0) {
        return 0;
    }

    if ((int32_t)(now_ms - s->next_status_ms) >= 0) {
        s->next_status_ms += IMU_STATUS_PERIOD_MS;
        if ((int32_t)(now_ms - s->next_status_ms) >= 0) {
            s->next_status_ms = now_ms + IMU_STATUS_PERIOD_MS;
        }
        memset(&msg, 0, sizeof msg);
        msg.type = PROTO_T_IMU_STATUS;
        msg.seq = s->tx_seq;
        msg.u.imu_status.reset_cause = s->reset_cause;
        msg.u.imu_status.fw_version = IMU_FW_VERSION;
        msg.u.imu_status.uptime_ms = now_ms - s->boot_ms;
        msg.u.imu_status.i2c_errors = s->i2c_errors;
        msg.u.imu_status.adc_overruns = s->adc_overruns;
        msg.u.imu_status.frames_sent = s->frames_sent; /* before this frame */
        len += put_frame(s, &msg, tx + len, cap - len);
    }
    return len;
}

void imu_note_tx_dropped(imu_state_t *s)
{
    s->tx_dropped++;
}
