/*
 * Firmware in the loop: both boards' AVR ELFs, unchanged, in simavr, on one cycle
 * clock, with the parts of the vehicle around them modelled (cosim.c):
 *
 *   - one I2C bus shared by both boards' TWI masters (arbitration, a bus busy until
 *     STOP, bit timing from TWBR) with the four BL-Ctrls as slaves: the uC board's
 *     writes are the setpoints, the IMU board's reads return the speeds the caller
 *     sets; faults: NACK, clock stretching, SDA held low (released after k SCL
 *     clocks, or never), seen by the firmware's GPIO bus recovery;
 *   - each board's USART0 to the host, bytes timed on the wire at the host's baud
 *     (10 bits a byte, 8N1);
 *   - the IMU board's ADC inputs (millivolts; the caller converts the plant);
 *   - the uC board's RC kill input (PB0) and pack voltage (ADC7);
 *   - resets (power-on at a given time, external, watchdog) and a main-loop hang.
 *
 * Time is global: cycles of the 20 MHz clock since t = 0 (50 ns each). The caller
 * steps it with cosim_advance(t_ns); inputs given between two calls act from the
 * time of the first one. Outputs are queues the caller drains.
 * The Python side is holofc/sim/world/fw_boards.py (ctypes); keep the two in step.
 */
#ifndef HOLOFC_COSIM_H
#define HOLOFC_COSIM_H

#include <stddef.h>
#include <stdint.h>

#define COSIM_UC 0
#define COSIM_IMU 1
#define COSIM_BOARDS 2
#define COSIM_BLCTRLS 4
#define COSIM_HZ 20000000u

typedef struct cosim cosim_t;

typedef struct {
    uint64_t t_ns; /* the byte's stop bit has gone out (board -> host) */
    uint8_t byte;
} cosim_byte_t;

typedef struct {
    uint64_t t_ns;  /* the data byte was acknowledged by the BL-Ctrl */
    uint8_t board;  /* the master that wrote it */
    uint8_t motor;  /* BL-Ctrl 0..3 */
    uint8_t code;   /* speed setpoint */
} cosim_setpoint_t;

typedef struct {
    uint64_t t_ns;
    uint8_t board;
    uint8_t mcusr; /* PORF 1, EXTRF 2, BORF 4, WDRF 8 */
} cosim_reset_t;

typedef struct {
    uint64_t t_ns;        /* the uC board's last write of the change (OCR, TCCR) */
    uint32_t pulse_ns[4]; /* the four pulse widths from then on, 0 = output off */
} cosim_servo_t;

/* power_on_ns[b]: when board b leaves reset (0: at t = 0). host_baud: both links. */
cosim_t *cosim_new(const char *uc_elf, const char *imu_elf, const uint64_t power_on_ns[2],
                   uint32_t host_baud, char *err, size_t errlen);
void cosim_free(cosim_t *c);

/* Runs both boards to t_ns (>= the last call's). 0, or -1 - board if a core crashed. */
int cosim_advance(cosim_t *c, uint64_t t_ns);
uint64_t cosim_now_ns(const cosim_t *c);

/* ---- inputs ---- */
/* Host -> board bytes, on the wire back to back from max(now, the line's last byte). */
void cosim_uart_send(cosim_t *c, int board, const uint8_t *data, size_t n);
void cosim_set_adc_mv(cosim_t *c, int channel, uint32_t mv);  /* IMU board ADC0..7 */
void cosim_set_blctrl_speed(cosim_t *c, int motor, uint8_t code); /* what a read returns */
/* nack: the BL-Ctrl does not answer; stretch_ns per byte; hold_sda_clocks: -1 no,
 * 0 holds SDA low for ever, k > 0 lets go after k SCL clocks (from the next idle bus). */
void cosim_set_blctrl_fault(cosim_t *c, int motor, int nack, uint32_t stretch_ns,
                            int hold_sda_clocks);
/* The uC board's own inputs: the RC kill input (PB0; asserted = pulled low, released =
 * its pull-up, the default) and the pack voltage on ADC7 behind the 47 k / 10 k divider
 * (pack millivolts; 16000 until the caller says otherwise). Both act from now on and
 * are held across the board's resets. */
void cosim_set_uc_kill(cosim_t *c, int asserted);
void cosim_set_uc_vbat_mv(cosim_t *c, uint32_t pack_mv);
void cosim_reset(cosim_t *c, int board); /* RESET pin: EXTRF */
void cosim_hang(cosim_t *c, int board);  /* the main loop stops where it is (rjmp .-2) */

/* ---- outputs ---- */
size_t cosim_take_uart(cosim_t *c, int board, cosim_byte_t *out, size_t cap);
size_t cosim_take_setpoints(cosim_t *c, cosim_setpoint_t *out, size_t cap);
size_t cosim_take_resets(cosim_t *c, cosim_reset_t *out, size_t cap);
/* Changes of the uC board's servo pulse widths, dated by the firmware's register writes
 * (the writes of one update, < 20 us apart, are one change). A change is reported once
 * the registers have been still for 20 us of the board's running time. */
size_t cosim_take_servos(cosim_t *c, cosim_servo_t *out, size_t cap);
/* Servo pulse widths of the uC board from its compare registers, 0 = output off. */
void cosim_servo_pulse_ns(const cosim_t *c, uint32_t pulse_ns[4], uint32_t *period_ns);

/* ---- measurements ---- */
/* Counters of a board (names: cosim_stat_name(i), i < cosim_stat_count()). */
size_t cosim_stat_count(void);
const char *cosim_stat_name(size_t i);
void cosim_stats(const cosim_t *c, int board, uint64_t *out);
/* Cycles spent in a function of the board's ELF per call, entry to return (interrupts
 * that hit it included). Returns a slot >= 0, or -1 if the symbol is not in the ELF. */
int cosim_profile(cosim_t *c, int board, const char *symbol);
void cosim_profile_get(const cosim_t *c, int board, int slot, uint64_t *calls,
                       uint64_t *cycles, uint64_t *max_cycles);

#endif /* HOLOFC_COSIM_H */
