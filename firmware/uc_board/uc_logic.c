/* uC board state machine; see uc_logic.h. */
#include "uc_logic.h"

#include <string.h>

PROTO_STATIC_ASSERT(UC_MOTORS == sizeof(((proto_spin_cmd_t *)0)->spin_code), motors_match_spin);
PROTO_STATIC_ASSERT(UC_MOTORS == sizeof(((proto_tilt_cmd_t *)0)->alpha_code) / sizeof(uint16_t),
                    motors_match_tilt);
PROTO_STATIC_ASSERT(PROTO_MIN_FRAME == PROTO_OVERHEAD + PROTO_LEN_DISARM, min_frame_is_disarm);
PROTO_STATIC_ASSERT(UC_MOTOR_DEFER_MS < UC_MOTOR_PERIOD_MS, defer_inside_the_period);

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
    st.i2c_errors = s->i2c_errors;
    st.vbat_mv = s->vbat_mv;
    st.rc_kill = s->rc_kill ? 1u : 0u;
    st.kills = s->kills;
    uc_out_t *o = s->out;
    size_t n = 0;
    if (proto_encode_uc_status(&st, s->tx_seq, &o->tx[o->tx_len], sizeof o->tx - o->tx_len, &n) ==
        PROTO_OK) {
        o->tx_len += n;
    } else {
        s->tx_dropped++; /* cannot happen: tx holds UC_TX_MAX_FRAMES, the worst step */
    }
    s->tx_seq++; /* a dropped frame still uses its number: the host sees it as lost */
    s->tx_frames++;
}

static void set_state(uc_state_t *s, uint8_t state)
{
    if (s->state == state) {
        return;
    }
    s->state = state;
    s->state_changes++;
    /* Entering ARMED: 0 until the first SPIN_CMD; any other state: motors stop. */
    memset(s->spin_code, 0, sizeof s->spin_code);
    s->spin_seen = false;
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
             * loop's damping (issue 4). The refresh grid restarts from the write. */
            s->out->write_motors = true;
            bool stream = s->spin_seen && (uint32_t)(s->now_ms - s->last_spin_ms) <=
                                              UC_MOTOR_PERIOD_MS + UC_MOTOR_STREAM_SLACK_MS;
            s->spin_seen = true;
            s->last_spin_ms = s->now_ms;
            s->next_motor_ms =
                s->now_ms + UC_MOTOR_PERIOD_MS + (stream ? UC_MOTOR_STREAM_SLACK_MS : 0u);
        }
        break;
    case PROTO_T_TILT_CMD:
        /* Servos follow in every state: tilting with stopped props is harmless. */
        for (unsigned i = 0; i < UC_MOTORS; ++i) {
            s->alpha_code[i] = m->u.tilt_cmd.alpha_code[i];
            s->servo_tenth_us[i] = uc_servo_pulse_tenth_us(m->u.tilt_cmd.alpha_code[i]);
        }
        s->out->servo_changed = true;
        break;
    case PROTO_T_ARM:
        /* The kill outranks the host: no ARM while it is held or just let go. */
        if (s->rc_kill || s->kill_in) {
            s->arm_refused++;
            break;
        }
        /* Only entering ARMED opens the window: a host that retries ARM while armed
         * must not keep the motors on their last setpoints without SPIN_CMD. */
        set_state(s, PROTO_UC_ARMED);
        break;
    case PROTO_T_DISARM:
        /* STOP and the kill latch until ARM */
        if (s->state != PROTO_UC_STOPPED_CMD && s->state != PROTO_UC_STOPPED_KILL) {
            set_state(s, PROTO_UC_DISARMED);
        }
        break;
    case PROTO_T_STOP:
        if (s->state != PROTO_UC_STOPPED_KILL) { /* stopped already; the kill says why */
            set_state(s, PROTO_UC_STOPPED_CMD);
        }
        break;
    default:
        break; /* IMU_* or UC_STATUS on this link: valid frames, not for us */
    }
}

