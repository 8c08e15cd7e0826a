/* Host fakes behind hal.h; see hal_host.h. */
#include "hal_host.h"

#include <string.h>

fake_board_t fake;

void fake_reset(uint8_t reset_cause)
{
    memset(&fake, 0, sizeof fake);
    fake.reset_cause = reset_cause;
    fake.tx_free = HAL_UART_TX_SIZE - 1u;
    for (unsigned k = 0; k < HAL_ADC_CHANNELS; ++k) {
        fake.adc[k] = 512u;
    }
}

void fake_set_time(uint32_t now_ms)
{
    fake.now_ms = now_ms;
}

bool fake_rx_push(const uint8_t *data, size_t n)
{
    if (n > sizeof fake.rx - fake.rx_len) {
        fake.rx_dropped++;
        return false;
    }
    memcpy(&fake.rx[fake.rx_len], data, n);
    fake.rx_len += n;
    return true;
}

size_t fake_tx_take(uint8_t *out, size_t cap)
{
    size_t n = fake.tx_len < cap ? fake.tx_len : cap;
    memcpy(out, fake.tx, n);
    memmove(fake.tx, &fake.tx[n], fake.tx_len - n);
    fake.tx_len -= n;
    return n;
}

void hal_init(void)
{
    fake.inited = true;
}

uint8_t hal_reset_cause(void)
{
    return (uint8_t)(fake.reset_cause & 0x0Fu);
}

void hal_wdt_enable(void)
{
    fake.wdt_enabled = true;
    fake.wdt_last_kick_ms = fake.now_ms;
}

void hal_wdt_kick(void)
{
    if (fake.wdt_enabled) {
        uint32_t gap = fake.now_ms - fake.wdt_last_kick_ms;
        if (gap > fake.wdt_max_gap_ms) {
            fake.wdt_max_gap_ms = gap;
        }
    }
    fake.wdt_last_kick_ms = fake.now_ms;
}

void hal_idle(void)
{
    /* the host tests step the clock themselves */
}

uint32_t hal_millis(void)
{
    return fake.now_ms;
}

void hal_uart_init(void)
{
}

size_t hal_uart_read(uint8_t *buf, size_t max)
{
    size_t n = fake.rx_len < max ? fake.rx_len : max;
    memcpy(buf, fake.rx, n);
    memmove(fake.rx, &fake.rx[n], fake.rx_len - n);
    fake.rx_len -= n;
    return n;
}

bool hal_uart_write(const uint8_t *buf, size_t n)
{
    if (n > fake.tx_free || n > sizeof fake.tx - fake.tx_len) {
        return false;
    }
    memcpy(&fake.tx[fake.tx_len], buf, n);
    fake.tx_len += n;
    return true;
}

uint16_t hal_uart_rx_dropped(void)
{
    return fake.rx_dropped;
}

void hal_i2c_init(void)
{
}

hal_i2c_result_t hal_i2c_write(uint8_t addr7, const uint8_t *buf, uint8_t n)
{
    fake_i2c_dev_t *d = &fake.i2c[addr7 & 0x7Fu];
    if (d->fail != HAL_I2C_OK) {
        return d->fail;
    }
    d->writes++;
    d->last_written = n > 0 ? buf[0] : 0u;
    d->last_write_ms = fake.now_ms;
    return HAL_I2C_OK;
}

hal_i2c_result_t hal_i2c_read(uint8_t addr7, uint8_t *buf, uint8_t n)
{
    fake_i2c_dev_t *d = &fake.i2c[addr7 & 0x7Fu];
    if (d->fail != HAL_I2C_OK) {
        return d->fail;
    }
    d->reads++;
    for (uint8_t i = 0; i < n; ++i) {
        buf[i] = d->read_value;
    }
    return HAL_I2C_OK;
}

void hal_adc_init(void)
{
}

uint8_t hal_adc_take(uint16_t codes[HAL_ADC_CHANNELS])
{
    uint8_t n = fake.adc_sweeps;
    if (n > 0) {
        memcpy(codes, fake.adc, sizeof fake.adc);
    }
    fake.adc_sweeps = 0;
    return n;
}

void hal_servo_init(void)
{
    memset(fake.servo, 0, sizeof fake.servo);
}

void hal_servo_set(uint8_t channel, uint16_t pulse_tenth_us)
{
    if (channel < HAL_SERVO_CHANNELS) {
        fake.servo[channel] = pulse_tenth_us;
        fake.servo_sets++;
    }
}

void hal_kill_init(void)
{
}

bool hal_kill_asserted(void)
{
    return fake.kill_low;
}

void hal_vbat_init(void)
{
}

uint8_t hal_vbat_take(uint16_t *code)
{
    uint8_t n = fake.vbat_samples;
    if (n > 0) {
        *code = fake.vbat_code;
    }
    fake.vbat_samples = 0;
    return n;
}
