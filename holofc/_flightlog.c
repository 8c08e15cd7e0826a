/*
 * holofc._native.Chunk: the flight log's records of one chunk, made in one call per tick.
 * Included by _native_src/module.c; its Python definition is holofc/flightlog.py's FlightLog chunk
 * path (append / commit / write, _Scene.write, with holofc/protocol/ros2.py's
 * TFBuilder.encode, PoseBuilder.encode, quat_from_rpy, quat_mul, quat_about_x) and
 * holofc/daemon/corelog.py's encode: the same bytes, byte for byte (tests/test_flightlog.py
 * writes a flight both ways and compares the files). Change both or neither.
 *
 * Why: the row and the core_io message of every tick cost the daemon 102k instructions a
 * tick in Python (holofc.daemoncount at 2c9dfca: 72 values through struct's argument
 * tuple, core_io's arrays through list comprehensions and joins, the scene's quaternions
 * as Python floats, the message index as int objects in lists). Here nothing of a tick
 * becomes a Python object: the records go into a growing C buffer, the index into C
 * arrays; take() hands a flush period's records and index over as two bytes objects.
 *
 * MCAP Message record: opcode u8 (0x05), length u64, channel u16, sequence u32,
 * log_time u64, publish_time u64, data. All little endian. log_time = t_ns + the wall
 * offset the FlightLog fixed at open; publish_time = t_ns.
 */

#define CH_MAX 16
#define MSG_HEAD 31 /* 1 + 8 + 2 + 4 + 8 + 8 */

typedef struct {
    PyObject_HEAD
    unsigned char *buf;
    Py_ssize_t used, cap;
    Py_ssize_t n_msgs;
    uint64_t t_first, t_last;
    long long wall_offset;
    int n_ch;
    uint64_t *idx[CH_MAX + 1];          /* (log_time, offset) pairs this chunk */
    Py_ssize_t idx_n[CH_MAX + 1], idx_cap[CH_MAX + 1];
    uint32_t seq[CH_MAX + 1];           /* last sequence number per channel */
    unsigned long long count[CH_MAX + 1];
    /* the row's channel */
    int ch_row, n_cols;
    unsigned long long rows;
    /* the scene (FlightLog's _Scene) */
    int scene, ch_tf, ch_pose, ch_ref, every, half, countdown, n_prop;
    int i_p[3], i_rpy[3], i_pd[3], i_rpyd[3], i_alpha[MAXR];
    unsigned long long skipped;
    unsigned char *tf_tmpl, *pose_tmpl;
    Py_ssize_t tf_size, pose_size, pose_stamp, pose_vals;
    Py_ssize_t tf_stamp[MAXR + 1], tf_vals[MAXR + 1];
    double psi[MAXR][4];
    double *rowv;                       /* the row as doubles, for the scene */
} ChunkObject;

static void fl_u16(unsigned char *p, uint32_t v) { p[0] = (unsigned char)v; p[1] = (unsigned char)(v >> 8); }
static void fl_u32(unsigned char *p, uint32_t v) { memcpy(p, &v, 4); }   /* x86, i386: LE */
static void fl_u64(unsigned char *p, uint64_t v) { memcpy(p, &v, 8); }
static void fl_f64(unsigned char *p, double v) { memcpy(p, &v, 8); }

/* Room for need bytes in a PyMem buffer of *cap bytes, doubled from first as needed:
 * 0, or -1 with MemoryError set (the chunk here, the telemetry JSON in _shell.c). */
static int buf_reserve(void **buf, Py_ssize_t *cap, Py_ssize_t need, Py_ssize_t first)
{
    if (need <= *cap)
        return 0;
    Py_ssize_t c = *cap ? *cap : first;
    while (c < need)
        c *= 2;
    void *p = PyMem_Realloc(*buf, (size_t)c);
    if (!p) {
        PyErr_NoMemory();
        return -1;
    }
    *buf = p;
    *cap = c;
    return 0;
}

static int chunk_room(ChunkObject *c, Py_ssize_t n)
{
    void *b = c->buf;
    int r = buf_reserve(&b, &c->cap, c->used + n, 65536);
    c->buf = b;
    return r;
}

static int chunk_index(ChunkObject *c, int ch, uint64_t log_ns, Py_ssize_t off)
{
    if (c->idx_n[ch] + 2 > c->idx_cap[ch]) {
        Py_ssize_t cap = c->idx_cap[ch] ? 2 * c->idx_cap[ch] : 2048;
        uint64_t *p = PyMem_Realloc(c->idx[ch], (size_t)cap * sizeof(uint64_t));
        if (!p) {
            PyErr_NoMemory();
            return -1;
        }
        c->idx[ch] = p;
        c->idx_cap[ch] = cap;
    }
    c->idx[ch][c->idx_n[ch]++] = log_ns;
    c->idx[ch][c->idx_n[ch]++] = (uint64_t)off;
    return 0;
}

