/* holofc/_native_src/model_decoupling.c: the decoupling map (14)-(15), (24)
 * (mirrors holofc/model/decoupling.py; included by module.c, one translation unit). */

/* ---------------------------------------------------------------------- Decoupling */

typedef struct {
    PyObject_HEAD
    int n;
    double z0[MAXR][3], y0[MAXR][3], oz0[MAXR][3], oy0[MAXR][3], sigma[MAXR];
    double c3, c2, c1, d3, d2, d1;
    double ix, iy, iz, inv_m, gW[3];
} DecObject;

static int Dec_init(DecObject *self, PyObject *args, PyObject *kw)
{
    PyObject *rotors, *cT, *cQ, *IBi, *gW;
    double inv_m;
    if (!PyArg_ParseTuple(args, "OOOOdO", &rotors, &cT, &cQ, &IBi, &inv_m, &gW))
        return -1;
    double r[MAXR][16];
    int n = read_records(rotors, 13, r);
    if (n < 0)
        return -1;
    for (int i = 0; i < n; i++) {
        for (int k = 0; k < 3; k++) {
            self->z0[i][k] = r[i][k];
            self->y0[i][k] = r[i][3 + k];
            self->oz0[i][k] = r[i][6 + k];
            self->oy0[i][k] = r[i][9 + k];
        }
        self->sigma[i] = r[i][12];
    }
    self->n = n;
    double t[3], q[3], ib[3];
    if (read_doubles(cT, t, 3, "c_T") < 0 || read_doubles(cQ, q, 3, "c_Q") < 0 ||
        read_doubles(IBi, ib, 3, "I_B_inv") < 0 || read_doubles(gW, self->gW, 3, "g_W") < 0)
        return -1;
    self->c3 = t[0], self->c2 = t[1], self->c1 = t[2];
    self->d3 = q[0], self->d2 = q[1], self->d1 = q[2];
    self->ix = ib[0], self->iy = ib[1], self->iz = ib[2];
    self->inv_m = inv_m;
    return 0;
}

/* update(alpha, w, R_WB, omega_B, out): Decoupling.update.  out (flat float64):
 * A (6 x 2n, row-major) | b (6) | p_ddot_W (3) | omega_dot_B (3) | F_B (3) | tau_B (3). */
