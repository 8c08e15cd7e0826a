/* IMU board application; see imu_app.h. */
#include "imu_app.h"

#include "../common/blctrl.h"
#include "../hal/hal.h"

PROTO_STATIC_ASSERT(HAL_ADC_CHANNELS == IMU_ADC_CHANNELS, adc_channels_match);
PROTO_STATIC_ASSERT(HAL_ADC_MAX_SWEEPS == IMU_ADC_MAX_SWEEPS, adc_sweeps_match);
PROTO_STATIC_ASSERT(BLCTRL_COUNT == IMU_SERVOS, one_blctrl_per_group);

static imu_state_t imu;
/* The BL-Ctrl speeds read after the last frame went out: the next frame's. */
static uint8_t spin_code[IMU_SERVOS];
static uint8_t spin_ok_mask;

static void read_blctrls(void)
{
    spin_ok_mask = 0;
    for (uint8_t i = 0; i < IMU_SERVOS; ++i) {
        spin_code[i] = 0;
        if (hal_i2c_read(BLCTRL_ADDR7(i), &spin_code[i], 1) == HAL_I2C_OK) {
            spin_ok_mask = (uint8_t)(spin_ok_mask | (1u << i));
        }
    }
}

void imu_app_init(void)
{
    hal_init();
    hal_uart_init();
    hal_i2c_init();
    hal_adc_init(); /* free-running sweeps, averaged over each 4 ms period */
    imu_init(&imu, hal_reset_cause(), hal_millis());
    read_blctrls(); /* speeds for the first frame */
    hal_wdt_enable();
}

/*
 * At the tick the frame goes out first (the ADC means of the last 4 ms and the speeds
 * read after the previous frame), then the four BL-Ctrl reads for the next one: the
 * gyros and the potentiometers do not wait ~0.45 ms for the bus (the attitude loop
 * feels every ms of gyro latency; the measured speeds are only logged, 4 ms older).
 */
void imu_app_poll(void)
{
    hal_wdt_kick();
    uint32_t now = hal_millis();
    if (!imu_tick_due(&imu, now)) {
        return;
    }
    imu_inputs_t in;
    in.adc_sweeps = hal_adc_take(in.adc);
    in.spin_ok_mask = spin_ok_mask;
    for (uint8_t i = 0; i < IMU_SERVOS; ++i) {
        in.spin_code[i] = spin_code[i];
    }
    uint8_t tx[IMU_TX_MAX];
    size_t n = imu_tick(&imu, now, &in, tx, sizeof tx);
    if (n > 0 && !hal_uart_write(tx, n)) {
        imu_note_tx_dropped(&imu);
    }
    read_blctrls();
}

const imu_state_t *imu_app_state(void)
{
    return &imu;
}
