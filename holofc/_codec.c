/*
 * holofc._native's serial codec: the boards' own decoder (firmware/common/protocol.c,
 * included here so that host and boards keep one C implementation of framing, CRC
 * and the decoder's state machine) behind the interface of the readable Python
 * definition, holofc/protocol/framing.py FrameDecoder (feed, flush, reset, last_seq,
 * pending, counters). tests/test_native_codec.py holds the two together on random,
 * fuzzed and golden streams: frames, counters and state, bit for bit.
 *
 *   FrameDecoder.feed   <- FrameDecoder.feed; each accepted frame as the Frame NamedTuple
 *                          holding the message dataclass (Message.decode_payload's)
 *   FrameDecoder.flush  <- FrameDecoder.flush (the one counter the boards lack: truncated)
 *   FrameDecoder.feed_si <- links.py ImuInput.on_bytes: IMU_DATA straight into SI lists
 *   cmd_frame           <- scales.spin_cmd_payload / tilt_cmd_payload, then
 *                          Encoder.encode_payload (the boards' proto_encode_frame)
 *
 * Included by _native_src/module.c (one extension module); not compiled on its own.
 */
#include "protocol.c"

/* Set once by holofc.protocol.framing (codec_register): the Frame NamedTuple, the
 * message classes by TYPE, and the ImuInput scales (so C and Python share the figures). */
static PyObject *codec_frame_cls;
static PyObject *codec_msg_cls[256];
static double si_alpha_offset, si_alpha_lsb_rad, si_spin_lsb_rad_s, si_gyro_lsb_rad_s;
static long si_gyro_zero;
static double cmd_spin_scale, cmd_alpha_scale, cmd_alpha_offset;
static int codec_ready;

enum {
    CS_ALPHA, CS_SPIN, CS_GYRO, CS_RESET_CAUSE, CS_FW_VERSION, CS_UPTIME, CS_I2C, CS_ADC,
    CS_FRAMES_SENT, CS_MAGIC, CS_STATE, CS_LAST_RX_SEQ, CS_RX_OK, CS_RX_CRC, CS_TIMEOUTS,
    CS_VBAT, CS_RC_KILL, CS_KILLS, CS_N
};
static const char *const codec_attr_names[CS_N] = {
    "alpha_code", "spin_code", "gyro_code", "reset_cause", "fw_version", "uptime_ms",
    "i2c_errors", "adc_overruns", "frames_sent", "magic", "state", "last_rx_seq", "rx_ok",
    "rx_crc_errors", "timeouts", "vbat_mv", "rc_kill", "kills",
};
static PyObject *codec_str[CS_N];

/* the Python counters' names in DecoderCounters order: the boards' eleven, then truncated */
#define CODEC_N_COUNTERS (PROTO_COUNTER_COUNT + 1u)
static PyObject *counter_str[CODEC_N_COUNTERS];

typedef struct {
    PyObject_HEAD
    proto_decoder_t d;
    uint32_t truncated; /* flush()'s given-up frames: host only, the boards never flush */
    PyObject *counters; /* the live view returned by .counters (one object, no per-read alloc) */
} CodecObject;

typedef struct {
    PyObject_HEAD
    CodecObject *dec; /* strong */
} CountersObject;

static PyTypeObject CodecType;
static PyTypeObject CountersType;

/* ------------------------------------------------------------ message objects */

static int set_u(PyObject *obj, int k, unsigned long v)
{
    PyObject *o = PyLong_FromUnsignedLong(v);
    if (!o)
        return -1;
    int r = PyObject_GenericSetAttr(obj, codec_str[k], o); /* frozen: object.__setattr__ */
    Py_DECREF(o);
    return r;
}

