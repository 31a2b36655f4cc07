/*
 * runtime._mpc_step: the Laguerre MPC kernel's per-cycle arithmetic around its QP, in C.
 *
 * Why by hand, as for the LTI step (runtime/_lti_step.c): the arithmetic around the QP is a
 * few thousand flops (three small matrix-vector products, the m-output limit checks), and from
 * Python every numpy call costs 0.4-0.6 us of dispatch whatever its size, so the numpy cycle
 * (about 25 calls) spent ~20 us on ~1 us of work, four times the warm DAQP solve it wraps.
 * No library offers small products bound to preallocated buffers at a call cost below that
 * (BLAS only through numpy's dispatch; a JIT would put a compiler in the runtime). The QP itself
 * stays with DAQP, called from Python: this file never sees the solver.
 *
 * The step object holds views of the kernel's own numpy buffers (runtime/mpc.py, which documents the
 * equations and has the same three operations in numpy for a tree without this module):
 *
 *   pre(y, r, initialized)   z = [xp; y - y0; r - y0] (xp = [0; y - y0] before the first commit),
 *                            [f; xf] = G z, [lo; hi] = T u(k-1) + b0, then the output-band rows
 *                            (the last band_rows of lo and of hi) less p = P_y xf, which the
 *                            estimate moves: y_min - y0 - P_y xf <= M_y eta <= y_max - y0 - P_y xf;
 *   accept(x)                du = L0 x; True if |du| <= du_max and u_min <= u(k-1) + du <= u_max
 *                            hold to tolerance (NaN fails), then du clamped into the rate and
 *                            absolute limits, u_raw = u(k-1) + du, eta_step = x; False leaves
 *                            the unclamped du for the kernel's fallback (numpy, rare);
 *   commit(u_applied, stepped)  du_a = u_applied - u(k-1) (non-finite entries 0),
 *                            u(k-1) += du_a; if stepped: xp = [A, B] [xf; du_a], eta_plan = eta_step.
 *
 * No allocation, bounded work, no Python object created per call except the returned bool or
 * None. Summation is left to right over each row: results equal numpy's to rounding (~1e-16
 * relative; BLAS sums in SIMD lanes), not bit for bit; the bounds are exact either way (one
 * non-zero term per row).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

/* A loop controller is small; the bound keeps every size product far from overflow. */
#define MAX_DIM 4096
#define HELD 15 /* the views a working step object holds */

typedef struct {
    PyObject_HEAD
    Py_ssize_t n, na, q, m, ne, nb, nbr; /* plant states, augmented states, CVs, MVs, eta, bound rows, band rows */
    Py_buffer G, T, b0, AB, L0, y0, limits, P_y, z, w, bounds, u_prev, du, u_raw, eta;
    int held;                        /* how many of the views above are held (for dealloc) */
} MpcStep;

#include "_step_buffers.h" /* is_float64, hold, Vec, borrow, item, module_with_type: shared by the compiled parts */

/* out[i] = sum_j M[i, j] x[j], left to right, M row-major rows x cols. */
static inline void
matvec(double *out, const double *M, const double *x, Py_ssize_t rows, Py_ssize_t cols)
{
    for (Py_ssize_t i = 0; i < rows; i++) {
        const double *row = M + i * cols;
        double acc = 0.0;
        for (Py_ssize_t j = 0; j < cols; j++) {
            acc += row[j] * x[j];
        }
        out[i] = acc;
    }
}

static Py_buffer **
views(MpcStep *self, Py_buffer **out)
{
    Py_buffer *all[HELD] = {&self->G, &self->T, &self->b0, &self->AB, &self->L0, &self->y0,
                            &self->limits, &self->P_y, &self->z, &self->w, &self->bounds,
                            &self->u_prev, &self->du, &self->u_raw, &self->eta};
    memcpy(out, all, sizeof(all));
    return out;
}

/* Back to the empty object: no views held, every size zero (the operations then refuse). */
static void
step_release(MpcStep *self)
{
    Py_buffer *all[HELD];
    views(self, all);
    for (int i = 0; i < self->held; i++) {
        PyBuffer_Release(all[i]);
    }
    self->held = 0;
    self->n = self->na = self->q = self->m = self->ne = self->nb = self->nbr = 0;
}

static int
ready(const MpcStep *self)
{
    if (self->held != HELD) {
        PyErr_SetString(PyExc_RuntimeError, "MpcStep: not initialized (or its initialization failed)");
        return 0;
    }
    return 1;
}

/* What every operation checks first: its argument count, then a working object. */
static int
callable(const MpcStep *self, Py_ssize_t nargs, Py_ssize_t expected, const char *usage)
{
    if (nargs != expected) {
        PyErr_SetString(PyExc_TypeError, usage);
        return 0;
    }
    return ready(self);
}

