/* ATmega1284P HAL: TWI master, blocking with bounded waits and bus recovery (hal.h). */
#include "../hal.h"
#include "hal_avr.h"

#include <avr/io.h>
#include <util/delay.h>
#include <util/twi.h>

/*
 * Every wait for TWINT (or for the STOP to go out) is bounded by time, measured on the
 * tick timer, whatever the compiler makes of the loop: one wait at most
 * HAL_I2C_WAIT_US, one transfer (all its attempts) at most HAL_I2C_TRANSFER_US. The
 * bound used to be a spin count (~1.75 ms a wait): a clock-stretching BL-Ctrl could
 * hold one loop iteration ~28 ms against the 30 ms watchdog.
 */
#define TWI_COUNTS(us) ((uint8_t)(((us) * 1000UL) / HAL_AVR_TICK_NS_PER_COUNT))
#define TWI_WAIT_COUNTS TWI_COUNTS(HAL_I2C_WAIT_US)
#define TWI_TRANSFER_COUNTS TWI_COUNTS(HAL_I2C_TRANSFER_US)
typedef char twi_waits_below_one_tick[TWI_TRANSFER_COUNTS < HAL_AVR_TICK_TOP ? 1 : -1];

static uint8_t twi_budget; /* counts of 3.2 us left for the transfer in progress */

#define TWCR_GO ((uint8_t)((1u << TWINT) | (1u << TWEN)))
#define SCL_BIT (1u << PC0)
#define SDA_BIT (1u << PC1)
#define RECOVERY_HALF_BIT_US 5u /* 100 kHz: slow enough for any slave */
#define RECOVERY_CLOCKS 9u      /* a slave mid-byte needs at most 8 bits and the ACK */

/* Waits while `busy` (TWINT low, or TWSTO high) for at most `limit` and what is left of
 * the transfer's time. */
static bool twi_wait_while(uint8_t mask, uint8_t busy, uint8_t limit)
{
    if (limit > twi_budget) {
        limit = twi_budget;
    }
    uint8_t start = hal_avr_tick_count();
    uint8_t spent;
    bool done;
    for (;;) {
        spent = hal_avr_tick_elapsed(start);
        done = (TWCR & mask) != busy;
        if (done || spent >= limit) {
            break;
        }
    }
    twi_budget = (uint8_t)(twi_budget - (spent < twi_budget ? spent : twi_budget));
    return done;
}

/*
 * Bus recovery (NXP UM10204, 3.1.16): a slave cut off in the middle of a byte (its
 * master reset, a glitch) holds SDA low until it has clocked the byte out; it would
 * block every later transfer of both boards, the zeros that stop the motors too.
 * Clock SCL until SDA is released (at most 9 times), then send a STOP so that both
 * masters' TWI units see the bus free again. Lines are driven open-drain: the pin
 * is an output low, or an input (released, pulled up by the board's 4k7).
 */
static void twi_recover(void)
{
    TWCR = 0;                                /* TWI off: PC0/PC1 are plain pins */
    PORTC &= (uint8_t)~(SCL_BIT | SDA_BIT);  /* no pull-up, low when driven */
    DDRC &= (uint8_t)~(SCL_BIT | SDA_BIT);   /* both released */
    for (uint8_t i = 0; i < RECOVERY_CLOCKS && !(PINC & SDA_BIT); ++i) {
        DDRC |= SCL_BIT;
        _delay_us(RECOVERY_HALF_BIT_US);
        DDRC &= (uint8_t)~SCL_BIT;
        _delay_us(RECOVERY_HALF_BIT_US);
    }
    /* STOP: SDA goes low while SCL is low, then rises while SCL is high */
    DDRC |= SCL_BIT;
    _delay_us(RECOVERY_HALF_BIT_US);
    DDRC |= SDA_BIT;
    _delay_us(RECOVERY_HALF_BIT_US);
    DDRC &= (uint8_t)~SCL_BIT;
    _delay_us(RECOVERY_HALF_BIT_US);
    DDRC &= (uint8_t)~SDA_BIT;
    _delay_us(RECOVERY_HALF_BIT_US);
    PORTC |= (uint8_t)(SCL_BIT | SDA_BIT);   /* weak pull-ups back on */
    TWCR = (uint8_t)(1u << TWEN);
}

static void twi_stop(void)
{
    TWCR = (uint8_t)(TWCR_GO | (1u << TWSTO));
    (void)twi_wait_while((uint8_t)(1u << TWSTO), (uint8_t)(1u << TWSTO), TWI_WAIT_COUNTS);
}

/* The other master won: release the bus without a STOP (it is not ours to end). */
static hal_i2c_result_t twi_lost(void)
{
    TWCR = TWCR_GO;
    return HAL_I2C_ARB_LOST;
}