static int set_codes(PyObject *obj, int k, const unsigned *v, int n)
{
    PyObject *t = PyTuple_New(n);
    if (!t)
        return -1;
    for (int i = 0; i < n; i++) {
        PyObject *o = PyLong_FromUnsignedLong(v[i]);
        if (!o) {
            Py_DECREF(t);
            return -1;
        }
        PyTuple_SET_ITEM(t, i, o);
    }
    int r = PyObject_GenericSetAttr(obj, codec_str[k], t);
    Py_DECREF(t);
    return r;
}

/* The message dataclass of msg, as Message.decode_payload builds it (object.__new__, then
 * the fields in LAYOUT order). */
static PyObject *build_msg(const proto_msg_t *m)
{
    PyTypeObject *cls = (PyTypeObject *)codec_msg_cls[m->type];
    if (!cls) {
        PyErr_Format(PyExc_RuntimeError, "TYPE 0x%02X has no registered class", m->type);
        return NULL;
    }
    PyObject *obj = cls->tp_alloc(cls, 0);
    if (!obj)
        return NULL;
    unsigned v[4];
    int bad = 0;
    switch (m->type) {
    case PROTO_T_IMU_DATA: {
        const proto_imu_data_t *x = &m->u.imu_data;
        for (int i = 0; i < 4; i++)
            v[i] = x->alpha_code[i];
        bad |= set_codes(obj, CS_ALPHA, v, 4);
        for (int i = 0; i < 4; i++)
            v[i] = x->spin_code[i];
        bad |= set_codes(obj, CS_SPIN, v, 4);
        for (int i = 0; i < 3; i++)
            v[i] = x->gyro_code[i];
        bad |= set_codes(obj, CS_GYRO, v, 3);
        break;
    }
    case PROTO_T_IMU_STATUS: {
        const proto_imu_status_t *x = &m->u.imu_status;
        bad |= set_u(obj, CS_RESET_CAUSE, x->reset_cause);
        bad |= set_u(obj, CS_FW_VERSION, x->fw_version);
        bad |= set_u(obj, CS_UPTIME, x->uptime_ms);
        bad |= set_u(obj, CS_I2C, x->i2c_errors);
        bad |= set_u(obj, CS_ADC, x->adc_overruns);
        bad |= set_u(obj, CS_FRAMES_SENT, x->frames_sent);
        break;
    }
    case PROTO_T_SPIN_CMD:
        for (int i = 0; i < 4; i++)
            v[i] = m->u.spin_cmd.spin_code[i];
        bad |= set_codes(obj, CS_SPIN, v, 4);
        break;
    case PROTO_T_TILT_CMD:
        for (int i = 0; i < 4; i++)
            v[i] = m->u.tilt_cmd.alpha_code[i];
        bad |= set_codes(obj, CS_ALPHA, v, 4);
        break;
    case PROTO_T_ARM:
        v[0] = m->u.arm.magic[0];
        v[1] = m->u.arm.magic[1];
        bad |= set_codes(obj, CS_MAGIC, v, 2);
        break;
    case PROTO_T_DISARM:
    case PROTO_T_STOP:
        break;
    case PROTO_T_UC_STATUS: {
        const proto_uc_status_t *x = &m->u.uc_status;
        bad |= set_u(obj, CS_STATE, x->state);
        bad |= set_u(obj, CS_RESET_CAUSE, x->reset_cause);
        bad |= set_u(obj, CS_FW_VERSION, x->fw_version);
        bad |= set_u(obj, CS_LAST_RX_SEQ, x->last_rx_seq);
        bad |= set_u(obj, CS_RX_OK, x->rx_ok);
        bad |= set_u(obj, CS_RX_CRC, x->rx_crc_errors);
        bad |= set_u(obj, CS_TIMEOUTS, x->timeouts);
        bad |= set_u(obj, CS_I2C, x->i2c_errors);
        bad |= set_u(obj, CS_VBAT, x->vbat_mv);
        bad |= set_u(obj, CS_RC_KILL, x->rc_kill);
        bad |= set_u(obj, CS_KILLS, x->kills);
        break;
    }
    default:
        break;
    }
    if (bad) {
        Py_DECREF(obj);
        return NULL;
    }
    return obj;
}