/* A record's header for data_len bytes on ch (room made by the caller); its offset. */
static Py_ssize_t chunk_head(ChunkObject *c, int ch, uint32_t seq, long long t_ns,
                             Py_ssize_t data_len)
{
    Py_ssize_t off = c->used;
    unsigned char *p = c->buf + off;
    uint64_t log_ns = (uint64_t)(t_ns + c->wall_offset);
    p[0] = 0x05;
    fl_u64(p + 1, (uint64_t)(MSG_HEAD - 9 + data_len));
    fl_u16(p + 9, (uint32_t)ch);
    fl_u32(p + 11, seq);
    fl_u64(p + 15, log_ns);
    fl_u64(p + 23, (uint64_t)t_ns);
    return off;
}

/* Book a record of n bytes at off on ch: the index, the counts, the time range. */
static int chunk_booked(ChunkObject *c, int ch, long long t_ns, Py_ssize_t off, Py_ssize_t n)
{
    uint64_t log_ns = (uint64_t)(t_ns + c->wall_offset);
    if (chunk_index(c, ch, log_ns, off) < 0)
        return -1;
    c->used = off + n;
    if (c->n_msgs == 0)
        c->t_first = log_ns;
    c->t_last = log_ns;
    c->n_msgs++;
    c->count[ch]++;
    return 0;
}

/* A message of raw bytes on ch (FlightLog.write). */
static int chunk_message(ChunkObject *c, int ch, long long t_ns, const void *data,
                         Py_ssize_t len)
{
    if (chunk_room(c, MSG_HEAD + len) < 0)
        return -1;
    uint32_t seq = ++c->seq[ch];
    Py_ssize_t off = chunk_head(c, ch, seq, t_ns, len);
    memcpy(c->buf + off + MSG_HEAD, data, (size_t)len);
    return chunk_booked(c, ch, t_ns, off, MSG_HEAD + len);
}

static void Chunk_dealloc(ChunkObject *c)
{
    PyMem_Free(c->buf);
    for (int k = 0; k <= CH_MAX; k++)
        PyMem_Free(c->idx[k]);
    PyMem_Free(c->tf_tmpl);
    PyMem_Free(c->pose_tmpl);
    PyMem_Free(c->rowv);
    Py_TYPE(c)->tp_free((PyObject *)c);
}

/* Chunk(n_channels, row_channel, n_columns, wall_offset_ns) */
static int Chunk_init(ChunkObject *c, PyObject *args, PyObject *kw)
{
    int n_ch, ch_row, n_cols;
    long long wall;
    if (kw && PyDict_Size(kw)) {
        PyErr_SetString(PyExc_TypeError, "Chunk() takes no keyword arguments");
        return -1;
    }
    if (!PyArg_ParseTuple(args, "iiiL", &n_ch, &ch_row, &n_cols, &wall))
        return -1;
    if (c->rowv) {
        PyErr_SetString(PyExc_RuntimeError, "Chunk: already initialized");
        return -1;
    }
    if (n_ch < 1 || n_ch > CH_MAX || ch_row < 1 || ch_row > n_ch || n_cols < 1 ||
        n_cols > 4096) {
        PyErr_Format(PyExc_ValueError, "Chunk(%d, %d, %d): channels 1..%d, 1..4096 columns",
                     n_ch, ch_row, n_cols, CH_MAX);
        return -1;
    }
    if (!(c->rowv = PyMem_Calloc((size_t)n_cols, sizeof(double)))) {
        PyErr_NoMemory();
        return -1;
    }
    c->n_ch = n_ch;
    c->ch_row = ch_row;
    c->n_cols = n_cols;
    c->wall_offset = wall;
    return 0;
}

static int int_list(PyObject *seq, int *out, int n, int n_cols, const char *what)
{
    PyObject *f = PySequence_Fast(seq, what);
    if (!f)
        return -1;
    if (PySequence_Fast_GET_SIZE(f) != n) {
        Py_DECREF(f);
        PyErr_Format(PyExc_ValueError, "%s: %d items expected", what, n);
        return -1;
    }
    for (int i = 0; i < n; i++) {
        long v = PyLong_AsLong(PySequence_Fast_GET_ITEM(f, i));
        if (v == -1 && PyErr_Occurred()) {
            Py_DECREF(f);
            return -1;
        }
        if (v < 0 || v >= n_cols) {
            Py_DECREF(f);
            PyErr_Format(PyExc_ValueError, "%s: index %ld outside the row", what, v);
            return -1;
        }
        out[i] = (int)v;
    }
    Py_DECREF(f);
    return 0;
}

