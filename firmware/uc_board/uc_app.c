/* uC board application; see uc_app.h. */
#include "uc_app.h"

#include "../common/blctrl.h"
#include "../hal/hal.h"

PROTO_STATIC_ASSERT(BLCTRL_COUNT == UC_MOTORS, one_blctrl_per_motor);
PROTO_STATIC_ASSERT(HAL_SERVO_CHANNELS == UC_MOTORS, one_servo_per_group);
/* The worst step's UC_STATUS frames fit an empty TX ring (one slot stays empty). */
PROTO_STATIC_ASSERT(UC_TX_MAX <= HAL_UART_TX_SIZE - 1u, tx_ring_holds_the_worst_step);

static uc_state_t uc;

void uc_app_init(void)
{
    hal_init();
    hal_uart_init();
    hal_i2c_init();
    hal_servo_init(); /* outputs off: no pulse until the first TILT_CMD */
    hal_kill_init();
    hal_vbat_init();
    uc_init(&uc, hal_reset_cause(), hal_millis());
    hal_wdt_enable();
}

void uc_app_poll(void)
{
    uint8_t rx[UC_RX_CHUNK];
    uc_out_t out;

    hal_wdt_kick(); /* the loop runs every < 1 ms; a hang resets within HAL_WDT_TIMEOUT_MS */
    size_t n = hal_uart_read(rx, sizeof rx);
    uint16_t vbat_code = 0;
    uint8_t vbat_n = hal_vbat_take(&vbat_code);
    uc_note_vbat(&uc, vbat_code, vbat_n);
    uc_note_kill_input(&uc, hal_kill_asserted()); /* judged first in uc_step */
    (void)uc_step(&uc, hal_millis(), rx, n, &out); /* n <= UC_RX_CHUNK: all consumed */

    if (out.write_motors) {
        for (uint8_t i = 0; i < UC_MOTORS; ++i) {
            uc_note_i2c_result(&uc, hal_i2c_write(BLCTRL_ADDR7(i), &out.motor_code[i], 1) ==
                                        HAL_I2C_OK);
        }
    }
    if (out.servo_changed) {
        for (uint8_t i = 0; i < UC_MOTORS; ++i) {
            hal_servo_set(i, out.servo_tenth_us[i]);
        }
    }
    /* Frame by frame, so a full TX ring drops whole frames only. */
    for (size_t off = 0; off < out.tx_len; off += UC_STATUS_FRAME_LEN) {
        if (!hal_uart_write(&out.tx[off], UC_STATUS_FRAME_LEN)) {
            uc_note_tx_dropped(&uc);
        }
    }
}

const uc_state_t *uc_app_state(void)
{
    return &uc;
}