/* Frame(type, seq, msg): the NamedTuple allocated as tuple.__new__ would (one object). */
static PyObject *build_frame(const proto_msg_t *m)
{
    PyObject *msg = build_msg(m);
    if (!msg)
        return NULL;
    PyTypeObject *ft = (PyTypeObject *)codec_frame_cls;
    PyObject *fr = ft->tp_alloc(ft, 3);
    if (!fr) {
        Py_DECREF(msg);
        return NULL;
    }
    PyTuple_SET_ITEM(fr, 0, PyLong_FromLong(m->type)); /* < 256: the cached small ints */
    PyTuple_SET_ITEM(fr, 1, PyLong_FromLong(m->seq));
    PyTuple_SET_ITEM(fr, 2, msg);
    return fr;
}

/* ------------------------------------------------------------ feeding */

typedef struct {
    PyObject *out;          /* list the Frames go to */
    int err;                /* a Python error is set: stop building, keep decoding */
    int si;                 /* feed_si: IMU_DATA kept in last, not built */
    unsigned n_data;
    proto_imu_data_t last;
} feed_ctx;

static void on_frame(void *vctx, const proto_msg_t *msg)
{
    feed_ctx *ctx = vctx;
    if (ctx->si && msg->type == PROTO_T_IMU_DATA) {
        ctx->last = msg->u.imu_data;
        ctx->n_data++;
        return;
    }
    if (ctx->err)
        return;
    PyObject *fr = build_frame(msg);
    if (!fr || PyList_Append(ctx->out, fr) < 0)
        ctx->err = 1;
    Py_XDECREF(fr);
}

static int get_bytes(PyObject *data, Py_buffer *view)
{
    return PyObject_GetBuffer(data, view, PyBUF_SIMPLE);
}

static PyObject *Codec_feed(CodecObject *self, PyObject *data)
{
    if (!codec_ready)
        return PyErr_Format(PyExc_RuntimeError, "codec_register() not called");
    Py_buffer view;
    if (get_bytes(data, &view) < 0)
        return NULL;
    PyObject *out = PyList_New(0);
    if (!out) {
        PyBuffer_Release(&view);
        return NULL;
    }
    feed_ctx ctx = {out, 0, 0, 0};
    proto_decoder_feed(&self->d, view.buf, (size_t)view.len, on_frame, &ctx);
    PyBuffer_Release(&view);
    if (ctx.err) {
        Py_DECREF(out);
        return NULL;
    }
    return out;
}

static int list_set_float(PyObject *list, Py_ssize_t i, double v)
{
    PyObject *f = PyFloat_FromDouble(v);
    if (!f)
        return -1;
    return PyList_SetItem(list, i, f); /* steals f */
}

/* feed_si(data, alpha_rad, wbar_rad_s, omega_B_rad_s, others) -> IMU_DATA frames accepted.
 * The lists (4, 4, 3 floats) receive the last IMU_DATA in SI, with ImuInput.on_bytes's
 * expressions; every other accepted frame is appended to others as a Frame. */
