/* Internals shared by the ATmega1284P HAL files (not part of hal.h). */
#ifndef HOLOFC_HAL_AVR_H
#define HOLOFC_HAL_AVR_H

#include <stdbool.h>
#include <stdint.h>

/*
 * Timer0 runs the 1250 Hz tick in CTC mode: 20 MHz / 64 = 3.2 us per count, counts
 * 0..HAL_AVR_TICK_TOP. Bounded busy-waits (I2C) measure time on it: the elapsed
 * count between two reads is exact below one tick period (0.8 ms).
 */
#define HAL_AVR_TICK_TOP 249u
#define HAL_AVR_TICK_NS_PER_COUNT 3200u
uint8_t hal_avr_tick_count(void);
/* Counts of 3.2 us from `start` (a hal_avr_tick_count() value) to now, < 250. */
uint8_t hal_avr_tick_elapsed(uint8_t start);
/* A received byte waits in the UART ring (call with interrupts off for a stable answer). */
bool hal_avr_uart_rx_pending(void);

#endif /* HOLOFC_HAL_AVR_H */