static unsigned char *bytes_copy(PyObject *o, Py_ssize_t *n)
{
    char *s;
    if (PyBytes_AsStringAndSize(o, &s, n) < 0)
        return NULL;
    unsigned char *p = PyMem_Malloc((size_t)*n ? (size_t)*n : 1);
    if (!p) {
        PyErr_NoMemory();
        return NULL;
    }
    memcpy(p, s, (size_t)*n);
    return p;
}

/* set_scene(tf, pose, ref, every, half, columns, tf_template, tf_offsets, psi,
 *           pose_template, pose_offsets): _Scene's channels, rates, the columns (p 3,
 *           rpy 3, pd 3, rpyd 3, alpha n), TFBuilder's and PoseBuilder's layouts. */
static PyObject *Chunk_set_scene(ChunkObject *c, PyObject *args)
{
    int tf, pose, ref, every, half;
    PyObject *cols, *tf_t, *tf_off, *psi, *pose_t, *pose_off;
    if (!c->rowv) {
        PyErr_SetString(PyExc_RuntimeError, "Chunk: not initialized");
        return NULL;
    }
    if (!PyArg_ParseTuple(args, "iiiiiOSOOSO", &tf, &pose, &ref, &every, &half, &cols,
                          &tf_t, &tf_off, &psi, &pose_t, &pose_off))
        return NULL;
    if (tf < 1 || tf > c->n_ch || pose < 1 || pose > c->n_ch || ref < 1 || ref > c->n_ch ||
        every < 1 || half < 0 || half >= every) {
        PyErr_SetString(PyExc_ValueError, "set_scene: channels or rates out of range");
        return NULL;
    }
    Py_ssize_t ncol = PySequence_Size(cols);
    if (ncol < 0)
        return NULL;
    int n_prop = (int)ncol - 12;
    if (n_prop < 1 || n_prop > MAXR) {
        PyErr_SetString(PyExc_ValueError, "set_scene: 12 + n_prop columns");
        return NULL;
    }
    int ix[12 + MAXR];
    if (int_list(cols, ix, 12 + n_prop, c->n_cols, "set_scene columns") < 0)
        return NULL;
    Py_ssize_t offs[2 * (MAXR + 1)];
    PyObject *f = PySequence_Fast(tf_off, "set_scene tf_offsets");
    if (!f)
        return NULL;
    if (PySequence_Fast_GET_SIZE(f) != 2 * (n_prop + 1)) {
        Py_DECREF(f);
        PyErr_SetString(PyExc_ValueError, "set_scene: (stamp, values) offsets per transform");
        return NULL;
    }
    Py_ssize_t tf_n = PyBytes_GET_SIZE(tf_t), pose_n = PyBytes_GET_SIZE(pose_t);
    for (int i = 0; i < 2 * (n_prop + 1); i++) {
        offs[i] = PyLong_AsSsize_t(PySequence_Fast_GET_ITEM(f, i));
        if ((offs[i] == -1 && PyErr_Occurred()) || offs[i] < 0 ||
            offs[i] + (i % 2 ? 56 : 8) > tf_n) {
            Py_DECREF(f);
            if (!PyErr_Occurred())
                PyErr_SetString(PyExc_ValueError, "set_scene: a tf offset outside the message");
            return NULL;
        }
    }
    Py_DECREF(f);
    double q[4 * MAXR];
    f = PySequence_Fast(psi, "set_scene psi");
    if (!f)
        return NULL;
    if (PySequence_Fast_GET_SIZE(f) != 4 * n_prop) {
        Py_DECREF(f);
        PyErr_SetString(PyExc_ValueError, "set_scene: psi needs 4 floats per group");
        return NULL;
    }
    for (int i = 0; i < 4 * n_prop; i++) {
        q[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(f, i));
        if (q[i] == -1.0 && PyErr_Occurred()) {
            Py_DECREF(f);
            return NULL;
        }
    }
    Py_DECREF(f);
    Py_ssize_t ps, pv;
    if (!PyArg_ParseTuple(pose_off, "nn", &ps, &pv))
        return NULL;
    if (ps < 0 || ps + 8 > pose_n || pv < 0 || pv + 56 > pose_n) {
        PyErr_SetString(PyExc_ValueError, "set_scene: a pose offset outside the message");
        return NULL;
    }
    unsigned char *tt = bytes_copy(tf_t, &tf_n), *pt;
    if (!tt)
        return NULL;
    if (!(pt = bytes_copy(pose_t, &pose_n))) {
        PyMem_Free(tt);
        return NULL;
    }
    PyMem_Free(c->tf_tmpl);
    PyMem_Free(c->pose_tmpl);
    c->tf_tmpl = tt;
    c->pose_tmpl = pt;
    c->tf_size = tf_n;
    c->pose_size = pose_n;
    c->pose_stamp = ps;
    c->pose_vals = pv;
    for (int i = 0; i <= n_prop; i++) {
        c->tf_stamp[i] = offs[2 * i];
        c->tf_vals[i] = offs[2 * i + 1];
    }
    for (int i = 0; i < 3; i++) {
        c->i_p[i] = ix[i];
        c->i_rpy[i] = ix[3 + i];
        c->i_pd[i] = ix[6 + i];
        c->i_rpyd[i] = ix[9 + i];
    }
    for (int i = 0; i < n_prop; i++) {
        c->i_alpha[i] = ix[12 + i];
        memcpy(c->psi[i], q + 4 * i, sizeof(c->psi[i]));
    }
    c->n_prop = n_prop;
    c->ch_tf = tf;
    c->ch_pose = pose;
    c->ch_ref = ref;
    c->every = every;
    c->half = half;
    c->countdown = 1;   /* the first row has its transforms */
    c->scene = 1;
    Py_RETURN_NONE;
}

