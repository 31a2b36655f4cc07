/*
 * runtime._detect: the fault detector's per-cycle arithmetic (runtime/detection.py), in C.
 *
 * Why by hand: the detector's work per cycle is a few comparisons per input, output and
 * (input, output) edge, but written as numpy calls it is ~40 of them, each costing 0.4-0.6 us
 * of dispatch whatever the size: ~27 us of a boiler cycle spent on ~0.2 us of arithmetic. No
 * library offers these rules (integrity bursts in a ring, range, timeout, a frozen value that
 * stays put while the outputs it drives travel, actuator mismatch against the last two
 * commands) bound to preallocated buffers, and a JIT (numba) would add a compiler and its
 * run-time dispatch to the runtime.
 *
 * The plan holds references to the detector's own numpy arrays (so the Python side sees the
 * same state), validated once at construction: C-contiguous, aligned, native, of the stated
 * dtype and length; the index arrays it copies (and checks) into memory of its own. Per call, the caller's vectors (y, the flags, the feedback, the applied
 * outputs) are read through numpy's C API, strided or not (runtime/_step_buffers.h). No allocation, no Python object
 * created per call but the returned int.
 *
 * Every rule is the one runtime/detection.py documents, computed with the same IEEE
 * operations in the same order as the numpy formulation it replaces (NaN compares False, a
 * maximum or minimum with a NaN is NaN), so the results are identical bit for bit.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "_step_buffers.h" /* Vec, borrow_as, VEC_AT, module_with_type: shared by the compiled parts */

#define MAX_ITEMS (1 << 24) /* far above any bus: keeps every index product in range */

/* Fault bits, as runtime.modes.Fault numbers them (checked against it by the Python side). */
typedef struct {
    int64_t timeout, integrity, range, stale;
} Bits;

/* The plan's arrays, by role: one reference held for each. */
enum {
    LO_IN, HI_IN, RING, RING_SUM, LATCHED, INPUT_BITS, INPUT_BAD, LAST_Y, UNCHANGED, MIN_OFFSET,
    TRAVEL, EDGE_IN, EDGE_OUT, MOVED, FED, STARTS, WITH_EDGES,
    TOL, COUNT, HIST, MISMATCH, SPAN, STATE, N_ARRAYS
};
static const char *const ARRAY_NAMES[N_ARRAYS] = {
    "lo_in", "hi_in", "ring", "ring_sum", "latched", "input_bits", "input_bad", "last_y", "unchanged",
    "min_offset", "travel", "edge_in", "edge_out", "moved", "fed", "starts", "with_edges",
    "tol", "count", "hist", "mismatch", "span", "state",
};
/* state: int64[2] = ring position, newest row of hist. */
enum { RING_POS, NEWEST };

typedef struct {
    PyObject_HEAD
    Py_ssize_t p, m, edges, starts, window;
    int64_t burst, stale_cycles, mismatch_cycles;
    double stale_move;
    Bits bits;
    PyObject *arrays[N_ARRAYS];
    void *data[N_ARRAYS];
    npy_intp *indices; /* the plan's own copy of the edge and start indices (checked once) */
} DetectionPlan;

static void
plan_clear(DetectionPlan *self)
{
    for (int i = 0; i < N_ARRAYS; i++) {
        Py_CLEAR(self->arrays[i]);
        self->data[i] = NULL;
    }
    PyMem_Free(self->indices);
    self->indices = NULL;
    self->p = self->m = self->edges = self->starts = self->window = 0;
}

