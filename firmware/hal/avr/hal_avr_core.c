/* ATmega1284P HAL: boot, reset cause, watchdog, 1 ms tick (hal.h). */
#include "../hal.h"
#include "hal_avr.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#if F_CPU != 20000000UL
#error "the timer and UART constants below assume F_CPU = 20 MHz"
#endif

/*
 * MCUSR survives the reset that set it; read and clear it before anything
 * else, and stop the watchdog: after a watchdog reset WDRF keeps the WDT
 * running at its shortest period and would reset us again during C start-up.
 */
static uint8_t mcusr_at_boot __attribute__((section(".noinit")));
void hal_capture_mcusr(void) __attribute__((naked, used, section(".init3")));
void hal_capture_mcusr(void)
{
    mcusr_at_boot = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

uint8_t hal_reset_cause(void)
{
    return (uint8_t)(mcusr_at_boot & 0x0Fu); /* PORF EXTRF BORF WDRF; JTAG is fused off */
}

/*
 * Tick: Timer0 CTC, 20 MHz / 64 / 250 = 1250 Hz (0.8 ms); 20 MHz has no
 * 8-bit divisor for exactly 1 kHz, so each tick adds 4/5 ms: +1 ms on 4 of
 * every 5 ticks. Jitter <= 0.8 ms, no drift.
 */
static volatile uint32_t ms_now;
static uint8_t ms_frac;

ISR(TIMER0_COMPA_vect)
{
    ms_frac = (uint8_t)(ms_frac + 4u);
    if (ms_frac >= 5u) {
        ms_frac = (uint8_t)(ms_frac - 5u);
        ms_now++;
    }
}

uint32_t hal_millis(void)
{
    uint32_t t;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE)
    {
        t = ms_now;
    }
    return t;
}

void hal_init(void)
{
    cli();
    TCCR0A = (uint8_t)(1u << WGM01);                 /* CTC, TOP = OCR0A */
    TCCR0B = (uint8_t)((1u << CS01) | (1u << CS00)); /* clk / 64 */
    OCR0A = HAL_AVR_TICK_TOP; /* after the mode (simavr checks the mode on OCR writes) */
    TCNT0 = 0;
    TIMSK0 = (uint8_t)(1u << OCIE0A);
    sei();
}

uint8_t hal_avr_tick_count(void)
{
    return TCNT0;
}

uint8_t hal_avr_tick_elapsed(uint8_t start)
{
    uint8_t now = TCNT0;
    uint16_t d = (uint16_t)((uint16_t)now + (HAL_AVR_TICK_TOP + 1u) - start);
    return (uint8_t)(d > HAL_AVR_TICK_TOP ? d - (HAL_AVR_TICK_TOP + 1u) : d);
}

void hal_idle(void)
{
    set_sleep_mode(SLEEP_MODE_IDLE);
    cli();
    if (!hal_avr_uart_rx_pending()) {
        sleep_enable();
        sei(); /* the instruction after SEI runs before any interrupt: no wake-up is lost */
        sleep_cpu();
        sleep_disable();
    }
    sei();
}

void hal_wdt_enable(void)
{
    wdt_enable(WDTO_30MS); /* keep in step with HAL_WDT_TIMEOUT_MS */
}

void hal_wdt_kick(void)
{
    wdt_reset();
}