/* ros2.quat_from_rpy, in its operations' order: (x, y, z, w) */
static void quat_from_rpy_c(double roll, double pitch, double yaw, double *q)
{
    double cr = cos(roll / 2), sr = sin(roll / 2);
    double cp = cos(pitch / 2), sp = sin(pitch / 2);
    double cy = cos(yaw / 2), sy = sin(yaw / 2);
    q[0] = sr * cp * cy - cr * sp * sy;
    q[1] = cr * sp * cy + sr * cp * sy;
    q[2] = cr * cp * sy - sr * sp * cy;
    q[3] = cr * cp * cy + sr * sp * sy;
}

/* ros2.quat_mul(a, b), a b (Hamilton), every term as written there (zeros included) */
static void quat_mul_c(const double *a, const double *b, double *q)
{
    double ax = a[0], ay = a[1], az = a[2], aw = a[3];
    double bx = b[0], by = b[1], bz = b[2], bw = b[3];
    q[0] = aw * bx + ax * bw + ay * bz - az * by;
    q[1] = aw * by - ax * bz + ay * bw + az * bx;
    q[2] = aw * bz + ax * by - ay * bx + az * bw;
    q[3] = aw * bw - ax * bx - ay * by - az * bz;
}

static void stamp_c(unsigned char *p, long long log_ns)
{
    /* divmod(int(t_ns), 10**9): floor division (log_ns >= 0 in practice) */
    long long sec = log_ns / 1000000000LL, nsec = log_ns % 1000000000LL;
    if (nsec < 0) {
        nsec += 1000000000LL;
        sec -= 1;
    }
    int32_t s32 = (int32_t)sec;
    memcpy(p, &s32, 4);
    fl_u32(p + 4, (uint32_t)nsec);
}

static int scene_pose(ChunkObject *c, int ch, long long t_ns, const double *p,
                      const double *rpy)
{
    if (chunk_room(c, MSG_HEAD + c->pose_size) < 0)
        return -1;
    uint32_t seq = ++c->seq[ch];
    Py_ssize_t off = chunk_head(c, ch, seq, t_ns, c->pose_size);
    unsigned char *m = c->buf + off + MSG_HEAD;
    memcpy(m, c->pose_tmpl, (size_t)c->pose_size);
    stamp_c(m + c->pose_stamp, t_ns + c->wall_offset);
    double q[4];
    quat_from_rpy_c(rpy[0], rpy[1], rpy[2], q);
    double v[7] = {p[0], p[1], p[2], q[0], q[1], q[2], q[3]};
    for (int i = 0; i < 7; i++)
        fl_f64(m + c->pose_vals + 8 * i, v[i]);
    return chunk_booked(c, ch, t_ns, off, MSG_HEAD + c->pose_size);
}

static int scene_tf(ChunkObject *c, long long t_ns, const double *p, const double *rpy,
                    const double *alpha)
{
    int ch = c->ch_tf;
    if (chunk_room(c, MSG_HEAD + c->tf_size) < 0)
        return -1;
    uint32_t seq = ++c->seq[ch];
    Py_ssize_t off = chunk_head(c, ch, seq, t_ns, c->tf_size);
    unsigned char *m = c->buf + off + MSG_HEAD;
    memcpy(m, c->tf_tmpl, (size_t)c->tf_size);
    long long log_ns = t_ns + c->wall_offset;
    double q[4];
    quat_from_rpy_c(rpy[0], rpy[1], rpy[2], q);
    stamp_c(m + c->tf_stamp[0], log_ns);
    double v[7] = {p[0], p[1], p[2], q[0], q[1], q[2], q[3]};
    for (int i = 0; i < 7; i++)
        fl_f64(m + c->tf_vals[0] + 8 * i, v[i]);
    for (int k = 0; k < c->n_prop; k++) {
        double qx[4] = {sin(alpha[k] / 2), 0.0, 0.0, cos(alpha[k] / 2)}, qk[4];
        quat_mul_c(c->psi[k], qx, qk);
        stamp_c(m + c->tf_stamp[1 + k], log_ns);
        /* translation: the template's (the arm), rotation: qk */
        for (int i = 0; i < 4; i++)
            fl_f64(m + c->tf_vals[1 + k] + 24 + 8 * i, qk[i]);
    }
    return chunk_booked(c, ch, t_ns, off, MSG_HEAD + c->tf_size);
}