static void
plan_dealloc(DetectionPlan *self)
{
    plan_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* One of the detector's own arrays: C-contiguous, aligned, native, `type`, `count` items. */
static int
hold_array(DetectionPlan *self, int role, PyObject *obj, int type, Py_ssize_t count)
{
    const char *name = ARRAY_NAMES[role];
    if (!PyArray_Check(obj)) {
        PyErr_Format(PyExc_TypeError, "%s: expected a numpy array", name);
        return -1;
    }
    PyArrayObject *a = (PyArrayObject *)obj;
    if (PyArray_TYPE(a) != type || PyArray_SIZE(a) != count || !PyArray_IS_C_CONTIGUOUS(a)
        || !PyArray_ISALIGNED(a) || !PyArray_ISNOTSWAPPED(a) || !PyArray_ISWRITEABLE(a)) {
        PyErr_Format(PyExc_ValueError, "%s: expected a writable, contiguous, native array of %zd items "
                     "of numpy type %d", name, count, type);
        return -1;
    }
    Py_INCREF(obj);
    self->arrays[role] = obj;
    self->data[role] = PyArray_DATA(a);
    return 0;
}

static int
plan_init(DetectionPlan *self, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {"p", "m", "window", "burst", "stale_cycles", "stale_move", "mismatch_cycles",
                             "bits", "arrays", NULL};
    Py_ssize_t p, m, window;
    long long burst, stale_cycles, mismatch_cycles, b[4];
    double stale_move;
    PyObject *bits, *arrays;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "nnnLLdLO!O!", kwlist, &p, &m, &window, &burst,
                                     &stale_cycles, &stale_move, &mismatch_cycles, &PyTuple_Type, &bits,
                                     &PyDict_Type, &arrays)) {
        return -1;
    }
    plan_clear(self);
    if (p < 0 || m < 0 || window < 1 || p > MAX_ITEMS || m > MAX_ITEMS || window > MAX_ITEMS / (p + 1)) {
        PyErr_SetString(PyExc_ValueError, "DetectionPlan: sizes out of range");
        return -1;
    }
    if (!PyArg_ParseTuple(bits, "LLLL", &b[0], &b[1], &b[2], &b[3])) {
        return -1;
    }
    PyObject *edge_in = PyDict_GetItemString(arrays, "edge_in");
    PyObject *starts = PyDict_GetItemString(arrays, "starts");
    if (edge_in == NULL || starts == NULL || !PyArray_Check(edge_in) || !PyArray_Check(starts)) {
        PyErr_SetString(PyExc_ValueError, "DetectionPlan: arrays need edge_in and starts");
        return -1;
    }
    Py_ssize_t edges = PyArray_SIZE((PyArrayObject *)edge_in);
    Py_ssize_t n_starts = PyArray_SIZE((PyArrayObject *)starts);
    if (edges > MAX_ITEMS || n_starts > edges) {
        PyErr_SetString(PyExc_ValueError, "DetectionPlan: edges out of range");
        return -1;
    }
    const struct { int type; Py_ssize_t count; } spec[N_ARRAYS] = {
        [LO_IN] = {NPY_DOUBLE, p}, [HI_IN] = {NPY_DOUBLE, p}, [RING] = {NPY_INT8, window * p},
        [RING_SUM] = {NPY_INT64, p}, [LATCHED] = {NPY_BOOL, p}, [INPUT_BITS] = {NPY_INT64, p},
        [INPUT_BAD] = {NPY_BOOL, p}, [LAST_Y] = {NPY_DOUBLE, p}, [UNCHANGED] = {NPY_INT64, p},
        [MIN_OFFSET] = {NPY_DOUBLE, p}, [TRAVEL] = {NPY_DOUBLE, p},
        [EDGE_IN] = {NPY_INTP, edges}, [EDGE_OUT] = {NPY_INTP, edges}, [MOVED] = {NPY_DOUBLE, edges},
        [FED] = {NPY_DOUBLE, edges}, [STARTS] = {NPY_INTP, n_starts}, [WITH_EDGES] = {NPY_INTP, n_starts},
        [TOL] = {NPY_DOUBLE, m}, [COUNT] = {NPY_INT64, m}, [HIST] = {NPY_DOUBLE, 2 * m},
        [MISMATCH] = {NPY_BOOL, m}, [SPAN] = {NPY_DOUBLE, m}, [STATE] = {NPY_INT64, 2},
    };
    for (int i = 0; i < N_ARRAYS; i++) {
        PyObject *obj = PyDict_GetItemString(arrays, ARRAY_NAMES[i]);
        if (obj == NULL) {
            PyErr_Format(PyExc_ValueError, "DetectionPlan: no array %s", ARRAY_NAMES[i]);
            plan_clear(self);
            return -1;
        }
        if (hold_array(self, i, obj, spec[i].type, spec[i].count) < 0) {
            plan_clear(self);
            return -1;
        }
    }
    /* Indices are copied and checked once here, so the cycle indexes without bounds checks
     * whatever happens to the Python arrays afterwards. */
    const int index_roles[4] = {EDGE_IN, EDGE_OUT, STARTS, WITH_EDGES};
    const Py_ssize_t index_counts[4] = {edges, edges, n_starts, n_starts};
    self->indices = PyMem_Malloc((size_t)(2 * edges + 2 * n_starts + 1) * sizeof(npy_intp));
    if (self->indices == NULL) {
        plan_clear(self);
        PyErr_NoMemory();
        return -1;
    }
    npy_intp *copy = self->indices;
    for (int i = 0; i < 4; i++) {
        memcpy(copy, self->data[index_roles[i]], (size_t)index_counts[i] * sizeof(npy_intp));
        self->data[index_roles[i]] = copy;
        copy += index_counts[i];
    }
    const npy_intp *ein = self->data[EDGE_IN], *eout = self->data[EDGE_OUT];
    const npy_intp *st = self->data[STARTS], *we = self->data[WITH_EDGES];
    for (Py_ssize_t e = 0; e < edges; e++) {
        if (ein[e] < 0 || ein[e] >= p || eout[e] < 0 || eout[e] >= m || (e > 0 && ein[e] < ein[e - 1])) {
            PyErr_SetString(PyExc_ValueError, "DetectionPlan: edges must be in range and sorted by input");
            plan_clear(self);
            return -1;
        }
    }
    for (Py_ssize_t k = 0; k < n_starts; k++) {
        if (st[k] < 0 || st[k] >= edges || (k > 0 && st[k] <= st[k - 1]) || we[k] < 0 || we[k] >= p
            || (k == 0 && st[k] != 0)) {
            PyErr_SetString(PyExc_ValueError, "DetectionPlan: starts must be increasing edge indices from 0");
            plan_clear(self);
            return -1;
        }
    }
    int64_t *state = self->data[STATE];
    if (state[RING_POS] < 0 || state[RING_POS] >= window || (state[NEWEST] != 0 && state[NEWEST] != 1)) {
        PyErr_SetString(PyExc_ValueError, "DetectionPlan: state out of range");
        plan_clear(self);
        return -1;
    }
    self->p = p;
    self->m = m;
    self->edges = edges;
    self->starts = n_starts;
    self->window = window;
    self->burst = burst;
    self->stale_cycles = stale_cycles;
    self->stale_move = stale_move;
    self->mismatch_cycles = mismatch_cycles;
    self->bits = (Bits){b[0], b[1], b[2], b[3]};
    return 0;
}

