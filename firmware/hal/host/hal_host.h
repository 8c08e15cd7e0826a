/*
 * Host fakes behind hal.h: the test owns the clock, the serial bytes, the
 * BL-Ctrls, the ADC and the reset cause, and reads back what the firmware
 * did. One fake board per process (the HAL is a singleton on the chip too).
 */
#ifndef HOLOFC_HAL_HOST_H
#define HOLOFC_HAL_HOST_H

#include "../hal.h"

#define FAKE_I2C_DEVICES 128u
#define FAKE_TX_CAP 8192u

typedef struct {
    uint32_t writes;          /* completed write transfers */
    uint32_t reads;
    uint8_t last_written;     /* first byte of the last write */
    uint32_t last_write_ms;
    uint8_t read_value;       /* what a 1-byte read returns */
    hal_i2c_result_t fail;    /* != OK: every transfer fails with it */
} fake_i2c_dev_t;

typedef struct {
    uint32_t now_ms;
    uint8_t reset_cause;
    bool wdt_enabled;
    uint32_t wdt_last_kick_ms;
    uint32_t wdt_max_gap_ms;  /* longest gap between kicks while enabled */
    /* UART */
    uint8_t rx[HAL_UART_RX_SIZE];
    size_t rx_len;
    uint8_t tx[FAKE_TX_CAP];
    size_t tx_len;
    size_t tx_free;           /* room the fake TX ring reports (default: plenty) */
    uint16_t rx_dropped;
    /* I2C */
    fake_i2c_dev_t i2c[FAKE_I2C_DEVICES];
    /* ADC */
    uint16_t adc[HAL_ADC_CHANNELS];
    uint8_t adc_sweeps;       /* returned (and cleared) by the next take */
    /* uC board inputs */
    bool kill_low;            /* the RC kill pin reads low (kill) */
    uint16_t vbat_code;       /* the pack-voltage channel's code */
    uint8_t vbat_samples;     /* returned (and cleared) by the next take */
    /* servo */
    uint16_t servo[HAL_SERVO_CHANNELS];
    uint32_t servo_sets;
    bool inited;
} fake_board_t;

extern fake_board_t fake;

/* Power-on state of the fake board with the given MCUSR bits. */
void fake_reset(uint8_t reset_cause);
/* The fake clock, in ms since the fake reset. */
void fake_set_time(uint32_t now_ms);
bool fake_rx_push(const uint8_t *data, size_t n);
/* Moves the firmware's TX bytes out; returns their number. */
size_t fake_tx_take(uint8_t *out, size_t cap);

#endif /* HOLOFC_HAL_HOST_H */
