/*
 * Hardware abstraction of the two holocopter AVR boards (ATmega1284P, 20 MHz).
 *
 * Everything above this line is plain C and runs on the host: board logic
 * (uc_logic, imu_logic) is fed by these calls, never touches a register.
 * hal_avr.c implements it on the chip, hal_host.c with fakes that the host
 * tests drive (hal_host.h).
 */
#ifndef HOLOFC_HAL_H
#define HOLOFC_HAL_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define HAL_F_CPU 20000000UL
#define HAL_UART_BAUD 250000UL /* docs/protocol.md: UBRR = 4, U2X off: exact at 20 MHz */
#define HAL_UART_UBRR (HAL_F_CPU / (16UL * HAL_UART_BAUD) - 1UL)
#define HAL_UART_RX_SIZE 256u  /* power of two: u8 indices wrap by themselves */
#define HAL_UART_TX_SIZE 256u
#define HAL_I2C_HZ 200000UL    /* the MikroKopter FlightCtrl drives the BL-Ctrl bus at 200 kHz */
#define HAL_ADC_CHANNELS 7u    /* ADC0..3 servo potentiometers, ADC4..6 gyro X Y Z */
#define HAL_SERVO_CHANNELS 4u
#define HAL_SERVO_PERIOD_US 18182u /* 55 Hz servo frame (paper Sect. IV-B, V-B3) */

/* ---- boot, reset cause, watchdog ---- */
void hal_init(void);              /* clocks, pins, tick timer; enables interrupts */
uint8_t hal_reset_cause(void);    /* MCUSR bits 0..3 (PORF EXTRF BORF WDRF) captured at boot */
void hal_wdt_enable(void);        /* HAL_WDT_TIMEOUT_MS */
void hal_wdt_kick(void);
#define HAL_WDT_TIMEOUT_MS 30u

/*
 * Sleeps until the next interrupt (idle mode: the timers, UART, TWI and ADC run on)
 * unless a received byte waits. The main loop calls it after each iteration: every
 * interrupt that can give it work (a byte, the 0.8 ms tick) wakes it, so it reacts as
 * fast as when it polled, and the CPU (and simavr, which skips a sleeping core ahead)
 * idles meanwhile.
 */
void hal_idle(void);

/* ---- time: 1 ms resolution, wraps after 49.7 days (callers use unsigned differences) ---- */
uint32_t hal_millis(void);

/* ---- UART0 to the onboard computer, 8N1, interrupt-driven ring buffers ---- */
void hal_uart_init(void);
size_t hal_uart_read(uint8_t *buf, size_t max);       /* non-blocking, returns bytes read */
/* Queues all n bytes or none (a frame is never cut); false if the TX ring lacks room. */
bool hal_uart_write(const uint8_t *buf, size_t n);
uint16_t hal_uart_rx_dropped(void);                   /* RX ring full or hardware overrun */

/*
 * ---- TWI master (BL-Ctrl bus), blocking; every wait bounded in time ----
 * One transfer, all its attempts, takes at most HAL_I2C_TRANSFER_US plus a bus
 * recovery (~0.1 ms): four per main-loop iteration stay far inside HAL_WDT_TIMEOUT_MS.
 */
#define HAL_I2C_WAIT_US 200u     /* one byte's wait: 45 us at 200 kHz, room for stretching */
#define HAL_I2C_TRANSFER_US 750u /* one transfer, retries after lost arbitration included;
                                  * a START may wait this long: the other master's whole
                                  * transfer, clock stretching included */
typedef enum {
    HAL_I2C_OK = 0,
    HAL_I2C_NACK,     /* address or data not acknowledged */
    HAL_I2C_ARB_LOST, /* the other board kept winning the bus (both boards are masters) */
    HAL_I2C_TIMEOUT,  /* TWINT never came: bus stuck; recovered (9 SCL clocks, STOP) */
    HAL_I2C_BUS_ERROR /* illegal START/STOP seen: recovered as for a timeout */
} hal_i2c_result_t;
void hal_i2c_init(void);
hal_i2c_result_t hal_i2c_write(uint8_t addr7, const uint8_t *buf, uint8_t n);
hal_i2c_result_t hal_i2c_read(uint8_t addr7, uint8_t *buf, uint8_t n);

/* ---- ADC: free-running interrupt-driven sweeps over HAL_ADC_CHANNELS ---- */
#define HAL_ADC_MAX_SWEEPS 64u /* sweeps counted between two takes: more is an overrun (~37 ms) */
/*
 * The take's codes are the mean of the latest HAL_ADC_WINDOW_SWEEPS complete sweeps
 * (0.58 ms each), not of all the sweeps since the previous take: the 4 ms mean cost
 * the IMU frame 2 ms of age (issue 20). Measured in simavr (lockstep eight, truth mean
 * |e_P|): the 4 ms mean 4.10 mm, the latest two sweeps 2.93 mm, the latest one 2.79 mm
 * (the gyros' 40 Hz output filter is their anti-aliasing).
 */
#define HAL_ADC_WINDOW_SWEEPS 1u
void hal_adc_init(void);       /* AVCC reference, ADC clock 156 kHz, starts sweeping */
/*
 * Mean (rounded) of each channel over the latest HAL_ADC_WINDOW_SWEEPS complete sweeps
 * (fewer right after boot); returns the number of sweeps completed since the previous
 * take: 0 = none (codes untouched), HAL_ADC_MAX_SWEEPS = that many or more (the loop
 * was late).
 */
uint8_t hal_adc_take(uint16_t codes[HAL_ADC_CHANNELS]);

/* ---- servo PWM: Timer1 (OC1A, OC1B) and Timer3 (OC3A, OC3B), 0.4 us resolution ---- */
void hal_servo_init(void);
/* Pulse width in units of 0.1 us (10000 = 1 ms); 0 turns the output off (pin low). */
void hal_servo_set(uint8_t channel, uint16_t pulse_tenth_us);

/*
 * ---- uC board only: the RC kill input and the pack voltage ----
 * Kill: PB0, input with the pull-up on. The RC receiver's kill channel (a switch channel
 * through an opto-coupler or a relay module, open collector) pulls it low to kill; an
 * open wire reads "not killed" (the kill is as good as its wiring: docs/operations.md).
 * Pack voltage: ADC7 (PA7) behind the divider of uc_logic.h, free-running conversions
 * (83 us each at the 156 kHz ADC clock), interrupt-driven, summed.
 */
#define HAL_VBAT_ADC_CHANNEL 7u
#define HAL_VBAT_MAX_SAMPLES 64u /* 64 * 1023 fits the u16 sum; ~5 ms of conversions */
void hal_kill_init(void);
bool hal_kill_asserted(void);   /* PB0 reads low */
void hal_vbat_init(void);
/* Mean (rounded) code of the conversions since the previous take into *code; returns
 * their number (0: none, *code untouched). */
uint8_t hal_vbat_take(uint16_t *code);

#endif /* HOLOFC_HAL_H */