/* A call on a working plan with `expected` arguments (else an error naming the usage). */
static int
callable_with(const DetectionPlan *self, Py_ssize_t nargs, Py_ssize_t expected, const char *usage)
{
    if (self->arrays[STATE] == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "DetectionPlan: not initialized (or its initialization failed)");
        return 0;
    }
    const int64_t *state = self->data[STATE]; /* a Python array: checked at every call */
    if (state[RING_POS] < 0 || state[RING_POS] >= self->window || (state[NEWEST] != 0 && state[NEWEST] != 1)) {
        PyErr_SetString(PyExc_RuntimeError, "DetectionPlan: state out of range");
        return 0;
    }
    if (nargs != expected) {
        PyErr_Format(PyExc_TypeError, "expected %s", usage);
        return 0;
    }
    return 1;
}

/* inputs(y, valid, integrity_now, timeout, setpoints) -> flags: 1 some input has a fault bit,
 * 2 some input is bad (must not be used). */
static PyObject *
plan_inputs(DetectionPlan *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!callable_with(self, nargs, 5, "inputs(y, valid, integrity_now, timeout, setpoints)")) {
        return NULL;
    }
    const Py_ssize_t p = self->p;
    Vec y, valid, now, timeout, sp;
    if (borrow_as(args[0], &y, NPY_DOUBLE, p, "y") < 0 || borrow_as(args[1], &valid, NPY_BOOL, p, "valid") < 0
        || borrow_as(args[2], &now, NPY_BOOL, p, "integrity_now") < 0
        || borrow_as(args[3], &timeout, NPY_BOOL, p, "timeout") < 0
        || borrow_as(args[4], &sp, NPY_DOUBLE, p, "setpoints") < 0) {
        return NULL;
    }
    const double *lo = self->data[LO_IN], *hi = self->data[HI_IN], *min_offset = self->data[MIN_OFFSET];
    int64_t *state = self->data[STATE];
    int8_t *row = (int8_t *)self->data[RING] + state[RING_POS] * p;
    int64_t *ring_sum = self->data[RING_SUM], *bits = self->data[INPUT_BITS], *unchanged = self->data[UNCHANGED];
    npy_bool *latched = self->data[LATCHED], *bad = self->data[INPUT_BAD];
    double *last_y = self->data[LAST_Y], *travel = self->data[TRAVEL];
    const Bits fb = self->bits;
    const int64_t stale_after = self->stale_cycles - 1;
    int any_unchanged = 0;

    for (Py_ssize_t i = 0; i < p; i++) {
        const double yi = VEC_AT(y, double, i);
        const npy_bool ok = VEC_AT(valid, npy_bool, i) != 0;
        int64_t b = (!ok || VEC_AT(timeout, npy_bool, i)) ? fb.timeout : 0;
        /* Integrity bursts: the ring of the last `window` cycles' error flags; latched from the
         * burst until the window holds no bad frame. */
        const int8_t flag = VEC_AT(now, npy_bool, i) != 0;
        ring_sum[i] += flag - row[i];
        row[i] = flag;
        latched[i] = (latched[i] || ring_sum[i] >= self->burst) && ring_sum[i] > 0;
        if (latched[i]) {
            b |= fb.integrity;
        }
        /* Range: lo_in <= y <= hi_in (the DBC ends excluded where they are the limits); NaN is
         * out of range. Only valid values are judged. */
        if (ok && !(yi >= lo[i] && yi <= hi[i])) {
            b |= fb.range;
        }
        /* Stale, part 1: bit-identical to the last cycle's value (and valid). */
        const int same = yi == last_y[i] && ok;
        unchanged[i] = same ? unchanged[i] + 1 : 0;
        last_y[i] = yi;
        any_unchanged |= unchanged[i] >= stale_after;
        bits[i] = b;
    }
    state[RING_POS] = (state[RING_POS] + 1) % self->window;

    /* Stale, part 2: an edge's travel restarts when its input changed. */
    double *moved = self->data[MOVED];
    const npy_intp *edge_in = self->data[EDGE_IN];
    for (Py_ssize_t e = 0; e < self->edges; e++) {
        moved[e] = moved[e] * (unchanged[edge_in[e]] != 0 ? 1.0 : 0.0);
    }
    if (any_unchanged && self->edges) {
        /* Travel per input: the largest (NaN-propagating) travel of the edges the assignment
         * uses; the value is suspect if it stood still long enough, the outputs moved enough,
         * and it sits visibly off its setpoint. */
        const double *fed = self->data[FED];
        const npy_intp *starts = self->data[STARTS], *with_edges = self->data[WITH_EDGES];
        for (Py_ssize_t i = 0; i < p; i++) {
            travel[i] = 0.0;
        }
        for (Py_ssize_t k = 0; k < self->starts; k++) {
            const Py_ssize_t end = k + 1 < self->starts ? starts[k + 1] : self->edges;
            double top = moved[starts[k]] * fed[starts[k]];
            for (Py_ssize_t e = starts[k] + 1; e < end; e++) {
                const double v = moved[e] * fed[e];
                if (isnan(v) || v > top) {
                    top = v;
                }
            }
            travel[with_edges[k]] = top;
        }
        for (Py_ssize_t i = 0; i < p; i++) {
            const double off = fabs(VEC_AT(y, double, i) - VEC_AT(sp, double, i));
            if (unchanged[i] >= stale_after && travel[i] >= self->stale_move && off >= min_offset[i]) {
                bits[i] |= fb.stale;
            }
        }
    }
    int any_bits = 0, any_bad = 0;
    for (Py_ssize_t i = 0; i < p; i++) {
        any_bits |= bits[i] != 0;
        bad[i] = (bits[i] & ~fb.stale) != 0; /* STALE is advisory: the value is still used */
        any_bad |= bad[i];
    }
    return PyLong_FromLong(any_bits | (any_bad << 1));
}