static void
step_dealloc(MpcStep *self)
{
    step_release(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int
step_init(MpcStep *self, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {"n", "q", "m", "n_eta", "bound_rows", "band_rows", "G", "T", "b0",
                             "AB", "L0", "y0", "limits", "P_y", "z", "w", "bounds", "u_prev", "du",
                             "u_raw", "eta", NULL};
    Py_ssize_t n, q, m, ne, nb, nbr;
    PyObject *obj[HELD];
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "nnnnnnOOOOOOOOOOOOOOO", kwlist, &n, &q, &m, &ne,
                                     &nb, &nbr, &obj[0], &obj[1], &obj[2], &obj[3], &obj[4],
                                     &obj[5], &obj[6], &obj[7], &obj[8], &obj[9], &obj[10],
                                     &obj[11], &obj[12], &obj[13], &obj[14])) {
        return -1;
    }
    step_release(self);
    if (n < 0 || q < 1 || m < 1 || ne < 1 || nb < 0 || nbr < 0 || n > MAX_DIM || q > MAX_DIM
        || m > MAX_DIM || ne > MAX_DIM || nb > MAX_DIM || nb % 2 != 0 || 2 * nbr > nb) {
        PyErr_Format(PyExc_ValueError, "n, q, m, n_eta, bound_rows, band_rows must lie in 0..%d "
                     "(q, m, n_eta >= 1; bound_rows even, at least twice band_rows)", MAX_DIM);
        return -1;
    }
    const Py_ssize_t na = n + q;
    const Py_ssize_t count[HELD] = {
        (ne + na) * (na + 2 * q), /* G */
        nb * m,                   /* T */
        nb,                       /* b0 */
        na * (na + m),            /* AB */
        m * ne,                   /* L0 */
        q,                        /* y0 */
        6 * m,                    /* limits: du, u lower, u upper with tolerance; du_max, u_min, u_max */
        nbr * na,                 /* P_y */
        na + 2 * q,               /* z = [xp; y - y0; r - y0] */
        ne + na + m + nbr,        /* w = [f; xf; du_applied; P_y xf] */
        nb,                       /* bounds = [lo; hi] */
        m,                        /* u_prev */
        m,                        /* du */
        m,                        /* u_raw */
        2 * ne,                   /* eta = [eta_step; eta_plan] */
    };
    static const int writable[HELD] = {0, 0, 0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1};
    static const char *names[HELD] = {"G", "T", "b0", "AB", "L0", "y0", "limits", "P_y", "z", "w",
                                      "bounds", "u_prev", "du", "u_raw", "eta"};
    Py_buffer *all[HELD];
    views(self, all);
    for (int i = 0; i < HELD; i++) {
        if (hold(obj[i], all[i], count[i], writable[i], names[i]) < 0) {
            step_release(self);
            return -1;
        }
        self->held = i + 1;
    }
    self->n = n; /* only now: an object whose buffers failed keeps sizes zero */
    self->na = na;
    self->q = q;
    self->m = m;
    self->ne = ne;
    self->nb = nb;
    self->nbr = nbr;
    return 0;
}

/* pre(y, r, initialized): the estimator's measurement update, the QP vector and the bounds. */
static PyObject *
step_pre(MpcStep *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!callable(self, nargs, 3, "pre(y, r, initialized) takes three arguments")) {
        return NULL;
    }
    const Py_ssize_t n = self->n, na = self->na, q = self->q, m = self->m, ne = self->ne;
    Vec y, r;
    if (borrow(args[0], &y, q, "y") < 0 || borrow(args[1], &r, q, "r") < 0) {
        return NULL;
    }
    const int initialized = PyObject_IsTrue(args[2]);
    if (initialized < 0) {
        return NULL;
    }
    double *z = self->z.buf, *w = self->w.buf, *bounds = self->bounds.buf;
    const double *y0 = self->y0.buf, *u_prev = self->u_prev.buf, *b0 = self->b0.buf;
    for (Py_ssize_t j = 0; j < q; j++) {
        z[na + j] = item(&y, j) - y0[j];
        z[na + q + j] = item(&r, j) - y0[j];
    }
    if (!initialized) { /* the prior: the plant at rest at this measurement */
        memset(z, 0, (size_t)n * sizeof(double));
        memcpy(z + n, z + na, (size_t)q * sizeof(double));
    }
    matvec(w, self->G.buf, z, ne + na, na + 2 * q);
    matvec(bounds, self->T.buf, u_prev, self->nb, m);
    for (Py_ssize_t i = 0; i < self->nb; i++) {
        bounds[i] += b0[i];
    }
    const Py_ssize_t nbr = self->nbr;
    if (nbr > 0) { /* the band rows close each half of [lo; hi] */
        double *p = w + ne + na + m, *lo = bounds + self->nb / 2 - nbr, *hi = bounds + self->nb - nbr;
        matvec(p, self->P_y.buf, w + ne, nbr, na);
        for (Py_ssize_t i = 0; i < nbr; i++) {
            lo[i] -= p[i];
            hi[i] -= p[i];
        }
    }
    Py_RETURN_NONE;
}