static PyObject *Codec_feed_si(CodecObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!codec_ready)
        return PyErr_Format(PyExc_RuntimeError, "codec_register() not called");
    if (nargs != 5)
        return PyErr_Format(PyExc_TypeError, "feed_si takes 5 arguments");
    PyObject *al = args[1], *wb = args[2], *om = args[3], *others = args[4];
    if (!PyList_CheckExact(al) || PyList_GET_SIZE(al) != 4 || !PyList_CheckExact(wb) ||
        PyList_GET_SIZE(wb) != 4 || !PyList_CheckExact(om) || PyList_GET_SIZE(om) != 3 ||
        !PyList_Check(others))
        return PyErr_Format(PyExc_TypeError,
                            "feed_si: lists of 4, 4 and 3 floats and a list expected");
    Py_buffer view;
    if (get_bytes(args[0], &view) < 0)
        return NULL;
    feed_ctx ctx = {others, 0, 1, 0};
    proto_decoder_feed(&self->d, view.buf, (size_t)view.len, on_frame, &ctx);
    PyBuffer_Release(&view);
    if (ctx.n_data) {
        const proto_imu_data_t *x = &ctx.last;
        for (int i = 0; i < 4; i++) {
            /* (a - 511.5) * LSB, a * 4.0, (g - 512) * LSB: ImuInput.on_bytes's operations */
            if (list_set_float(al, i, ((double)x->alpha_code[i] - si_alpha_offset) *
                                          si_alpha_lsb_rad) < 0 ||
                list_set_float(wb, i, (double)x->spin_code[i] * si_spin_lsb_rad_s) < 0)
                ctx.err = 1;
        }
        for (int i = 0; i < 3; i++)
            if (list_set_float(om, i, (double)((long)x->gyro_code[i] - si_gyro_zero) *
                                          si_gyro_lsb_rad_s) < 0)
                ctx.err = 1;
    }
    if (ctx.err)
        return NULL;
    return PyLong_FromUnsignedLong(ctx.n_data);
}

/* FrameDecoder.flush: give up the incomplete frame byte by byte, decoding what follows. */
static PyObject *Codec_flush(CodecObject *self, PyObject *unused)
{
    if (!codec_ready)
        return PyErr_Format(PyExc_RuntimeError, "codec_register() not called");
    PyObject *out = PyList_New(0);
    if (!out)
        return NULL;
    feed_ctx ctx = {out, 0, 0, 0};
    proto_decoder_t *d = &self->d;
    /* after a feed the buffer is already parsed as far as it goes (feed(b"") is a no-op) */
    while (d->len > 0) {
        const uint8_t *f = &d->buf[d->start];
        if (d->len >= 2 && f[0] == PROTO_SYNC0 && f[1] == PROTO_SYNC1)
            self->truncated++;
        if (d->shared > 0) { /* part of an accepted frame: not garbage */
            d->shared--;
            dec_shift(d, 1);
        } else {
            dec_skip(d);
        }
        dec_parse(d, on_frame, &ctx);
    }
    if (ctx.err) {
        Py_DECREF(out);
        return NULL;
    }
    return out;
}

static PyObject *Codec_reset(CodecObject *self, PyObject *unused)
{
    proto_decoder_t *d = &self->d;
    d->start = d->len = d->need = d->shared = 0;
    d->hunting = false;
    d->have_last_seq = false;
    d->last_seq = 0;
    Py_RETURN_NONE;
}

static uint32_t *counter_slot(CodecObject *self, unsigned k)
{
    return k < PROTO_COUNTER_COUNT ? &(&self->d.c.ok)[k] : &self->truncated;
}

/* state() -> (buffered bytes, hunting, last_seq or None, shared, counters dict): the
 * fields of the Python FrameDecoder (framing.FrameDecoder.state gives the same tuple). */
static PyObject *Codec_state(CodecObject *self, PyObject *unused)
{
    proto_decoder_t *d = &self->d;
    PyObject *counts = PyDict_New();
    if (!counts)
        return NULL;
    for (unsigned k = 0; k < CODEC_N_COUNTERS; k++) {
        PyObject *v = PyLong_FromUnsignedLong(*counter_slot(self, k));
        if (!v || PyDict_SetItem(counts, counter_str[k], v) < 0) {
            Py_XDECREF(v);
            Py_DECREF(counts);
            return NULL;
        }
        Py_DECREF(v);
    }
    PyObject *last = d->have_last_seq ? PyLong_FromLong(d->last_seq) : Py_NewRef(Py_None);
    if (!last) {
        Py_DECREF(counts);
        return NULL;
    }
    /* N: the tuple takes the new references of last and counts */
    return Py_BuildValue("(y#ONiN)", (const char *)&d->buf[d->start],
                         (Py_ssize_t)d->len, d->hunting ? Py_True : Py_False, last, d->shared,
                         counts);
}