/* actuators(fb, fb_valid) -> 1 if some output mismatches: feedback compared with the last two
 * commands (transport may lag by a cycle), for `mismatch_cycles` cycles in a row. */
static PyObject *
plan_actuators(DetectionPlan *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!callable_with(self, nargs, 2, "actuators(fb, fb_valid)")) {
        return NULL;
    }
    const Py_ssize_t m = self->m;
    Vec fb, fb_valid;
    if (borrow_as(args[0], &fb, NPY_DOUBLE, m, "fb") < 0 || borrow_as(args[1], &fb_valid, NPY_BOOL, m, "fb_valid") < 0) {
        return NULL;
    }
    const double *h0 = self->data[HIST], *h1 = h0 + m, *tol = self->data[TOL];
    int64_t *count = self->data[COUNT];
    npy_bool *mismatch = self->data[MISMATCH];
    int any = 0;
    for (Py_ssize_t j = 0; j < m; j++) {
        const double f = VEC_AT(fb, double, j);
        const double d0 = fabs(f - h0[j]), d1 = fabs(f - h1[j]);
        const double d = (isnan(d0) || isnan(d1)) ? NAN : (d1 < d0 ? d1 : d0);
        const int off = d > tol[j] && VEC_AT(fb_valid, npy_bool, j);
        count[j] = off ? count[j] + 1 : 0;
        mismatch[j] = count[j] >= self->mismatch_cycles;
        any |= mismatch[j];
    }
    return PyLong_FromLong(any);
}

