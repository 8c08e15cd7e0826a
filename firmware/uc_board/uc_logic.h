/*
 * uC board logic (paper Sect. IV-B: "sends the desired spinning velocities to
 * the brushless controllers and the desired angles to the servo motors").
 *
 * A pure state machine: uc_step(state, now_ms, rx bytes) -> outputs. No HAL,
 * no clock; uc_app.c feeds it from the HAL, the host tests feed it directly.
 *
 * States (UC_STATUS.state):
 *   DISARMED         after any reset and after DISARM; motors at 0.
 *   ARMED            motors follow SPIN_CMD (0 until the first SPIN_CMD after ARM).
 *   STOPPED_TIMEOUT  no accepted SPIN_CMD for UC_CMD_TIMEOUT_MS (the window opens at
 *                    the ARM that entered ARMED; ARM while ARMED does not refresh it).
 *   STOPPED_CMD      after STOP; latched: only ARM leaves it (DISARM does not).
 *   STOPPED_KILL     the RC receiver's kill input (a GPIO, uc_note_kill_input) has been
 *                    asserted for UC_KILL_DEBOUNCE_MS, from any state, whatever the host
 *                    sends; latched: ARM is refused while the input is asserted and for
 *                    UC_KILL_RELEASE_MS after it is let go, DISARM and STOP do not leave it.
 * Only ARM starts the motors, from every state but STOPPED_KILL with the kill held.
 *
 * The pack voltage: one ADC channel behind a divider (uc_note_vbat), reported in every
 * UC_STATUS as the mean over the status period; the host decides what is low.
 */
#ifndef HOLOFC_UC_LOGIC_H
#define HOLOFC_UC_LOGIC_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "../common/protocol.h"

#define UC_FW_VERSION 2u /* 2: RC kill input, pack voltage (protocol v3) */
#define UC_MOTORS 4u
#define UC_CMD_TIMEOUT_MS 100u   /* motor stop without an accepted SPIN_CMD */
#define UC_MOTOR_PERIOD_MS 4u    /* 250 Hz BL-Ctrl setpoints (paper Sect. IV-B) */
/*
 * The refresh must not fire just before a command that is a little late (the host's
 * jitter, the 0.8 ms tick of the ms clock): that was two writes in the period, 410-482
 * a second. While SPIN_CMD streams (this one came within a period and the slack of the
 * one before) the refresh waits UC_MOTOR_STREAM_SLACK_MS longer, and at its deadline a
 * frame that is arriving is waited for up to UC_MOTOR_DEFER_MS: the SPIN_CMD in it is
 * that period's write.
 */
#define UC_MOTOR_STREAM_SLACK_MS 3u
#define UC_MOTOR_DEFER_MS 2u
#define UC_STATUS_PERIOD_MS 100u /* 10 Hz UC_STATUS */
/*
 * RC kill: the level seen this long without a change stops the motors (a contact that
 * bounces, a glitch on the wire: < 2 ms); the worst case to zeros on the BL-Ctrls is this,
 * plus a main-loop iteration (< 1 ms) and the 0.8 ms tick, plus four I2C writes (~0.2 ms):
 * < 4 ms of the 20 ms promised (docs/operations.md, "RC kill").
 */
#define UC_KILL_DEBOUNCE_MS 2u
#define UC_KILL_RELEASE_MS 200u  /* let go this long before ARM is taken again */
/* Pack voltage: 47 k / 10 k divider into a 10-bit ADC at the 5 V AVCC reference,
 * V_pack = code * 5 V / 1024 * 57 / 10 (27.8 V full scale: 6S LiPo fits). */
#define UC_VBAT_REF_MV 5000u
#define UC_VBAT_DIV_NUM 57u
#define UC_VBAT_DIV_DEN 10u
#define UC_RX_CHUNK 16u          /* bytes uc_step consumes per call: bounds the TX burst */
/*
 * Worst step: the decoder may hold a false candidate of PROTO_MAX_FRAME - 1 bytes whose
 * CRC fails when the chunk arrives; those bytes and the chunk may then hold frames of
 * PROTO_MIN_FRAME bytes, each sharing up to PROTO_MAX_SHARED bytes with the one before
 * (rule 6), each changing state (one UC_STATUS each); plus the timeout and the periodic
 * status of the step.
 */
#define UC_MAX_FRAMES_PER_STEP                                            \
    (1u + (PROTO_MAX_FRAME - 1u + UC_RX_CHUNK - PROTO_MIN_FRAME) /       \
              (PROTO_MIN_FRAME - PROTO_MAX_SHARED))
#define UC_TX_MAX_FRAMES (UC_MAX_FRAMES_PER_STEP + 2u)
#define UC_STATUS_FRAME_LEN (PROTO_OVERHEAD + PROTO_LEN_UC_STATUS)
#define UC_TX_MAX (UC_TX_MAX_FRAMES * UC_STATUS_FRAME_LEN)