static PyObject *Codec_set_state(CodecObject *self, PyObject *st)
{
    const char *buf;
    Py_ssize_t n;
    int hunting, shared;
    PyObject *last, *counts;
    if (!PyArg_ParseTuple(st, "y#pOiO!", &buf, &n, &hunting, &last, &shared, &PyDict_Type,
                          &counts))
        return NULL;
    /* a parsed buffer holds at most one incomplete candidate (< one frame) */
    if (n < 0 || n >= (Py_ssize_t)PROTO_MAX_FRAME || shared < 0 ||
        shared > (int)PROTO_MAX_SHARED || shared > n)
        return PyErr_Format(PyExc_ValueError, "not a decoder state");
    uint32_t vals[CODEC_N_COUNTERS];
    for (unsigned k = 0; k < CODEC_N_COUNTERS; k++) {
        PyObject *v = PyDict_GetItemWithError(counts, counter_str[k]);
        unsigned long x = v ? PyLong_AsUnsignedLong(v) : 0;
        if (PyErr_Occurred())
            return NULL;
        if (x > UINT32_MAX)
            return PyErr_Format(PyExc_OverflowError, "counter above 2**32 - 1");
        vals[k] = (uint32_t)x;
    }
    long ls = 0;
    if (last != Py_None) {
        ls = PyLong_AsLong(last);
        if (ls == -1 && PyErr_Occurred())
            return NULL;
        if (ls < 0 || ls > 255)
            return PyErr_Format(PyExc_ValueError, "last_seq out of range");
    }
    proto_decoder_t *d = &self->d;
    memcpy(d->buf, buf, (size_t)n);
    d->start = 0;
    d->len = (uint8_t)n;
    d->need = 0; /* re-judged on the next byte: need is only a shortcut */
    d->shared = (uint8_t)shared;
    d->hunting = hunting != 0;
    d->have_last_seq = last != Py_None;
    d->last_seq = (uint8_t)ls;
    for (unsigned k = 0; k < CODEC_N_COUNTERS; k++)
        *counter_slot(self, k) = vals[k];
    Py_RETURN_NONE;
}

/* pickling (FlightCore.snapshot): rebuilt by framing._decoder_from_state, which gives the
 * compiled decoder or the Python one, whichever is in use where it is restored */
static PyObject *Codec_reduce(CodecObject *self, PyObject *unused)
{
    PyObject *mod = PyImport_ImportModule("holofc.protocol.framing");
    if (!mod)
        return NULL;
    PyObject *fn = PyObject_GetAttrString(mod, "_decoder_from_state");
    Py_DECREF(mod);
    if (!fn)
        return NULL;
    PyObject *st = Codec_state(self, NULL);
    if (!st) {
        Py_DECREF(fn);
        return NULL;
    }
    return Py_BuildValue("(N(N))", fn, st);
}

static PyObject *Codec_get_last_seq(CodecObject *self, void *c)
{
    if (!self->d.have_last_seq)
        Py_RETURN_NONE;
    return PyLong_FromLong(self->d.last_seq);
}

static PyObject *Codec_get_pending(CodecObject *self, void *c)
{
    return PyLong_FromLong((long)self->d.len - (long)self->d.shared);
}

static PyObject *Codec_get_counters(CodecObject *self, void *c)
{
    if (!self->counters) {
        CountersObject *v = PyObject_GC_New(CountersObject, &CountersType);
        if (!v)
            return NULL;
        Py_INCREF(self);
        v->dec = self;
        PyObject_GC_Track(v);
        self->counters = (PyObject *)v;
    }
    return Py_NewRef(self->counters);
}

