/* ATmega1284P HAL: ADC0..6, free-running interrupt-driven sweeps (hal.h). */
#include "../hal.h"

#include <avr/interrupt.h>
#include <avr/io.h>

/*
 * ADC clock 20 MHz / 128 = 156 kHz (inside the 50..200 kHz of full 10-bit
 * accuracy); 13 ADC clocks per conversion = 83 us, a 7-channel sweep 582 us
 * (the gyros ADC4..6 last). A take returns the mean of the latest
 * HAL_ADC_WINDOW_SWEEPS complete sweeps: the 4 ms boxcar over all the sweeps of a
 * period it replaces was 2 ms of mean age in front of the frame (issue 20; the
 * gyros' own 40 Hz filter is the anti-aliasing).
 */
#define ADMUX_REF ((uint8_t)(1u << REFS0)) /* AVCC (5 V) with a capacitor at AREF */
typedef char window_fits[HAL_ADC_WINDOW_SWEEPS >= 1u && HAL_ADC_WINDOW_SWEEPS <= 8u ? 1 : -1];

static uint16_t sweep[HAL_ADC_CHANNELS];           /* the sweep in progress (ISR only) */
/* the latest complete sweeps, a ring written by the ISR; `head` is the next slot */
static volatile uint16_t recent[HAL_ADC_WINDOW_SWEEPS][HAL_ADC_CHANNELS];
static volatile uint8_t head;
static volatile uint8_t filled;                    /* slots holding a sweep */
static volatile uint8_t sweeps;                    /* completed since the last take */
static uint8_t channel;

ISR(ADC_vect)
{
    sweep[channel] = ADC;
    if (++channel == HAL_ADC_CHANNELS) {
        channel = 0;
        /* Only whole sweeps reach the ring: a take between two channels of
         * one sweep must not see half of it. */
        uint8_t h = head;
        for (uint8_t i = 0; i < HAL_ADC_CHANNELS; ++i) {
            recent[h][i] = sweep[i];
        }
        head = (uint8_t)(h + 1u == HAL_ADC_WINDOW_SWEEPS ? 0u : h + 1u);
        if (filled < HAL_ADC_WINDOW_SWEEPS) {
            filled++;
        }
        if (sweeps < HAL_ADC_MAX_SWEEPS) {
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
    uint8_t n, m;
    cli();
    n = sweeps;
    m = filled;
    for (uint8_t i = 0; i < HAL_ADC_CHANNELS; ++i) {
        uint16_t acc = 0; /* <= 8 * 1023: 16 bits */
        for (uint8_t k = 0; k < m; ++k) {
            acc = (uint16_t)(acc + recent[k][i]);
        }
        s[i] = acc;
    }
    sweeps = 0;
    sei();
    if (n == 0 || m == 0) {
        return 0;
    }
    /* one or two sweeps: a copy or a shift, not a 16-bit division per channel (~200
     * cycles each, in front of every frame) */
    for (uint8_t i = 0; i < HAL_ADC_CHANNELS; ++i) {
        if (m == 1u) {
            codes[i] = s[i];
        } else if (m == 2u) {
            codes[i] = (uint16_t)((uint16_t)(s[i] + 1u) >> 1);
        } else {
            codes[i] = (uint16_t)((uint16_t)(s[i] + m / 2u) / m);
        }
    }
    return n;
}