/* _Scene.write's decisions, on the row just written */
static int scene_row(ChunkObject *c, long long t_ns)
{
    int cd = --c->countdown;
    if (cd != c->half && cd > 0)
        return 0;
    const double *r = c->rowv;
    double p[3], rpy[3];
    for (int i = 0; i < 3; i++) {
        p[i] = r[c->i_p[i]];
        rpy[i] = r[c->i_rpy[i]];
    }
    /* math.isfinite(sum(p) + sum(rpy)): Python's sum from 0, left to right */
    double fin = ((0.0 + p[0]) + p[1] + p[2]) + ((0.0 + rpy[0]) + rpy[1] + rpy[2]);
    if (cd == c->half) {
        if (isfinite(fin) && scene_pose(c, c->ch_pose, t_ns, p, rpy) < 0)
            return -1;
        double pd[3], rpyd[3];
        for (int i = 0; i < 3; i++) {
            pd[i] = r[c->i_pd[i]];
            rpyd[i] = r[c->i_rpyd[i]];
        }
        double fd = ((0.0 + pd[0]) + pd[1] + pd[2]) + ((0.0 + rpyd[0]) + rpyd[1] + rpyd[2]);
        if (isfinite(fd) && scene_pose(c, c->ch_ref, t_ns, pd, rpyd) < 0)
            return -1;
    }
    if (cd <= 0) {
        c->countdown = c->every;
        if (!isfinite(fin)) {
            c->skipped++;
            return 0;
        }
        double alpha[MAXR];
        for (int k = 0; k < c->n_prop; k++) {
            double a = r[c->i_alpha[k]];
            alpha[k] = isfinite(a) ? a : 0.0;
        }
        if (scene_tf(c, t_ns, p, rpy, alpha) < 0)
            return -1;
    }
    return 0;
}

/* Python's struct 'd' of a value: PyFloat_AsDouble (floats, ints, IntEnum members). */
static int row_values(ChunkObject *c, PyObject *const *items, Py_ssize_t n, Py_ssize_t at)
{
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *o = items[i];
        double v = PyFloat_CheckExact(o) ? PyFloat_AS_DOUBLE(o) : PyFloat_AsDouble(o);
        if (v == -1.0 && PyErr_Occurred()) {
            if (PyErr_ExceptionMatches(PyExc_TypeError)) {
                PyErr_Clear();
                PyErr_Format(PyExc_TypeError, "row value %zd: required argument is not a "
                             "float", at + i);
            }
            return -1;
        }
        c->rowv[at + i] = v;
    }
    return 0;
}

/* The row record from c->rowv, then the scene if due. */
static int chunk_row_out(ChunkObject *c, long long t_ns)
{
    Py_ssize_t len = 4 + 8 * (Py_ssize_t)c->n_cols;
    if (chunk_room(c, MSG_HEAD + len) < 0)
        return -1;
    c->rows++;
    Py_ssize_t off = chunk_head(c, c->ch_row, (uint32_t)(c->rows & 0xFFFFFFFFu), t_ns, len);
    unsigned char *m = c->buf + off + MSG_HEAD;
    m[0] = 0x00; m[1] = 0x01; m[2] = 0x00; m[3] = 0x00;
    memcpy(m + 4, c->rowv, 8 * (size_t)c->n_cols);   /* x86 doubles are LE */
    if (chunk_booked(c, c->ch_row, t_ns, off, MSG_HEAD + len) < 0)
        return -1;
    return c->scene ? scene_row(c, t_ns) : 0;
}

/* Split row(t_ns, values, *extra) arguments: values a tuple or list, extra numbers. */
static int row_args(ChunkObject *c, PyObject *values, PyObject *const *extra, Py_ssize_t n_extra)
{
    PyObject *f = PySequence_Fast(values, "row values must be a sequence");
    if (!f)
        return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(f);
    if (n + n_extra != c->n_cols) {
        Py_DECREF(f);
        PyErr_Format(PyExc_ValueError, "row: %zd values for %d columns", n + n_extra,
                     c->n_cols);
        return -1;
    }
    int r = row_values(c, PySequence_Fast_ITEMS(f), n, 0);
    Py_DECREF(f);
    if (r < 0)
        return -1;
    return row_values(c, extra, n_extra, n);
}

static int need_init(ChunkObject *c)
{
    if (!c->rowv) {
        PyErr_SetString(PyExc_RuntimeError, "Chunk: not initialized");
        return -1;
    }
    return 0;
}

