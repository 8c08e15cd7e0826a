/*
 * The boards' logic (uc_logic.c, imu_logic.c, protocol.c: the files the AVRs run) as
 * a host library for the emulated boards of holofc/sim/world/emu_boards.py (ctypes). The
 * states are opaque byte blobs on the Python side; these functions are the only
 * view into them, so no struct layout is written twice.
 */
#include <string.h>

#include "../common/protocol.h"
#include "../imu_board/imu_logic.h"
#include "../uc_board/uc_logic.h"

/* Everything exported here has a prototype for -Wmissing-prototypes. */
size_t uc_py_size(void);
void uc_py_init(uc_state_t *s, uint8_t reset_cause, uint32_t now_ms, uint32_t cmd_timeout_ms);
size_t uc_py_step(uc_state_t *s, uint32_t now_ms, const uint8_t *rx, size_t n, uint8_t *flags,
                  uint8_t motor_code[4], uint16_t alpha_code[4], uint8_t *tx, size_t tx_cap,
                  size_t *tx_len);
size_t uc_py_view(const uc_state_t *s, uint32_t *out, size_t cap);
void uc_py_inputs(uc_state_t *s, int kill_asserted, uint16_t vbat_code, uint16_t samples);
size_t uc_py_inputs_view(const uc_state_t *s, uint32_t *out, size_t cap);
uint16_t uc_py_vbat_mv(uint16_t code);
size_t imu_py_size(void);
void imu_py_init(imu_state_t *s, uint8_t reset_cause, uint32_t now_ms);
int imu_py_tick_due(imu_state_t *s, uint32_t now_ms);
size_t imu_py_frames(imu_state_t *s, uint32_t now_ms, const uint16_t alpha_code[4],
                     const uint8_t spin_code[4], const uint16_t gyro_code[3], uint8_t *tx,
                     size_t cap);
size_t imu_py_view(const imu_state_t *s, uint32_t *out, size_t cap);
size_t uc_py_tx_max(void);

#define UC_PY_WROTE_MOTORS 1u
#define UC_PY_TILT 2u

size_t uc_py_size(void)
{
    return sizeof(uc_state_t);
}

size_t uc_py_tx_max(void)
{
    return UC_TX_MAX;
}

void uc_py_init(uc_state_t *s, uint8_t reset_cause, uint32_t now_ms, uint32_t cmd_timeout_ms)
{
    uc_init(s, reset_cause, now_ms);
    s->cmd_timeout_ms = cmd_timeout_ms;
}

/*
 * All of rx at one now_ms, UC_RX_CHUNK bytes per uc_step as the board's main loop
 * takes them, the outputs merged: flags (motors written, a TILT_CMD seen), the last
 * motor and tilt codes, the UC_STATUS frames in order. Stops early (returns the bytes
 * consumed) when tx has no room left for a worst step.
 */
size_t uc_py_step(uc_state_t *s, uint32_t now_ms, const uint8_t *rx, size_t n, uint8_t *flags,
                  uint8_t motor_code[4], uint16_t alpha_code[4], uint8_t *tx, size_t tx_cap,
                  size_t *tx_len)
{
    size_t off = 0;
    *flags = 0;
    *tx_len = 0;
    do {
        if (tx_cap - *tx_len < UC_TX_MAX) {
            break;
        }
        uc_out_t out;
        off += uc_step(s, now_ms, rx + off, n - off, &out);
        if (out.write_motors) {
            *flags |= UC_PY_WROTE_MOTORS;
        }
        if (out.servo_changed) {
            *flags |= UC_PY_TILT;
            memcpy(alpha_code, out.alpha_code, sizeof out.alpha_code);
        }
        memcpy(motor_code, out.motor_code, sizeof out.motor_code);
        memcpy(tx + *tx_len, out.tx, out.tx_len);
        *tx_len += out.tx_len;
    } while (off < n);
    return off;
}

/* state, reset_cause, timeouts, last_rx_seq, state_changes, tx_frames, last_cmd_ms,
 * i2c_errors, spin_code[4], the decoder's counters (protocol.h order), its
 * have_last_seq, last_seq, buffered bytes: 26 values. */
