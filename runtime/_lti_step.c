/*
 * runtime._lti_step: the LTI controller's per-cycle arithmetic, in C.
 *
 * Why by hand: at the sizes a loop controller has (3 to 20 states) the arithmetic is a few
 * hundred flops, and from Python every numpy call costs 0.4-0.6 us of dispatch whatever its
 * size, so the obvious numpy step (four products, two sums) spends ~5 us on ~0.1 us of work.
 * No library offers a small-matrix, allocation-free step bound to preallocated buffers at a
 * call cost below that: BLAS is reached only through numpy's dispatch, and a JIT (numba)
 * would add a compiler and its run-time dispatch per call to the runtime.
 * This file is the whole kernel: the same realization as runtime/lti.py describes,
 *
 *     [x(k+1)-; u_dev] = M [x(k); e(k)],  M = [[A, B], [C, D]],  e = r - y
 *     u_raw = u0 + u_dev
 *     x(k+1) = x(k+1)- + Kaw (u_applied - u_raw), non-finite differences contributing 0,
 *
 * written in the style of the firmware it stands for: no allocation, bounded work, no
 * Python objects created per call except None and the booleans. The plan holds buffer views of the kernel's
 * own numpy arrays (so the Python side sees the same state), acquired once at construction;
 * per call the caller's y, r or u_applied are read through numpy's C API (any aligned,
 * native 1-D float64 array or view, strided or not, of the plan's length): the buffer
 * protocol would cost ~60 ns per argument, as much as the arithmetic.
 *
 * Summation is left to right over each row: results equal numpy's to rounding (~1e-16
 * relative), not bit for bit with BLAS.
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
#define HELD 7 /* the views a working plan holds */

typedef struct {
    PyObject_HEAD
    Py_ssize_t n, p, m;          /* states, inputs (errors), outputs */
    Py_buffer M, Kaw, u0, z, w, u_raw, delta;
    int held;                    /* how many of the views above are held (for dealloc) */
} StepPlan;

#include "_step_buffers.h" /* is_float64, hold, Vec, borrow, item, module_with_type: shared by the compiled parts */

/* Back to the empty plan: no views held, every size zero (step and commit then refuse). */
static void
plan_release(StepPlan *self)
{
    Py_buffer *views[] = {&self->M, &self->Kaw, &self->u0, &self->z, &self->w, &self->u_raw,
                          &self->delta};
    for (int i = 0; i < self->held; i++) {
        PyBuffer_Release(views[i]);
    }
    self->held = 0;
    self->n = self->p = self->m = 0;
}

static int
ready(const StepPlan *self)
{
    if (self->held != HELD) {
        PyErr_SetString(PyExc_RuntimeError, "StepPlan: not initialized (or its initialization failed)");
        return 0;
    }
    return 1;
}

static void
plan_dealloc(StepPlan *self)
{
    plan_release(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int
plan_init(StepPlan *self, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {"n", "p", "m", "M", "Kaw", "u0", "z", "w", "u_raw", "delta", NULL};
    Py_ssize_t n, p, m;
    PyObject *M, *Kaw, *u0, *z, *w, *u_raw, *delta;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "nnnOOOOOOO", kwlist, &n, &p, &m, &M,
                                     &Kaw, &u0, &z, &w, &u_raw, &delta)) {
        return -1;
    }
    plan_release(self);
    if (n < 0 || p < 0 || m < 0 || n > MAX_DIM || p > MAX_DIM || m > MAX_DIM) {
        PyErr_Format(PyExc_ValueError, "n, p, m must lie in 0..%d", MAX_DIM);
        return -1;
    }
    struct { PyObject *obj; Py_buffer *view; Py_ssize_t count; int writable; const char *name; }
    spec[] = {
        {M, &self->M, (n + m) * (n + p), 0, "M"},
        {Kaw, &self->Kaw, n * m, 0, "Kaw"},
        {u0, &self->u0, m, 0, "u0"},
        {z, &self->z, n + p, 1, "z"},
        {w, &self->w, n + m, 1, "w"},
        {u_raw, &self->u_raw, m, 1, "u_raw"},
        {delta, &self->delta, m, 1, "delta"},
    };
    for (int i = 0; i < HELD; i++) {
        if (hold(spec[i].obj, spec[i].view, spec[i].count, spec[i].writable, spec[i].name) < 0) {
            plan_release(self);
            return -1;
        }
        self->held = i + 1;
    }
    self->n = n; /* only now: a plan whose buffers failed keeps sizes zero */
    self->p = p;
    self->m = m;
    return 0;
}