/* row(t_ns, values, *extra): FlightLog.append(t_ns, (*values, *extra)) */
static PyObject *Chunk_row(ChunkObject *c, PyObject *const *args, Py_ssize_t nargs)
{
    if (need_init(c) < 0)
        return NULL;
    if (nargs < 2) {
        PyErr_SetString(PyExc_TypeError, "row(t_ns, values, *extra)");
        return NULL;
    }
    long long t_ns = PyLong_AsLongLong(args[0]);
    if (t_ns == -1 && PyErr_Occurred())
        return NULL;
    if (row_args(c, args[1], args + 2, nargs - 2) < 0 || chunk_row_out(c, t_ns) < 0)
        return NULL;
    Py_RETURN_NONE;
}

/* message(channel, t_ns, data): FlightLog.write */
static PyObject *Chunk_message(ChunkObject *c, PyObject *const *args, Py_ssize_t nargs)
{
    if (need_init(c) < 0)
        return NULL;
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "message(channel, t_ns, data)");
        return NULL;
    }
    long ch = PyLong_AsLong(args[0]);
    long long t_ns = PyLong_AsLongLong(args[1]);
    if (PyErr_Occurred())
        return NULL;
    if (ch < 1 || ch > c->n_ch || ch == c->ch_row) {
        PyErr_Format(PyExc_ValueError, "channel %ld: not a declared message channel", ch);
        return NULL;
    }
    Py_buffer v;
    if (PyObject_GetBuffer(args[2], &v, PyBUF_SIMPLE) < 0)
        return NULL;
    int r = chunk_message(c, (int)ch, t_ns, v.buf, v.len);
    PyBuffer_Release(&v);
    if (r < 0)
        return NULL;
    Py_RETURN_NONE;
}

/* -- core_io (corelog.encode) ---------------------------------------------------------- */

typedef struct {
    unsigned char *p;       /* message data start (the CDR header) */
    Py_ssize_t n, cap;      /* bytes written, room */
} Cdr;

static int cdr_grow(ChunkObject *c, Cdr *w, Py_ssize_t more)
{
    if (w->n + more <= w->cap)
        return 0;
    Py_ssize_t start = w->p - c->buf;
    Py_ssize_t cap = w->cap;
    while (cap < w->n + more)
        cap = 2 * cap + 64;
    if (chunk_room(c, start + cap - c->used) < 0)  /* room beyond the record's header */
        return -1;
    w->p = c->buf + start;
    w->cap = cap;
    return 0;
}

static int cdr_pad(ChunkObject *c, Cdr *w, int align)
{
    Py_ssize_t r = (w->n - 4) % align;
    if (r) {
        if (cdr_grow(c, w, align - r) < 0)
            return -1;
        memset(w->p + w->n, 0, (size_t)(align - r));
        w->n += align - r;
    }
    return 0;
}

static int cdr_u32(ChunkObject *c, Cdr *w, uint32_t v)
{
    if (cdr_grow(c, w, 4) < 0)
        return -1;
    fl_u32(w->p + w->n, v);
    w->n += 4;
    return 0;
}

/* corelog._chunks: (t_ns, data) items as int64[] times, uint32[] lengths, uint8[] data */
static int cdr_items(ChunkObject *c, Cdr *w, PyObject *items)
{
    if (!PyList_Check(items)) {
        PyErr_SetString(PyExc_TypeError, "core_io: the reads must be lists of (t_ns, bytes)");
        return -1;
    }
    Py_ssize_t n = PyList_GET_SIZE(items);
    Py_buffer views[64];
    if (n > 64) {
        PyErr_SetString(PyExc_ValueError, "core_io: more than 64 reads in a tick");
        return -1;
    }
    long long times[64];
    Py_ssize_t total = 0, got = 0;
    int r = -1;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *it = PyList_GET_ITEM(items, i);
        if (!PyTuple_Check(it) || PyTuple_GET_SIZE(it) != 2) {
            PyErr_SetString(PyExc_TypeError, "core_io: a read is not a (t_ns, bytes) pair");
            goto done;
        }
        times[i] = PyLong_AsLongLong(PyTuple_GET_ITEM(it, 0));
        if (times[i] == -1 && PyErr_Occurred())
            goto done;
        if (PyObject_GetBuffer(PyTuple_GET_ITEM(it, 1), &views[i], PyBUF_SIMPLE) < 0)
            goto done;
        got++;
        total += views[i].len;
    }
    if (total > 0xFFFFFFFFLL) {
        PyErr_SetString(PyExc_ValueError, "core_io: reads too long");
        goto done;
    }
    if (cdr_pad(c, w, 4) < 0 || cdr_u32(c, w, (uint32_t)n) < 0)
        goto done;
    if (n) {
        if (cdr_pad(c, w, 8) < 0 || cdr_grow(c, w, 8 * n) < 0)
            goto done;
        for (Py_ssize_t i = 0; i < n; i++)
            fl_u64(w->p + w->n + 8 * i, (uint64_t)times[i]);
        w->n += 8 * n;
    }
    if (cdr_u32(c, w, (uint32_t)n) < 0)
        goto done;
    if (n) {
        if (cdr_grow(c, w, 4 * n) < 0)
            goto done;
        for (Py_ssize_t i = 0; i < n; i++)
            fl_u32(w->p + w->n + 4 * i, (uint32_t)views[i].len);
        w->n += 4 * n;
    }
    if (cdr_u32(c, w, (uint32_t)total) < 0 || cdr_grow(c, w, total) < 0)
        goto done;
    for (Py_ssize_t i = 0; i < n; i++) {
        memcpy(w->p + w->n, views[i].buf, (size_t)views[i].len);
        w->n += views[i].len;
    }
    r = 0;