/* accept(x): the first move of the QP solution x, checked and clamped (see the top comment). */
static PyObject *
step_accept(MpcStep *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!callable(self, nargs, 1, "accept(x) takes one vector")) {
        return NULL;
    }
    const Py_ssize_t m = self->m, ne = self->ne;
    Vec xv;
    if (borrow(args[0], &xv, ne, "x") < 0) {
        return NULL;
    }
    double *du = self->du.buf, *u_raw = self->u_raw.buf, *eta = self->eta.buf;
    const double *L0 = self->L0.buf, *u_prev = self->u_prev.buf, *lim = self->limits.buf;
    const double *du_lim = lim, *u_lo = lim + m, *u_hi = lim + 2 * m;
    const double *du_max = lim + 3 * m, *u_min = lim + 4 * m, *u_max = lim + 5 * m;
    for (Py_ssize_t j = 0; j < ne; j++) {
        eta[j] = item(&xv, j); /* eta_step, contiguous for the product below */
    }
    matvec(du, L0, eta, m, ne);
    for (Py_ssize_t i = 0; i < m; i++) {
        const double u = u_prev[i] + du[i];
        if (!(fabs(du[i]) <= du_lim[i] && u_lo[i] <= u && u <= u_hi[i])) {
            Py_RETURN_FALSE;
        }
    }
    for (Py_ssize_t i = 0; i < m; i++) { /* rate limit, then the absolute limits (those win) */
        double d = du[i];
        d = d < -du_max[i] ? -du_max[i] : d;
        d = d > du_max[i] ? du_max[i] : d;
        double u = u_prev[i] + d;
        u = u < u_min[i] ? u_min[i] : u;
        u = u > u_max[i] ? u_max[i] : u;
        d = u - u_prev[i];
        du[i] = d;
        u_raw[i] = u_prev[i] + d;
    }
    Py_RETURN_TRUE;
}

/* commit(u_applied, stepped): u(k-1) := u_applied (non-finite entries held); the time update. */
static PyObject *
step_commit(MpcStep *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!callable(self, nargs, 2, "commit(u_applied, stepped) takes two arguments")) {
        return NULL;
    }
    const Py_ssize_t na = self->na, m = self->m, ne = self->ne;
    Vec ua;
    if (borrow(args[0], &ua, m, "u_applied") < 0) {
        return NULL;
    }
    const int stepped = PyObject_IsTrue(args[1]);
    if (stepped < 0) {
        return NULL;
    }
    double *w = self->w.buf, *u_prev = self->u_prev.buf, *eta = self->eta.buf;
    double *du_applied = w + ne + na;
    for (Py_ssize_t i = 0; i < m; i++) {
        const double d = item(&ua, i) - u_prev[i];
        du_applied[i] = isfinite(d) ? d : 0.0;
        u_prev[i] = u_prev[i] + du_applied[i];
    }
    if (stepped) {
        matvec(self->z.buf, self->AB.buf, w + ne, na, na + m); /* xp = [A, B] [xf; du_applied] */
        memcpy(eta + ne, eta, (size_t)ne * sizeof(double));   /* eta_plan = eta_step */
    }
    Py_RETURN_NONE;
}

static PyMethodDef step_methods[] = {
    {"pre", (PyCFunction)(void (*)(void))step_pre, METH_FASTCALL,
     "pre(y, r, initialized): z = [xp; y - y0; r - y0]; [f; xf] = G z; [lo; hi] = T u_prev + b0, "
     "band rows less P_y xf."},
    {"accept", (PyCFunction)(void (*)(void))step_accept, METH_FASTCALL,
     "accept(x): du = L0 x within the limits to tolerance? then clamped, u_raw = u_prev + du."},
    {"commit", (PyCFunction)(void (*)(void))step_commit, METH_FASTCALL,
     "commit(u_applied, stepped): u_prev := u_applied (non-finite held); time update if stepped."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject MpcStepType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "runtime._mpc_step.MpcStep",
    .tp_doc = PyDoc_STR("MpcStep(n, q, m, n_eta, bound_rows, band_rows, G, T, b0, AB, L0, y0, limits, "
                        "P_y, z, w, bounds, u_prev, du, u_raw, eta): the MPC cycle around its QP bound "
                        "to preallocated float64 buffers (held, not copied)."),
    .tp_basicsize = sizeof(MpcStep),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)step_init,
    .tp_dealloc = (destructor)step_dealloc,
    .tp_methods = step_methods,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "runtime._mpc_step",
    .m_doc = "The Laguerre MPC cycle around its QP in C, bound to the kernel's preallocated buffers.",
    .m_size = -1,
};

PyMODINIT_FUNC
PyInit__mpc_step(void)
{
    import_array();
    PyObject *mod = module_with_type(&module, &MpcStepType, "MpcStep");
    if (mod != NULL && PyModule_AddIntConstant(mod, "MAX_DIM", MAX_DIM) < 0) {
        Py_CLEAR(mod);
    }
    return mod;
}