static void dec_update_core(const DecObject *self, const double *alpha, const double *w,
                            const double *R, const double *om, double *o)
{
    int n = self->n, m = 2 * n;
    double r00 = R[0], r01 = R[1], r02 = R[2], r10 = R[3], r11 = R[4], r12 = R[5];
    double r20 = R[6], r21 = R[7], r22 = R[8];
    double c3 = self->c3, c2 = self->c2, c1 = self->c1, d3 = self->d3, d2 = self->d2,
           d1 = self->d1;
    double ix = self->ix, iy = self->iy, iz = self->iz;
    double im = self->inv_m;
    double *A0 = o, *A1 = o + m, *A2 = o + 2 * m, *A3 = o + 3 * m, *A4 = o + 4 * m,
           *A5 = o + 5 * m;
    double Fx = 0, Fy = 0, Fz = 0, Tx = 0, Ty = 0, Tz = 0;
    for (int i = 0; i < n; i++) {
        const double *z0 = self->z0[i], *y0 = self->y0[i], *oz0 = self->oz0[i],
                     *oy0 = self->oy0[i];
        double sg = self->sigma[i];
        double c = cos(alpha[i]), s = sin(alpha[i]);
        double wi = w[i];
        double a = fabs(wi);
        double sgn = wi >= 0.0 ? 1.0 : -1.0;
        double st = sg * sgn * ((c3 * a + c2) * a + c1) * a;  /* sigma t(w), (25) */
        double skf = sg * ((3.0 * c3 * a + 2.0 * c2) * a + c1); /* sigma k_f(w) */
        double d = sgn * ((d3 * a + d2) * a + d1) * a;        /* d(w), (26) */
        double km = (3.0 * d3 * a + 2.0 * d2) * a + d1;       /* k_m(w) */
        double zx = z0[0] * c + y0[0] * s;
        double zy = z0[1] * c + y0[1] * s;
        double zz = z0[2] * c + y0[2] * s;
        double dzx = y0[0] * c - z0[0] * s;
        double dzy = y0[1] * c - z0[1] * s;
        double dzz = y0[2] * c - z0[2] * s;
        double ozx = oz0[0] * c + oy0[0] * s;
        double ozy = oz0[1] * c + oy0[1] * s;
        double ozz = oz0[2] * c + oy0[2] * s;
        double odx = oy0[0] * c - oz0[0] * s;
        double ody = oy0[1] * c - oz0[1] * s;
        double odz = oy0[2] * c - oz0[2] * s;
        Fx += st * zx;
        Fy += st * zy;
        Fz += st * zz;
        Tx += st * ozx - d * zx;
        Ty += st * ozy - d * zy;
        Tz += st * ozz - d * zz;
        double ux = zx * skf * im, uy = zy * skf * im, uz = zz * skf * im;
        A0[i] = r00 * ux + r01 * uy + r02 * uz;
        A1[i] = r10 * ux + r11 * uy + r12 * uz;
        A2[i] = r20 * ux + r21 * uy + r22 * uz;
        A3[i] = ix * (ozx * skf - zx * km);
        A4[i] = iy * (ozy * skf - zy * km);
        A5[i] = iz * (ozz * skf - zz * km);
        ux = dzx * st * im, uy = dzy * st * im, uz = dzz * st * im;
        int j = n + i;
        A0[j] = r00 * ux + r01 * uy + r02 * uz;
        A1[j] = r10 * ux + r11 * uy + r12 * uz;
        A2[j] = r20 * ux + r21 * uy + r22 * uz;
        A3[j] = ix * (odx * st - dzx * d);
        A4[j] = iy * (ody * st - dzy * d);
        A5[j] = iz * (odz * st - dzz * d);
    }
    double wx = om[0], wy = om[1], wz = om[2];
    double cx = wy * Fz - wz * Fy, cy = wz * Fx - wx * Fz, cz = wx * Fy - wy * Fx;
    double *b = o + 6 * m, *pdd = b + 6, *od = pdd + 3, *F = od + 3, *T = F + 3;
    b[0] = (r00 * cx + r01 * cy + r02 * cz) * im;
    b[1] = (r10 * cx + r11 * cy + r12 * cz) * im;
    b[2] = (r20 * cx + r21 * cy + r22 * cz) * im;
    b[3] = b[4] = b[5] = 0.0;
    pdd[0] = self->gW[0] + (r00 * Fx + r01 * Fy + r02 * Fz) * im;
    pdd[1] = self->gW[1] + (r10 * Fx + r11 * Fy + r12 * Fz) * im;
    pdd[2] = self->gW[2] + (r20 * Fx + r21 * Fy + r22 * Fz) * im;
    od[0] = ix * Tx, od[1] = iy * Ty, od[2] = iz * Tz;
    F[0] = Fx, F[1] = Fy, F[2] = Fz;
    T[0] = Tx, T[1] = Ty, T[2] = Tz;
}

static PyObject *Dec_update(DecObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "update") < 0)
        return NULL;
    int n = self->n, m = 2 * n;
    double alpha[MAXR], w[MAXR], R[9], om[3];
    if (read_doubles(args[0], alpha, n, "alpha") < 0 || read_doubles(args[1], w, n, "w") < 0 ||
        read_doubles(args[2], R, 9, "R_WB") < 0 || read_doubles(args[3], om, 3, "omega_B") < 0)
        return NULL;
    Py_buffer vo;
    double *o = get_out(args[4], &vo, 6 * m + 18, "out");
    if (!o)
        return NULL;
    dec_update_core(self, alpha, w, R, om, o);
    PyBuffer_Release(&vo);
    Py_RETURN_NONE;
}

static PyMethodDef Dec_methods[] = {
    {"update", (PyCFunction)(void (*)(void))Dec_update, METH_FASTCALL,
     "update(alpha, w, R_WB, omega_B, out): A, b (14)-(15), (24), F_B, tau_B into out."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject DecType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.Decoupling",
    .tp_basicsize = sizeof(DecObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Decoupling(rotors, c_T, c_Q, I_B_inv_diag, inv_m, g_W): A, b of (14)-(15).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Dec_init,
    .tp_methods = Dec_methods,
};
