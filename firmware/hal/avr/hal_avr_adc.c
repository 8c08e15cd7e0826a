/* ATmega1284P HAL: ADC0..6, free-running interrupt-driven sweeps (hal.h). */
#include "../hal.h"

#include <avr/interrupt.h>
#include <avr/io.h>

/*
 * ADC clock 20 MHz / 128 = 156 kHz (inside the 50..200 kHz of full 10-bit
 * accuracy); 13 ADC clocks per conversion = 83 us, a 7-channel sweep 582 us:
 * about 6.9 sweeps per 4 ms period, averaged. The average is a 4 ms boxcar
 * in front of the 250 Hz sampling (anti-aliasing for the gyros, at 2 ms of
 * mean delay).
 */
#define ADMUX_REF ((uint8_t)(1u << REFS0)) /* AVCC (5 V) with a capacitor at AREF */
typedef char sums_fit_u16[HAL_ADC_MAX_SWEEPS * 1023UL + HAL_ADC_MAX_SWEEPS / 2u <= 0xFFFFu ? 1 : -1];

static uint16_t sweep[HAL_ADC_CHANNELS];           /* the sweep in progress (ISR only) */
static volatile uint16_t sums[HAL_ADC_CHANNELS];  /* completed sweeps since the last take */
static volatile uint8_t sweeps;
static uint8_t channel;

ISR(ADC_vect)
{
    sweep[channel] = ADC;
    if (++channel == HAL_ADC_CHANNELS) {
        channel = 0;
        /* Only whole sweeps reach the sums: a take between two channels of
         * one sweep must not see half of it. */
        if (sweeps < HAL_ADC_MAX_SWEEPS) {
            for (uint8_t i = 0; i < HAL_ADC_CHANNELS; ++i) {
                sums[i] = (uint16_t)(sums[i] + sweep[i]);
            }
            sweeps++;
        }
    }
    ADMUX = (uint8_t)(ADMUX_REF | channel);
    ADCSRA |= (uint8_t)(1u << ADSC);
}

void hal_adc_init(void)
{
    DIDR0 = (uint8_t)((1u << HAL_ADC_CHANNELS) - 1u); /* no digital input buffers on ADC0..6 */
    channel = 0;
    ADMUX = ADMUX_REF;
    ADCSRA = (uint8_t)((1u << ADEN) | (1u << ADIE) | (1u << ADPS2) | (1u << ADPS1) |
                       (1u << ADPS0) | (1u << ADSC));
}

uint8_t hal_adc_take(uint16_t codes[HAL_ADC_CHANNELS])
{
    uint16_t s[HAL_ADC_CHANNELS];
    uint8_t n;
    cli();
    n = sweeps;
    for (uint8_t i = 0; i < HAL_ADC_CHANNELS; ++i) {
        s[i] = sums[i];
        sums[i] = 0;
    }
    sweeps = 0;
    sei();
    if (n == 0) {
        return 0;
    }
    /* 16-bit: the sums stay below 64 * 1023 + 32; a 32-bit division per channel took
     * ~650 cycles, 0.23 ms of the IMU frame's latency for the seven */
    for (uint8_t i = 0; i < HAL_ADC_CHANNELS; ++i) {
        codes[i] = (uint16_t)((uint16_t)(s[i] + n / 2u) / n);
    }
    return n;
}