static int Codec_init(CodecObject *self, PyObject *args, PyObject *kw)
{
    if (PyTuple_GET_SIZE(args) || (kw && PyDict_GET_SIZE(kw))) {
        PyErr_SetString(PyExc_TypeError, "FrameDecoder() takes no arguments");
        return -1;
    }
    proto_decoder_init(&self->d);
    self->truncated = 0;
    return 0;
}

static int Codec_traverse(CodecObject *self, visitproc visit, void *arg)
{
    Py_VISIT(self->counters);
    return 0;
}

static int Codec_clear(CodecObject *self)
{
    Py_CLEAR(self->counters);
    return 0;
}

static void Codec_dealloc(CodecObject *self)
{
    PyObject_GC_UnTrack(self);
    Codec_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyMethodDef Codec_methods[] = {
    {"feed", (PyCFunction)Codec_feed, METH_O,
     "feed(data) -> [Frame]: the frames completed by data, in stream order."},
    {"feed_si", (PyCFunction)(void (*)(void))Codec_feed_si, METH_FASTCALL,
     "feed_si(data, alpha_rad, wbar_rad_s, omega_B_rad_s, others) -> IMU_DATA frames: the "
     "last one's SI values into the lists, other frames appended to others."},
    {"flush", (PyCFunction)Codec_flush, METH_NOARGS,
     "flush() -> [Frame]: give up any incomplete frame (the line went idle)."},
    {"reset", (PyCFunction)Codec_reset, METH_NOARGS,
     "reset(): forget buffered bytes and the SEQ history (counters stay)."},
    {"state", (PyCFunction)Codec_state, METH_NOARGS,
     "state() -> (buffered, hunting, last_seq, shared, counters): as FrameDecoder.state()."},
    {"set_state", (PyCFunction)Codec_set_state, METH_O, "set_state(state): inverse of state()."},
    {"__reduce__", (PyCFunction)Codec_reduce, METH_NOARGS, NULL},
    {NULL, NULL, 0, NULL},
};

static PyGetSetDef Codec_getset[] = {
    {"last_seq", (getter)Codec_get_last_seq, NULL, "SEQ of the last CRC-good frame, or None",
     NULL},
    {"pending", (getter)Codec_get_pending, NULL, "bytes buffered for an incomplete frame", NULL},
    {"counters", (getter)Codec_get_counters, NULL, "the decoder's counters (a live view)", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject CodecType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.FrameDecoder",
    .tp_basicsize = sizeof(CodecObject),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_doc = "The boards' decoder (firmware/common/protocol.c) as framing.FrameDecoder.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Codec_init,
    .tp_dealloc = (destructor)Codec_dealloc,
    .tp_traverse = (traverseproc)Codec_traverse,
    .tp_clear = (inquiry)Codec_clear,
    .tp_methods = Codec_methods,
    .tp_getset = Codec_getset,
};

/* ------------------------------------------------------------ counters view */

static PyObject *Counters_getattro(CountersObject *self, PyObject *name)
{
    for (unsigned k = 0; k < CODEC_N_COUNTERS; k++)
        if (name == counter_str[k]) /* interned attribute names: pointer compare first */
            return PyLong_FromUnsignedLong(*counter_slot(self->dec, k));
    if (PyUnicode_Check(name))
        for (unsigned k = 0; k < CODEC_N_COUNTERS; k++)
            if (PyUnicode_Compare(name, counter_str[k]) == 0)
                return PyLong_FromUnsignedLong(*counter_slot(self->dec, k));
    return PyObject_GenericGetAttr((PyObject *)self, name);
}

static PyObject *Counters_as_dict(CountersObject *self, PyObject *unused)
{
    PyObject *st = Codec_state(self->dec, NULL);
    if (!st)
        return NULL;
    PyObject *d = Py_NewRef(PyTuple_GET_ITEM(st, 4));
    Py_DECREF(st);
    return d;
}

static int Counters_traverse(CountersObject *self, visitproc visit, void *arg)
{
    Py_VISIT(self->dec);
    return 0;
}

static int Counters_clear(CountersObject *self)
{
    Py_CLEAR(self->dec);
    return 0;
}

static void Counters_dealloc(CountersObject *self)
{
    PyObject_GC_UnTrack(self);
    Counters_clear(self);
    PyObject_GC_Del(self);
}

static PyMethodDef Counters_methods[] = {
    {"as_dict", (PyCFunction)Counters_as_dict, METH_NOARGS,
     "as_dict() -> {name: count}, DecoderCounters.as_dict()'s order."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject CountersType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.DecoderCounters",
    .tp_basicsize = sizeof(CountersObject),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_doc = "A compiled FrameDecoder's counters, read live (DecoderCounters' fields).",
    .tp_getattro = (getattrofunc)Counters_getattro,
    .tp_dealloc = (destructor)Counters_dealloc,
    .tp_traverse = (traverseproc)Counters_traverse,
    .tp_clear = (inquiry)Counters_clear,
    .tp_methods = Counters_methods,
};

/* ------------------------------------------------------------ registration */

/* codec_register(Frame, {TYPE: cls}, (alpha_offset, alpha_lsb_rad, spin_lsb_rad_s,
 *                gyro_zero, gyro_lsb_rad_s), (spin_scale, alpha_scale, alpha_offset)):
 * the scales' figures from holofc/protocol/scales.py, so that C and Python use the same */
static PyObject *codec_register(PyObject *mod, PyObject *args)
{
    PyObject *frame, *classes;
    double ao, al, sl, gl;
    long gz;
    double css, cas, cao;
    if (!PyArg_ParseTuple(args, "O!O!(dddld)(ddd)", &PyType_Type, &frame, &PyDict_Type,
                          &classes, &ao, &al, &sl, &gz, &gl, &css, &cas, &cao))
        return NULL;
    if (!PyType_IsSubtype((PyTypeObject *)frame, &PyTuple_Type))
        return PyErr_Format(PyExc_TypeError, "Frame must be a tuple subclass");
    PyObject *key, *value;
    Py_ssize_t pos = 0;
    while (PyDict_Next(classes, &pos, &key, &value)) {
        long t = PyLong_AsLong(key);
        if (t < 0 || t > 255 || !PyType_Check(value) || proto_payload_len((uint8_t)t) < 0) {
            if (!PyErr_Occurred())
                PyErr_SetString(PyExc_ValueError, "classes: {known TYPE: class}");
            return NULL;
        }
        Py_INCREF(value);
        Py_XSETREF(codec_msg_cls[t], value);
    }
    for (int t = 0; t < 256; t++)
        if (proto_payload_len((uint8_t)t) >= 0 && !codec_msg_cls[t])
            return PyErr_Format(PyExc_ValueError, "TYPE 0x%02X: no class", t);
    Py_INCREF(frame);
    Py_XSETREF(codec_frame_cls, frame);
    si_alpha_offset = ao;
    si_alpha_lsb_rad = al;
    si_spin_lsb_rad_s = sl;
    si_gyro_zero = gz;
    si_gyro_lsb_rad_s = gl;
    cmd_spin_scale = css;
    cmd_alpha_scale = cas;
    cmd_alpha_offset = cao;
    codec_ready = 1;
    Py_RETURN_NONE;
}

static int codec_init_module(PyObject *m)
{
    if (PyType_Ready(&CodecType) < 0 || PyType_Ready(&CountersType) < 0)
        return -1;
    for (int k = 0; k < CS_N; k++)
        if (!codec_str[k] && !(codec_str[k] = PyUnicode_InternFromString(codec_attr_names[k])))
            return -1;
    for (unsigned k = 0; k < CODEC_N_COUNTERS; k++) {
        const char *nm = k < PROTO_COUNTER_COUNT ? proto_counter_names[k] : "truncated";
        if (!counter_str[k] && !(counter_str[k] = PyUnicode_InternFromString(nm)))
            return -1;
    }
    Py_INCREF(&CodecType);
    if (PyModule_AddObject(m, "FrameDecoder", (PyObject *)&CodecType) < 0) {
        Py_DECREF(&CodecType);
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------ command frames */

/* cmd_frame(TYPE, values, seq) -> (frame, saturated): SPIN_CMD from 4 signed spin speeds
 * [rad/s] or TILT_CMD from 4 tilt angles [rad], framed by the boards' proto_encode_frame;
 * the bytes of Encoder.encode_payload(TYPE, scales.spin_cmd_payload(values)[0]) (resp.
 * tilt_cmd_payload) at that SEQ. ValueError on a non-finite value or a count other than 4,
 * as those raise (the uC link counts it refused). */
static PyObject *cmd_frame(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (!codec_ready)
        return PyErr_Format(PyExc_RuntimeError, "codec_register() not called");
    if (nargs != 3)
        return PyErr_Format(PyExc_TypeError, "cmd_frame takes 3 arguments");
    long type = PyLong_AsLong(args[0]);
    long seq = PyLong_AsLong(args[2]);
    if (PyErr_Occurred())
        return NULL;
    if ((type != PROTO_T_SPIN_CMD && type != PROTO_T_TILT_CMD) || seq < 0 || seq > 255)
        return PyErr_Format(PyExc_ValueError, "cmd_frame: SPIN_CMD or TILT_CMD, seq 0..255");
    Py_ssize_t n = PySequence_Size(args[1]);
    if (n < 0)
        return NULL;
    if (n != 4)
        return PyErr_Format(PyExc_ValueError, "%zd values, expected 4", n);
    double x[4];
    for (int i = 0; i < 4; i++) {
        PyObject *o = PySequence_GetItem(args[1], i);
        if (!o)
            return NULL;
        x[i] = PyFloat_AsDouble(o); /* float(v), as the Python form converts */
        Py_DECREF(o);
        if (x[i] == -1.0 && PyErr_Occurred())
            return NULL;
    }
    proto_msg_t msg;
    memset(&msg, 0, sizeof msg);
    msg.type = (uint8_t)type;
    msg.seq = (uint8_t)seq;
    int sat = 0;
    for (int i = 0; i < 4; i++) {
        if (!isfinite(x[i]))
            return PyErr_Format(PyExc_ValueError, "%s[%d] is not finite",
                                type == PROTO_T_SPIN_CMD ? "wbar_rad_s" : "alpha_rad", i);
        if (type == PROTO_T_SPIN_CMD) {
            /* floor(|x| * scale + 0.0 + 0.5), saturated at 255: spin_cmd_payload's order */
            double c = floor(fabs(x[i]) * cmd_spin_scale + 0.0 + 0.5);
            if (c > 255.0) {
                c = 255.0;
                sat = 1;
            }
            msg.u.spin_cmd.spin_code[i] = (uint8_t)c;
        } else {
            /* floor(x * scale + 511.5 + 0.5) into 0..1023: tilt_cmd_payload's order */
            double c = floor(x[i] * cmd_alpha_scale + cmd_alpha_offset + 0.5);
            if (c < 0.0) {
                c = 0.0;
                sat = 1;
            } else if (c > 1023.0) {
                c = 1023.0;
                sat = 1;
            }
            msg.u.tilt_cmd.alpha_code[i] = (uint16_t)c;
        }
    }
    uint8_t out[PROTO_MAX_FRAME];
    size_t len = 0;
    if (proto_encode_frame(&msg, out, sizeof out, &len) != PROTO_OK)
        return PyErr_Format(PyExc_RuntimeError, "proto_encode_frame failed");
    PyObject *frame = PyBytes_FromStringAndSize((const char *)out, (Py_ssize_t)len);
    if (!frame)
        return NULL;
    return tuple_of(2, (PyObject *[]){frame, Py_NewRef(sat ? Py_True : Py_False)});
}