done:
    for (Py_ssize_t i = 0; i < got; i++)
        PyBuffer_Release(&views[i]);
    return r;
}

static int cdr_raw(ChunkObject *c, Cdr *w, PyObject *o, int nul)
{
    Py_buffer v;
    if (PyObject_GetBuffer(o, &v, PyBUF_SIMPLE) < 0)
        return -1;
    int r = -1;
    if (cdr_pad(c, w, 4) < 0 || cdr_u32(c, w, (uint32_t)(v.len + nul)) < 0 ||
        cdr_grow(c, w, v.len + nul) < 0)
        goto done;
    memcpy(w->p + w->n, v.buf, (size_t)v.len);
    w->n += v.len;
    if (nul)
        w->p[w->n++] = 0;
    r = 0;
done:
    PyBuffer_Release(&v);
    return r;
}

/* core_io(channel, t_ns, tick, missed, uc_written, imu, uc, mocap, other, uc_tx):
 * FlightLog.write(channel, t_ns, corelog.encode(...)); other: the JSON of the links and
 * requests (b"" when there are none), without its NUL. */
static PyObject *Chunk_core_io(ChunkObject *c, PyObject *const *args, Py_ssize_t nargs)
{
    if (need_init(c) < 0)
        return NULL;
    if (nargs != 10) {
        PyErr_SetString(PyExc_TypeError, "core_io(channel, t_ns, tick, missed, uc_written, "
                        "imu, uc, mocap, other, uc_tx)");
        return NULL;
    }
    long ch = PyLong_AsLong(args[0]);
    long long t_ns = PyLong_AsLongLong(args[1]), tick = PyLong_AsLongLong(args[2]);
    long missed = PyLong_AsLong(args[3]), written = PyLong_AsLong(args[4]);
    if (PyErr_Occurred())
        return NULL;
    if (ch < 1 || ch > c->n_ch || ch == c->ch_row) {
        PyErr_Format(PyExc_ValueError, "channel %ld: not a declared message channel", ch);
        return NULL;
    }
    if (missed < INT32_MIN || missed > INT32_MAX || written < INT32_MIN || written > INT32_MAX) {
        PyErr_SetString(PyExc_OverflowError, "core_io: missed or uc_written beyond int32");
        return NULL;
    }
    Py_ssize_t start = c->used;
    if (chunk_room(c, MSG_HEAD + 256) < 0)
        return NULL;
    Cdr w = {c->buf + start + MSG_HEAD, 0, 256};
    unsigned char *h = w.p;
    h[0] = 0x00; h[1] = 0x01; h[2] = 0x00; h[3] = 0x00;
    fl_u64(h + 4, (uint64_t)t_ns);
    fl_u64(h + 12, (uint64_t)tick);
    int32_t m32 = (int32_t)missed, w32 = (int32_t)written;
    memcpy(h + 20, &m32, 4);
    memcpy(h + 24, &w32, 4);
    w.n = 28;
    if (cdr_items(c, &w, args[5]) < 0 || cdr_items(c, &w, args[6]) < 0 ||
        cdr_items(c, &w, args[7]) < 0 || cdr_raw(c, &w, args[8], 1) < 0 ||
        cdr_raw(c, &w, args[9], 0) < 0)
        return NULL;   /* c->used unchanged: nothing booked */
    uint32_t seq = ++c->seq[ch];
    Py_ssize_t off = chunk_head(c, (int)ch, seq, t_ns, w.n);
    if (chunk_booked(c, (int)ch, t_ns, off, MSG_HEAD + w.n) < 0)
        return NULL;
    Py_RETURN_NONE;
}

/* take(): None if empty, else (records, ((channel, index), ...), n_msgs, t_first, t_last):
 * the chunk's records as bytes and each channel's MessageIndex entries (u64 log_time,
 * u64 offset pairs), channels in order; the chunk is empty after. */