/* Servo pulse of the 10-bit alpha code: linear, code 0 -> 1000 us, 1023 -> 2000 us. */
#define UC_SERVO_MIN_TENTH_US 10000u
#define UC_SERVO_SPAN_TENTH_US 10000u

typedef struct {
    proto_decoder_t dec;
    uint8_t state;            /* proto_uc_state_t */
    uint8_t reset_cause;
    uint8_t tx_seq;
    uint32_t cmd_timeout_ms;  /* UC_CMD_TIMEOUT_MS (an emulator on a stalling host widens it) */
    uint32_t last_cmd_ms;     /* last accepted SPIN_CMD, or the ARM that entered ARMED */
    uint32_t next_motor_ms;   /* refresh deadline (4 ms grid; after a command: see above) */
    uint32_t last_spin_ms;    /* the last accepted SPIN_CMD, if spin_seen */
    bool spin_seen;           /* a SPIN_CMD since entering ARMED */
    uint32_t next_status_ms;
    uint8_t spin_code[UC_MOTORS];
    uint16_t alpha_code[UC_MOTORS];     /* last TILT_CMD */
    uint16_t servo_tenth_us[UC_MOTORS]; /* 0 = no pulse: servos stay unpowered until TILT_CMD */
    uint16_t timeouts;
    uint8_t last_rx_seq;
    uint16_t i2c_errors;      /* failed BL-Ctrl transfers, reported in UC_STATUS */
    uint16_t tx_dropped;      /* frames that did not fit the UART TX ring */
    /* RC kill input (uc_note_kill_input before each step) */
    bool kill_in;             /* the raw level: asserted */
    bool kill_last;           /* kill_in at the last step */
    uint32_t kill_change_ms;  /* when the raw level last changed */
    bool rc_kill;             /* debounced: asserted (set after UC_KILL_DEBOUNCE_MS, cleared
                               * after UC_KILL_RELEASE_MS released) */
    uint8_t kills;            /* rc_kill rising edges since reset (wraps, in UC_STATUS) */
    uint16_t arm_refused;     /* ARMs refused because of the kill */
    /* pack voltage (uc_note_vbat) */
    uint32_t vbat_code_sum;   /* ADC codes since the last UC_STATUS, times their samples */
    uint16_t vbat_n;
    uint16_t vbat_mv;         /* as reported: 0 until the first reading */
    uint32_t state_changes;
    uint32_t tx_frames;       /* UC_STATUS frames made (sent or dropped) */
    /* per-step scratch, filled while the decoder runs */
    struct uc_out *out;
    uint32_t now_ms;
} uc_state_t;

typedef struct uc_out {
    bool write_motors;                  /* write motor_code to the BL-Ctrls now */
    uint8_t motor_code[UC_MOTORS];      /* 8-bit setpoints, 0 = stop */
    bool servo_changed;                 /* a TILT_CMD arrived */
    uint16_t alpha_code[UC_MOTORS];     /* its codes */
    uint16_t servo_tenth_us[UC_MOTORS]; /* pulse widths, 0.1 us units; 0 = off */
    uint8_t tx[UC_TX_MAX];              /* frames to send, in order */
    size_t tx_len;
} uc_out_t;

void uc_init(uc_state_t *s, uint8_t reset_cause, uint32_t now_ms);
/*
 * Advances the board to now_ms and consumes up to UC_RX_CHUNK bytes of rx;
 * returns the number of bytes consumed (call again with the rest).
 * Order: the command timeout is judged first (bytes that waited in a buffer
 * while the loop stalled do not excuse the stall), then the bytes, then the
 * 250 Hz motor and 10 Hz status schedules. The BL-Ctrls are written once per
 * accepted SPIN_CMD while ARMED (at once: waiting for a grid added up to 4 ms of
 * spin latency, issue 4), at once with zeros when leaving ARMED, and refreshed
 * on a 4 ms grid otherwise, the grid restarting at each command; a command stream
 * at 250 Hz is 250 writes a second.
 */
size_t uc_step(uc_state_t *s, uint32_t now_ms, const uint8_t *rx, size_t rx_len, uc_out_t *out);

/* Linear map of a 10-bit alpha code (saturated) to a pulse in 0.1 us units. */
uint16_t uc_servo_pulse_tenth_us(uint16_t alpha_code);

/* The app reports I2C write results here (counted, not acted on: the next write retries). */
void uc_note_i2c_result(uc_state_t *s, bool ok);
void uc_note_tx_dropped(uc_state_t *s);

/* The RC kill input's level this main-loop iteration (true: kill), before uc_step. */
void uc_note_kill_input(uc_state_t *s, bool asserted);
/* `samples` conversions of the pack-voltage channel with mean ADC code `code`. */
void uc_note_vbat(uc_state_t *s, uint16_t code, uint16_t samples);
/* Pack millivolts of a 10-bit ADC code (rounded). */
uint16_t uc_vbat_mv(uint16_t code);

#endif /* HOLOFC_UC_LOGIC_H */