void uc_init(uc_state_t *s, uint8_t reset_cause, uint32_t now_ms)
{
    memset(s, 0, sizeof *s);
    proto_decoder_init(&s->dec);
    s->cmd_timeout_ms = UC_CMD_TIMEOUT_MS;
    s->state = PROTO_UC_DISARMED; /* after any reset: stopped until an explicit ARM */
    s->reset_cause = (uint8_t)(reset_cause & PROTO_RESET_MASK);
    s->last_cmd_ms = now_ms;
    s->next_motor_ms = now_ms;  /* write zeros at once */
    s->next_status_ms = now_ms; /* tell the host about the reset at once */
    s->kill_change_ms = now_ms;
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
    /* out->tx is filled up to tx_len: clearing its 200 bytes every iteration cost ~450
     * cycles of a main loop that runs every ~0.1 ms */
    out->write_motors = false;
    out->servo_changed = false;
    out->tx_len = 0;
    s->out = out;
    s->now_ms = now_ms;

    /* The RC kill first: it stops the motors whatever the bytes below say. At most one
     * of the kill and the timeout changes the state in a step (the kill leaves ARMED),
     * so the worst step's UC_STATUS count is unchanged. */
    if (s->kill_in != s->kill_last) {
        s->kill_last = s->kill_in;
        s->kill_change_ms = now_ms;
    }
    uint32_t kill_held_ms = (uint32_t)(now_ms - s->kill_change_ms);
    if (s->kill_in && !s->rc_kill && kill_held_ms >= UC_KILL_DEBOUNCE_MS) {
        s->rc_kill = true;
        s->kills++;
    } else if (!s->kill_in && s->rc_kill && kill_held_ms >= UC_KILL_RELEASE_MS) {
        s->rc_kill = false; /* the state stays STOPPED_KILL until ARM */
    }
    if (s->rc_kill && s->state != PROTO_UC_STOPPED_KILL) {
        set_state(s, PROTO_UC_STOPPED_KILL);
    } else if (s->state == PROTO_UC_ARMED &&
               (uint32_t)(now_ms - s->last_cmd_ms) >= s->cmd_timeout_ms) {
        s->timeouts++;
        set_state(s, PROTO_UC_STOPPED_TIMEOUT);
    }

    size_t n = rx_len < UC_RX_CHUNK ? rx_len : UC_RX_CHUNK;
    if (n > 0) {
        proto_decoder_feed(&s->dec, rx, n, on_frame, s);
    }

    /* The refresh, later by up to UC_MOTOR_DEFER_MS while a frame is arriving. */
    int32_t past_ms = (int32_t)(now_ms - s->next_motor_ms);
    if (past_ms >= 0 && (s->dec.len == 0 || past_ms >= (int32_t)UC_MOTOR_DEFER_MS)) {
        (void)due(now_ms, &s->next_motor_ms, UC_MOTOR_PERIOD_MS);
        out->write_motors = true;
    }
    if (due(now_ms, &s->next_status_ms, UC_STATUS_PERIOD_MS)) {
        if (s->vbat_n > 0) { /* the period's mean; none: the last one stays */
            s->vbat_mv = uc_vbat_mv((uint16_t)((s->vbat_code_sum + s->vbat_n / 2u) / s->vbat_n));
            s->vbat_code_sum = 0;
            s->vbat_n = 0;
        }
        emit_status(s);
    }

    for (unsigned i = 0; i < UC_MOTORS; ++i) {
        out->motor_code[i] = s->state == PROTO_UC_ARMED ? s->spin_code[i] : 0u;
        out->alpha_code[i] = s->alpha_code[i];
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

void uc_note_kill_input(uc_state_t *s, bool asserted)
{
    s->kill_in = asserted;
}

uint16_t uc_vbat_mv(uint16_t code)
{
    if (code > PROTO_CODE10_MAX) {
        code = PROTO_CODE10_MAX;
    }
    uint32_t den = 1024u * UC_VBAT_DIV_DEN;
    return (uint16_t)(((uint32_t)code * UC_VBAT_REF_MV * UC_VBAT_DIV_NUM + den / 2u) / den);
}

void uc_note_vbat(uc_state_t *s, uint16_t code, uint16_t samples)
{
    if (samples == 0 || s->vbat_n > 0xFFFFu - samples) {
        return; /* none, or the period's sums are full (> 65535 samples): enough of them */
    }
    s->vbat_code_sum += (uint32_t)code * samples;
    s->vbat_n = (uint16_t)(s->vbat_n + samples);
    if (s->vbat_mv == 0) { /* the first reading goes out at once, not a period later */
        s->vbat_mv = uc_vbat_mv(code);
    }
}