static PyObject *Chunk_take(ChunkObject *c, PyObject *unused)
{
    if (need_init(c) < 0)
        return NULL;
    if (c->n_msgs == 0)
        Py_RETURN_NONE;
    PyObject *rec = PyBytes_FromStringAndSize((const char *)c->buf, c->used);
    if (!rec)
        return NULL;
    int n_idx = 0;
    for (int k = 1; k <= c->n_ch; k++)
        n_idx += c->idx_n[k] > 0;
    PyObject *idx = PyTuple_New(n_idx);
    if (!idx) {
        Py_DECREF(rec);
        return NULL;
    }
    for (int k = 1, j = 0; k <= c->n_ch; k++) {
        if (!c->idx_n[k])
            continue;
        PyObject *b = PyBytes_FromStringAndSize((const char *)c->idx[k],
                                                (Py_ssize_t)(c->idx_n[k] * sizeof(uint64_t)));
        PyObject *pair = tuple_of(2, (PyObject *[]){PyLong_FromLong(k), b});
        if (!pair) {
            Py_DECREF(rec);
            Py_DECREF(idx);
            return NULL;
        }
        PyTuple_SET_ITEM(idx, j++, pair);
    }
    PyObject *out = tuple_of(5, (PyObject *[]){rec, idx, PyLong_FromSsize_t(c->n_msgs),
                                               PyLong_FromUnsignedLongLong(c->t_first),
                                               PyLong_FromUnsignedLongLong(c->t_last)});
    if (!out)
        return NULL;
    c->used = 0;
    c->n_msgs = 0;
    for (int k = 1; k <= c->n_ch; k++)
        c->idx_n[k] = 0;
    return out;
}

static PyObject *Chunk_counts(ChunkObject *c, PyObject *unused)
{
    if (need_init(c) < 0)
        return NULL;
    PyObject *t = PyTuple_New(c->n_ch + 1);
    if (!t)
        return NULL;
    for (int k = 0; k <= c->n_ch; k++) {
        PyObject *v = PyLong_FromUnsignedLongLong(c->count[k]);
        if (!v) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, k, v);
    }
    return t;
}

static PyObject *Chunk_get_n_msgs(ChunkObject *c, void *u) { return PyLong_FromSsize_t(c->n_msgs); }
static PyObject *Chunk_get_used(ChunkObject *c, void *u) { return PyLong_FromSsize_t(c->used); }
static PyObject *Chunk_get_rows(ChunkObject *c, void *u) { return PyLong_FromUnsignedLongLong(c->rows); }
static PyObject *Chunk_get_skipped(ChunkObject *c, void *u) { return PyLong_FromUnsignedLongLong(c->skipped); }

static PyGetSetDef Chunk_getset[] = {
    {"n_msgs", (getter)Chunk_get_n_msgs, NULL, "records in the chunk", NULL},
    {"used", (getter)Chunk_get_used, NULL, "bytes of records in the chunk", NULL},
    {"rows", (getter)Chunk_get_rows, NULL, "rows written in all", NULL},
    {"skipped", (getter)Chunk_get_skipped, NULL, "scene rows whose estimate was not finite", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyMethodDef Chunk_methods[] = {
    {"set_scene", (PyCFunction)Chunk_set_scene, METH_VARARGS,
     "set_scene(tf, pose, ref, every, half, columns, tf_template, tf_offsets, psi, "
     "pose_template, pose_offsets): the scene channels made from the rows."},
    {"row", (PyCFunction)(void (*)(void))Chunk_row, METH_FASTCALL,
     "row(t_ns, values, *extra): one row record (and the scene when due)."},
    {"message", (PyCFunction)(void (*)(void))Chunk_message, METH_FASTCALL,
     "message(channel, t_ns, data): one record of encoded bytes."},
    {"core_io", (PyCFunction)(void (*)(void))Chunk_core_io, METH_FASTCALL,
     "core_io(channel, t_ns, tick, missed, uc_written, imu, uc, mocap, other, uc_tx): the "
     "tick's core_io record (corelog.encode)."},
    {"take", (PyCFunction)Chunk_take, METH_NOARGS,
     "take(): (records, ((channel, index), ...), n_msgs, t_first, t_last), or None."},
    {"counts", (PyCFunction)Chunk_counts, METH_NOARGS,
     "Messages per channel so far (index 0 unused)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject ChunkType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.Chunk",
    .tp_basicsize = sizeof(ChunkObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Chunk(n_channels, row_channel, n_columns, wall_offset_ns): a flight log "
              "chunk's records made in C (holofc/_flightlog.c).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Chunk_init,
    .tp_dealloc = (destructor)Chunk_dealloc,
    .tp_methods = Chunk_methods,
    .tp_getset = Chunk_getset,
};

static int flightlog_init_module(PyObject *m)
{
    if (PyType_Ready(&ChunkType) < 0)
        return -1;
    Py_INCREF(&ChunkType);
    if (PyModule_AddObject(m, "Chunk", (PyObject *)&ChunkType) < 0) {
        Py_DECREF(&ChunkType);
        return -1;
    }
    return 0;
}