/* record_applied(u): the history the next feedback is compared with, and each edge's travel
 * (|du| / span) since its input last changed. */
static PyObject *
plan_record(DetectionPlan *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!callable_with(self, nargs, 1, "record_applied(u)")) {
        return NULL;
    }
    const Py_ssize_t m = self->m;
    Vec u;
    if (borrow_as(args[0], &u, NPY_DOUBLE, m, "u") < 0) {
        return NULL;
    }
    int64_t *state = self->data[STATE];
    double *hist = self->data[HIST], *moved = self->data[MOVED];
    const double *span = self->data[SPAN];
    double *newest = hist + state[NEWEST] * m, *older = hist + (1 - state[NEWEST]) * m;
    const npy_intp *edge_out = self->data[EDGE_OUT];
    for (Py_ssize_t e = 0; e < self->edges; e++) {
        const Py_ssize_t j = edge_out[e];
        moved[e] = moved[e] + fabs(VEC_AT(u, double, j) - newest[j]) / span[j];
    }
    /* The older row takes this cycle's commands and becomes the newest: no shift copy. */
    for (Py_ssize_t j = 0; j < m; j++) {
        older[j] = VEC_AT(u, double, j);
    }
    state[NEWEST] = 1 - state[NEWEST];
    Py_RETURN_NONE;
}

static PyMethodDef plan_methods[] = {
    {"inputs", (PyCFunction)(void (*)(void))plan_inputs, METH_FASTCALL,
     "inputs(y, valid, integrity_now, timeout, setpoints) -> 1 (some fault bit) | 2 (some input bad)"},
    {"actuators", (PyCFunction)(void (*)(void))plan_actuators, METH_FASTCALL,
     "actuators(fb, fb_valid) -> 1 if some output mismatches its commands"},
    {"record_applied", (PyCFunction)(void (*)(void))plan_record, METH_FASTCALL,
     "record_applied(u): the applied outputs of this cycle"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject DetectionPlanType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "runtime._detect.DetectionPlan",
    .tp_doc = PyDoc_STR("DetectionPlan(p, m, window, burst, stale_cycles, stale_move, mismatch_cycles, bits, "
                        "arrays): the fault detector's cycle bound to its arrays (runtime/detection.py)"),
    .tp_basicsize = sizeof(DetectionPlan),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)plan_init,
    .tp_dealloc = (destructor)plan_dealloc,
    .tp_methods = plan_methods,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "runtime._detect",
    .m_doc = "The fault detector's per-cycle arithmetic in C (runtime/detection.py).",
    .m_size = -1,
};

PyMODINIT_FUNC
PyInit__detect(void)
{
    import_array();
    return module_with_type(&module, &DetectionPlanType, "DetectionPlan");
}