/* step(y, r): e = r - y into z[n:], w = M z, u_raw = u0 + w[n:]. Does not advance x. */
static PyObject *
plan_step(StepPlan *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "step(y, r) takes two vectors");
        return NULL;
    }
    if (!ready(self)) {
        return NULL;
    }
    const Py_ssize_t n = self->n, p = self->p, m = self->m, cols = n + p;
    Vec y, r;
    if (borrow(args[0], &y, p, "y") < 0 || borrow(args[1], &r, p, "r") < 0) {
        return NULL;
    }
    double *z = self->z.buf, *w = self->w.buf, *u_raw = self->u_raw.buf;
    const double *M = self->M.buf, *u0 = self->u0.buf;
    for (Py_ssize_t j = 0; j < p; j++) {
        z[n + j] = item(&r, j) - item(&y, j);
    }
    for (Py_ssize_t i = 0; i < n + m; i++) {
        const double *row = M + i * cols;
        double acc = 0.0;
        for (Py_ssize_t j = 0; j < cols; j++) {
            acc += row[j] * z[j];
        }
        w[i] = acc;
    }
    for (Py_ssize_t i = 0; i < m; i++) {
        u_raw[i] = u0[i] + w[n + i];
    }
    Py_RETURN_NONE;
}

/* commit(u_applied): x = w[:n] + Kaw (u_applied - u_raw), non-finite differences as 0;
 * returns whether every new state is finite (so the kernel's repair has nothing to look at). */
static PyObject *
plan_commit(StepPlan *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 1) {
        PyErr_SetString(PyExc_TypeError, "commit(u_applied) takes one vector");
        return NULL;
    }
    if (!ready(self)) {
        return NULL;
    }
    const Py_ssize_t n = self->n, m = self->m;
    if (n == 0) {
        Py_RETURN_TRUE;
    }
    Vec ua;
    if (borrow(args[0], &ua, m, "u_applied") < 0) {
        return NULL;
    }
    double *z = self->z.buf;
    double *delta = self->delta.buf;
    const double *w = self->w.buf, *u_raw = self->u_raw.buf, *Kaw = self->Kaw.buf;
    int finite = 1;
    for (Py_ssize_t k = 0; k < m; k++) {
        double d = item(&ua, k) - u_raw[k];
        delta[k] = isfinite(d) ? d : 0.0;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        const double *row = Kaw + i * m;
        double acc = 0.0;
        for (Py_ssize_t k = 0; k < m; k++) {
            acc += row[k] * delta[k];
        }
        z[i] = w[i] + acc;
        finite &= isfinite(z[i]) != 0;
    }
    return PyBool_FromLong(finite);
}

static PyMethodDef plan_methods[] = {
    {"step", (PyCFunction)(void (*)(void))plan_step, METH_FASTCALL,
     "step(y, r): e = r - y; [x-; u_dev] = M [x; e]; u_raw = u0 + u_dev (into the bound buffers)."},
    {"commit", (PyCFunction)(void (*)(void))plan_commit, METH_FASTCALL,
     "commit(u_applied) -> every new state finite: x = x- + Kaw (u_applied - u_raw); non-finite differences "
     "count as 0."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject StepPlanType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "runtime._lti_step.StepPlan",
    .tp_doc = PyDoc_STR("StepPlan(n, p, m, M, Kaw, u0, z, w, u_raw, delta): the LTI step bound to "
                        "preallocated float64 buffers (held, not copied)."),
    .tp_basicsize = sizeof(StepPlan),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)plan_init,
    .tp_dealloc = (destructor)plan_dealloc,
    .tp_methods = plan_methods,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "runtime._lti_step",
    .m_doc = "The LTI controller step in C, bound to the kernel's preallocated buffers.",
    .m_size = -1,
};

PyMODINIT_FUNC
PyInit__lti_step(void)
{
    import_array();
    return module_with_type(&module, &StepPlanType, "StepPlan");
}
