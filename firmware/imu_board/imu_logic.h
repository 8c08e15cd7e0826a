/*
 * IMU board logic (paper Sect. IV-B): every 4 ms (250 Hz) one IMU_DATA with the
 * tilt angles alpha_i read from the servo potentiometers (10-bit ADC), the
 * spin speeds read back from the BL-Ctrls over I2C (8 bit) and the three
 * ADXRS610 body rates (10-bit ADC); IMU_STATUS at 10 Hz.
 *
 * Pure: imu_tick(state, now_ms, inputs) -> frames. imu_app.c gathers the
 * inputs from the HAL; the host tests pass them directly.
 */
#ifndef HOLOFC_IMU_LOGIC_H
#define HOLOFC_IMU_LOGIC_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "../common/protocol.h"

#define IMU_FW_VERSION 1u
#define IMU_PERIOD_MS 4u          /* 250 Hz */
#define IMU_STATUS_PERIOD_MS 100u /* 10 Hz */
#define IMU_SERVOS 4u
#define IMU_GYROS 3u
#define IMU_ADC_CHANNELS (IMU_SERVOS + IMU_GYROS) /* ADC0..3 pots, ADC4..6 gyro X Y Z */
#define IMU_ADC_MAX_SWEEPS 64u    /* = HAL_ADC_MAX_SWEEPS: that many sweeps untaken is an overrun */
#define IMU_TX_MAX (2u * PROTO_MAX_FRAME) /* IMU_DATA + IMU_STATUS in one tick */

/*
 * Potentiometer calibration of one propeller group: ADC codes read at
 * alpha = -pi/2 and +pi/2 (the mechanical end stops, Sect. IV-A). Mapped
 * linearly onto the protocol's alpha code 0..1023 and saturated; a reversed
 * pot has adc_at_min > adc_at_max. Default {0, 1023}: raw ADC = code.
 */
typedef struct {
    uint16_t adc_at_min;
    uint16_t adc_at_max;
} imu_alpha_cal_t;

typedef struct {
    uint8_t adc_sweeps;               /* hal_adc_take's return: 0 = no new sample */
    uint16_t adc[IMU_ADC_CHANNELS];   /* mean codes over those sweeps */
    uint8_t spin_ok_mask;             /* bit i: BL-Ctrl i answered */
    uint8_t spin_code[IMU_SERVOS];    /* valid where its bit is set */
} imu_inputs_t;

typedef struct {
    uint8_t reset_cause;
    uint8_t tx_seq;
    uint32_t boot_ms;
    uint32_t next_tick_ms;
    uint32_t next_status_ms;
    uint16_t adc[IMU_ADC_CHANNELS];  /* last good values: reused after an overrun */
    uint8_t spin_code[IMU_SERVOS];   /* last good values: reused after an I2C error */
    uint16_t i2c_errors;
    uint16_t adc_overruns;
    uint16_t frames_sent;            /* frames emitted so far (IMU_STATUS reports it) */
    uint16_t tx_dropped;
    uint16_t late_ticks;             /* ticks skipped because the loop stalled */
    imu_alpha_cal_t cal[IMU_SERVOS];
} imu_state_t;

void imu_init(imu_state_t *s, uint8_t reset_cause, uint32_t now_ms);
/* true when a 4 ms tick is due at now_ms (and schedules the next one). */
bool imu_tick_due(imu_state_t *s, uint32_t now_ms);
/* Builds this tick's frames into tx[cap]; returns their total length (0 on a bug). */
size_t imu_tick(imu_state_t *s, uint32_t now_ms, const imu_inputs_t *in, uint8_t *tx, size_t cap);
uint16_t imu_alpha_code(const imu_alpha_cal_t *cal, uint16_t adc);
void imu_note_tx_dropped(imu_state_t *s);

#endif /* HOLOFC_IMU_LOGIC_H */