void hal_i2c_init(void)
{
    /* SCL = F_CPU / (16 + 2 * TWBR * prescaler) = 20 MHz / 100 = 200 kHz. */
    TWSR = 0;
    TWBR = (uint8_t)((HAL_F_CPU / HAL_I2C_HZ - 16u) / 2u);
    PORTC |= (uint8_t)(SCL_BIT | SDA_BIT); /* weak pull-ups; the board has 4k7 */
    TWCR = (uint8_t)(1u << TWEN);
}

/* Waits for TWINT (at most `limit`); on a timeout recovers the bus. */
static bool twi_step_done_within(uint8_t limit)
{
    if (twi_wait_while((uint8_t)(1u << TWINT), 0u, limit)) {
        return true;
    }
    twi_recover();
    return false;
}

static bool twi_step_done(void)
{
    return twi_step_done_within(TWI_WAIT_COUNTS);
}

/* START + SLA; returns OK when the slave acknowledged its address. */
static hal_i2c_result_t twi_begin(uint8_t sla, uint8_t ack_status)
{
    TWCR = (uint8_t)(TWCR_GO | (1u << TWSTA));
    /* a START waits for a bus the other master uses: as long as the transfer may last */
    if (!twi_step_done_within(TWI_TRANSFER_COUNTS)) {
        return HAL_I2C_TIMEOUT;
    }
    uint8_t st = TW_STATUS;
    if (st == TW_MT_ARB_LOST) {
        return twi_lost();
    }
    if (st != TW_START && st != TW_REP_START) {
        twi_recover();
        return HAL_I2C_BUS_ERROR;
    }
    TWDR = sla;
    TWCR = TWCR_GO;
    if (!twi_step_done()) {
        return HAL_I2C_TIMEOUT;
    }
    st = TW_STATUS;
    if (st == ack_status) {
        return HAL_I2C_OK;
    }
    if (st == TW_MT_ARB_LOST) { /* same code as TW_MR_ARB_LOST */
        return twi_lost();
    }
    twi_stop();
    return HAL_I2C_NACK;
}

static hal_i2c_result_t twi_write_once(uint8_t addr7, const uint8_t *buf, uint8_t n)
{
    hal_i2c_result_t r = twi_begin((uint8_t)((addr7 << 1) | TW_WRITE), TW_MT_SLA_ACK);
    if (r != HAL_I2C_OK) {
        return r;
    }
    for (uint8_t i = 0; i < n; ++i) {
        TWDR = buf[i];
        TWCR = TWCR_GO;
        if (!twi_step_done()) {
            return HAL_I2C_TIMEOUT;
        }
        uint8_t st = TW_STATUS;
        if (st == TW_MT_ARB_LOST) {
            return twi_lost();
        }
        if (st != TW_MT_DATA_ACK) {
            twi_stop();
            return HAL_I2C_NACK;
        }
    }
    twi_stop();
    return HAL_I2C_OK;
}

static hal_i2c_result_t twi_read_once(uint8_t addr7, uint8_t *buf, uint8_t n)
{
    hal_i2c_result_t r = twi_begin((uint8_t)((addr7 << 1) | TW_READ), TW_MR_SLA_ACK);
    if (r != HAL_I2C_OK) {
        return r;
    }
    for (uint8_t i = 0; i < n; ++i) {
        bool last = (uint8_t)(i + 1u) == n;
        TWCR = last ? TWCR_GO : (uint8_t)(TWCR_GO | (1u << TWEA)); /* NACK ends the read */
        if (!twi_step_done()) {
            return HAL_I2C_TIMEOUT;
        }
        uint8_t st = TW_STATUS;
        if (st == TW_MR_ARB_LOST) {
            return twi_lost();
        }
        if (st != (last ? TW_MR_DATA_NACK : TW_MR_DATA_ACK)) {
            twi_stop();
            return HAL_I2C_BUS_ERROR;
        }
        buf[i] = TWDR;
    }
    twi_stop();
    return HAL_I2C_OK;
}

/*
 * Both boards are masters on the BL-Ctrl bus and both do their four transfers back to
 * back: when their bursts overlap, each STOP starts a new arbitration, which the lower
 * address wins. A transfer that lost is tried again (its START waits for the winner's
 * STOP) while its time lasts: the other board's burst is over within it.
 */
hal_i2c_result_t hal_i2c_write(uint8_t addr7, const uint8_t *buf, uint8_t n)
{
    hal_i2c_result_t r;
    twi_budget = TWI_TRANSFER_COUNTS;
    do {
        r = twi_write_once(addr7, buf, n);
    } while (r == HAL_I2C_ARB_LOST && twi_budget > 0u);
    return r;
}

hal_i2c_result_t hal_i2c_read(uint8_t addr7, uint8_t *buf, uint8_t n)
{
    hal_i2c_result_t r;
    twi_budget = TWI_TRANSFER_COUNTS;
    do {
        r = twi_read_once(addr7, buf, n);
    } while (r == HAL_I2C_ARB_LOST && twi_budget > 0u);
    return r;
}
