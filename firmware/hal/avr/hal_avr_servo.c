/* ATmega1284P HAL: four servo PWM outputs on the two 16-bit timers (hal.h). */
#include "../hal.h"

#include <avr/io.h>

/*
 * Timer1 and Timer3, fast PWM mode 14 (TOP = ICR), clk / 8 = 2.5 MHz:
 * 0.4 us per count, TOP + 1 = 45454 counts = 18.18 ms (55 Hz).
 *   servo 0: OC1A PD5   servo 1: OC1B PD4   servo 2: OC3A PB6   servo 3: OC3B PB7
 * OCRnx is double-buffered in this mode (updated at BOTTOM): no runt pulses.
 */
#define SERVO_TOP 45453u
typedef char servo_period_matches[((SERVO_TOP + 1UL) * 4UL + 5UL) / 10UL == HAL_SERVO_PERIOD_US ? 1 : -1];

void hal_servo_init(void)
{
    PORTD &= (uint8_t)~((1u << PD4) | (1u << PD5)); /* outputs low while disconnected */
    PORTB &= (uint8_t)~((1u << PB6) | (1u << PB7));
    DDRD |= (uint8_t)((1u << PD4) | (1u << PD5));
    DDRB |= (uint8_t)((1u << PB6) | (1u << PB7));
    ICR1 = SERVO_TOP;
    TCCR1A = (uint8_t)(1u << WGM11);
    TCCR1B = (uint8_t)((1u << WGM13) | (1u << WGM12) | (1u << CS11));
    ICR3 = SERVO_TOP;
    TCCR3A = (uint8_t)(1u << WGM31);
    TCCR3B = (uint8_t)((1u << WGM33) | (1u << WGM32) | (1u << CS31));
}

void hal_servo_set(uint8_t channel, uint16_t pulse_tenth_us)
{
    /* High for OCR + 1 counts of 0.4 us, rounded to the nearest count. */
    uint16_t ocr = pulse_tenth_us >= 4u ? (uint16_t)((pulse_tenth_us + 2u) / 4u - 1u) : 0u;
    bool on = pulse_tenth_us != 0u;
    switch (channel) {
    case 0:
        OCR1A = ocr;
        TCCR1A = on ? (uint8_t)(TCCR1A | (1u << COM1A1)) : (uint8_t)(TCCR1A & ~(1u << COM1A1));
        break;
    case 1:
        OCR1B = ocr;
        TCCR1A = on ? (uint8_t)(TCCR1A | (1u << COM1B1)) : (uint8_t)(TCCR1A & ~(1u << COM1B1));
        break;
    case 2:
        OCR3A = ocr;
        TCCR3A = on ? (uint8_t)(TCCR3A | (1u << COM3A1)) : (uint8_t)(TCCR3A & ~(1u << COM3A1));
        break;
    case 3:
        OCR3B = ocr;
        TCCR3A = on ? (uint8_t)(TCCR3A | (1u << COM3B1)) : (uint8_t)(TCCR3A & ~(1u << COM3B1));
        break;
    default:
        break;
    }
}
