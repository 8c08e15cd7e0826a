/* uC board state machine; see uc_logic.h. */
#include "uc_logic.h"

#include <string.h>

PROTO_STATIC_ASSERT(UC_MOTORS == sizeof(((proto_spin_cmd_t *)0)->spin_code), motors_match_spin);
PROTO_STATIC_ASSERT(UC_MOTORS == sizeof(((proto_tilt_cmd_t *)0)->alpha_code) / sizeof(uint16_t),
                    motors_match_tilt);
PROTO_STATIC_ASSERT(UC_RX_CHUNK / (PROTO_OVERHEAD + PROTO_LEN_DISARM) + 2u <= UC_TX_MAX_FRAMES,
                    tx_room_for_worst_step);

uint16_t uc_servo_pulse_tenth_us(uint16_t alpha_code)
{
    if (alpha_code > PROTO_CODE10_MAX) {
        alpha_code = PROTO_CODE10_MAX;
    }
    /* 1000 us + code * 1000 us / 1023, rounded to 0.1 us: ends are exact. */
    uint32_t span = ((uint32_t)alpha_code * UC_SERVO_SPAN_TENTH_US + PROTO_CODE10_MAX / 2u) /
                    PROTO_CODE10_MAX;
    return (uint16_t)(UC_SERVO_MIN_TENTH_US + span);
}

static void emit_status(uc_state_t *s)
{
    proto_uc_status_t st;
    st.state = s->state;
    st.reset_cause = s->reset_cause;
    st.fw_version = UC_FW_VERSION;
    st.last_rx_seq = s->last_rx_seq;
    st.rx_ok = (uint16_t)s->dec.c.ok;            /* u16 on the wire: wraps */
    st.rx_crc_errors = (uint16_t)s->dec.c.crc_errors;
    st.timeouts = s->timeouts;
    st.reserved = 0;
    uc_out_t *o = s->out;
    size_t n = 0;
    if (proto_encode_uc_status(&st, s->tx_seq, &o->tx[o->tx_len], sizeof o->tx - o->tx_len, &n) ==
        PROTO_OK) {
        o->tx_len += n;
    } else {
        s->tx_dropped++;
    }
    s->tx_seq++; /* a dropped frame still uses its number: the host sees it as lost */
}

static void set_state(uc_state_t *s, uint8_t state)
{
    if (s->state == state) {
        return;
    }
    s->state = state;
    /* Entering ARMED: 0 until the first SPIN_CMD; any other state: motors stop. */
    memset(s->spin_code, 0, sizeof s->spin_code);
    if (state == PROTO_UC_ARMED) {
        s->last_cmd_ms = s->now_ms; /* the 100 ms window starts at ARM */
    } else {
        s->out->write_motors = true; /* stop now, not at the next 4 ms tick */
    }
    emit_status(s);
}

static void on_frame(void *ctx, const proto_msg_t *m)
{
    uc_state_t *s = (uc_state_t *)ctx;
    s->last_rx_seq = m->seq;
    switch (m->type) {
    case PROTO_T_SPIN_CMD:
        if (s->state == PROTO_UC_ARMED) {
            memcpy(s->spin_code, m->u.spin_cmd.spin_code, sizeof s->spin_code);
            s->last_cmd_ms = s->now_ms;
            /* Written now, not at the next 4 ms refresh: waiting for the grid adds up to
             * 4 ms between the gyro sample and the motors, which halves the attitude
             * loop's damping (issue 4). The refresh restarts from here, so a command
             * stream at 250 Hz still means 250 I2C writes a second. */
            s->out->write_motors = true;
            s->next_motor_ms = s->now_ms + UC_MOTOR_PERIOD_MS;
        }
        break;
    case PROTO_T_TILT_CMD:
        /* Servos follow in every state: tilting with stopped props is harmless. */
        for (unsigned i = 0; i < UC_MOTORS; ++i) {
            s->servo_tenth_us[i] = uc_servo_pulse_tenth_us(m->u.tilt_cmd.alpha_code[i]);
        }
        s->out->servo_changed = true;
        break;
    case PROTO_T_ARM:
        if (s->state == PROTO_UC_ARMED) {
            s->last_cmd_ms = s->now_ms;
        } else {
            set_state(s, PROTO_UC_ARMED);
        }
        break;
    case PROTO_T_DISARM:
        if (s->state != PROTO_UC_STOPPED_CMD) { /* STOP latches until ARM */
            set_state(s, PROTO_UC_DISARMED);
        }
        break;
    case PROTO_T_STOP:
        set_state(s, PROTO_UC_STOPPED_CMD);
        break;
    default:
        break; /* IMU_* or UC_STATUS on this link: valid frames, not for us */
    }
}

void uc_init(uc_state_t *s, uint8_t reset_cause, uint32_t now_ms)
{
    memset(s, 0, sizeof *s);
    proto_decoder_init(&s->dec);
    s->state = PROTO_UC_DISARMED; /* after any reset: stopped until an explicit ARM */
    s->reset_cause = (uint8_t)(reset_cause & PROTO_RESET_MASK);
    s->last_cmd_ms = now_ms;
    s->next_motor_ms = now_ms;  /* write zeros at once */
    s->next_status_ms = now_ms; /* tell the host about the reset at once */
}

/* true when a periodic deadline has come; advances it without bursting after a stall. */
static bool due(uint32_t now_ms, uint32_t *next_ms, uint32_t period_ms)
{
    if ((int32_t)(now_ms - *next_ms) < 0) {
        return false;
    }
    *next_ms += period_ms;
    if ((int32_t)(now_ms - *next_ms) >= 0) {
        *next_ms = now_ms + period_ms;
    }
    return true;
}

size_t uc_step(uc_state_t *s, uint32_t now_ms, const uint8_t *rx, size_t rx_len, uc_out_t *out)
{
    memset(out, 0, sizeof *out);
    s->out = out;
    s->now_ms = now_ms;

    if (s->state == PROTO_UC_ARMED && (uint32_t)(now_ms - s->last_cmd_ms) >= UC_CMD_TIMEOUT_MS) {
        s->timeouts++;
        set_state(s, PROTO_UC_STOPPED_TIMEOUT);
    }

    size_t n = rx_len < UC_RX_CHUNK ? rx_len : UC_RX_CHUNK;
    proto_decoder_feed(&s->dec, rx, n, on_frame, s);

    if (due(now_ms, &s->next_motor_ms, UC_MOTOR_PERIOD_MS)) {
        out->write_motors = true;
    }
    if (due(now_ms, &s->next_status_ms, UC_STATUS_PERIOD_MS)) {
        emit_status(s);
    }

    for (unsigned i = 0; i < UC_MOTORS; ++i) {
        out->motor_code[i] = s->state == PROTO_UC_ARMED ? s->spin_code[i] : 0u;
        out->servo_tenth_us[i] = s->servo_tenth_us[i];
    }
    s->out = NULL;
    return n;
}

void uc_note_i2c_result(uc_state_t *s, bool ok)
{
    if (!ok) {
        s->i2c_errors++;
    }
}

void uc_note_tx_dropped(uc_state_t *s)
{
    s->tx_dropped++;
}