size_t uc_py_view(const uc_state_t *s, uint32_t *out, size_t cap)
{
    uint32_t v[26];
    size_t k = 0;
    v[k++] = s->state;
    v[k++] = s->reset_cause;
    v[k++] = s->timeouts;
    v[k++] = s->last_rx_seq;
    v[k++] = s->state_changes;
    v[k++] = s->tx_frames;
    v[k++] = s->last_cmd_ms;
    v[k++] = s->i2c_errors;
    for (unsigned i = 0; i < UC_MOTORS; ++i) {
        v[k++] = s->spin_code[i];
    }
    for (unsigned i = 0; i < PROTO_COUNTER_COUNT; ++i) {
        v[k++] = proto_counter_get(&s->dec.c, i);
    }
    v[k++] = s->dec.have_last_seq;
    v[k++] = s->dec.last_seq;
    v[k++] = (uint32_t)(s->dec.len - s->dec.shared);
    size_t n = k < cap ? k : cap;
    memcpy(out, v, n * sizeof v[0]);
    return k;
}

/* The RC kill input's level and `samples` pack-voltage conversions of mean code
 * vbat_code (0 samples: none), as the app notes them before a step. */
void uc_py_inputs(uc_state_t *s, int kill_asserted, uint16_t vbat_code, uint16_t samples)
{
    uc_note_kill_input(s, kill_asserted != 0);
    uc_note_vbat(s, vbat_code, samples);
}

/* kill_in, rc_kill, kills, arm_refused, vbat_mv: 5 values (uc_py_view's 26 are fixed
 * by the compiled Boards). */
size_t uc_py_inputs_view(const uc_state_t *s, uint32_t *out, size_t cap)
{
    uint32_t v[5] = {s->kill_in, s->rc_kill, s->kills, s->arm_refused, s->vbat_mv};
    size_t n = 5 < cap ? 5 : cap;
    memcpy(out, v, n * sizeof v[0]);
    return 5;
}

uint16_t uc_py_vbat_mv(uint16_t code)
{
    return uc_vbat_mv(code);
}

size_t imu_py_size(void)
{
    return sizeof(imu_state_t);
}

void imu_py_init(imu_state_t *s, uint8_t reset_cause, uint32_t now_ms)
{
    imu_init(s, reset_cause, now_ms);
}

int imu_py_tick_due(imu_state_t *s, uint32_t now_ms)
{
    return imu_tick_due(s, now_ms);
}

/*
 * This tick's frames from sensor codes: the potentiometers as ADC codes (the default
 * calibration maps them 1:1 to alpha codes), the gyros as ADC codes, every BL-Ctrl
 * answering, a fresh set of ADC sweeps (no overrun).
 */
size_t imu_py_frames(imu_state_t *s, uint32_t now_ms, const uint16_t alpha_code[4],
                     const uint8_t spin_code[4], const uint16_t gyro_code[3], uint8_t *tx,
                     size_t cap)
{
    imu_inputs_t in;
    memset(&in, 0, sizeof in);
    in.adc_sweeps = 7; /* 4 ms of 582 us sweeps */
    for (unsigned i = 0; i < IMU_SERVOS; ++i) {
        in.adc[i] = alpha_code[i];
        in.spin_code[i] = spin_code[i];
    }
    for (unsigned k = 0; k < IMU_GYROS; ++k) {
        in.adc[IMU_SERVOS + k] = gyro_code[k];
    }
    in.spin_ok_mask = (uint8_t)((1u << IMU_SERVOS) - 1u);
    return imu_tick(s, now_ms, &in, tx, cap);
}

/* reset_cause, boot_ms, late_ticks, frames_sent (u16), i2c_errors, adc_overruns. */
size_t imu_py_view(const imu_state_t *s, uint32_t *out, size_t cap)
{
    uint32_t v[6] = {s->reset_cause, s->boot_ms,    s->late_ticks,
                     s->frames_sent, s->i2c_errors, s->adc_overruns};
    size_t n = 6 < cap ? 6 : cap;
    memcpy(out, v, n * sizeof v[0]);
    return 6;
}
