/* ATmega1284P HAL, uC board only: the RC kill input (PB0) and the pack voltage (ADC7). */
#include "../hal.h"

#include <avr/interrupt.h>
#include <avr/io.h>

/*
 * One channel, converted back to back from the ISR (13 ADC clocks at 156 kHz = 83 us):
 * ~12 conversions a 1 ms main-loop iteration, summed until taken. The uC board's other
 * ADC pins are unused; the IMU board's sweep (hal_avr_adc.c) is not linked here.
 */
#define ADMUX_VBAT ((uint8_t)((1u << REFS0) | HAL_VBAT_ADC_CHANNEL)) /* AVCC reference */
typedef char vbat_sum_fits_u16[HAL_VBAT_MAX_SAMPLES * 1023UL + HAL_VBAT_MAX_SAMPLES / 2u <=
                                       0xFFFFu
                                   ? 1
                                   : -1];

static volatile uint16_t vbat_sum;
static volatile uint8_t vbat_n;

ISR(ADC_vect)
{
    if (vbat_n < HAL_VBAT_MAX_SAMPLES) {
        vbat_sum = (uint16_t)(vbat_sum + ADC);
        vbat_n++;
    }
    ADCSRA |= (uint8_t)(1u << ADSC);
}

void hal_vbat_init(void)
{
    DIDR0 = (uint8_t)(1u << HAL_VBAT_ADC_CHANNEL); /* no digital input buffer on ADC7 */
    ADMUX = ADMUX_VBAT;
    ADCSRA = (uint8_t)((1u << ADEN) | (1u << ADIE) | (1u << ADPS2) | (1u << ADPS1) |
                       (1u << ADPS0) | (1u << ADSC));
}

uint8_t hal_vbat_take(uint16_t *code)
{
    uint16_t s;
    uint8_t n;
    cli();
    s = vbat_sum;
    n = vbat_n;
    vbat_sum = 0;
    vbat_n = 0;
    sei();
    if (n > 0) {
        *code = (uint16_t)((uint16_t)(s + n / 2u) / n);
    }
    return n;
}

void hal_kill_init(void)
{
    DDRB &= (uint8_t)~(1u << PB0); /* input */
    PORTB |= (uint8_t)(1u << PB0); /* pull-up: an open wire reads high, "not killed" */
}

bool hal_kill_asserted(void)
{
    return (PINB & (1u << PB0)) == 0u;
}
