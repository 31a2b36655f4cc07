/*
 * runtime._limits: the supervisor's output limits and the actuator grid, in C.
 *
 * Why by hand: per loop this is a hold, four comparisons and a rounding, but as numpy calls it
 * is thirteen of them at 0.4-0.6 us of dispatch each, whatever the number of loops (~7 us of a
 * boiler cycle for ~20 ns of arithmetic). No library offers it below numpy's dispatch cost.
 *
 *     desired := u                              where desired is not finite (NUMERICAL: hold)
 *     desired := min(max(desired, u - du), u + du)       rate limit, du per cycle
 *     desired := min(max(desired, u_min), u_max)         range
 *     u       := rint((desired - offset) / quantum) * quantum + offset   what the frame carries
 *
 * The same IEEE operations in the same order as the numpy formulation in
 * runtime/supervisor.py had (a maximum or minimum with a NaN is NaN, rint rounds half to
 * even), so the applied outputs are the same (only the sign of a zero left in the scratch
 * `desired`, and a NaN's payload, may differ from numpy's).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <math.h>

#include "_step_buffers.h" /* Vec, borrow, item: shared with the controller steps */

/* numpy's maximum and minimum: NaN if either is NaN. */
static inline double
nan_max(double a, double b)
{
    return (isnan(a) || isnan(b)) ? NAN : (a >= b ? a : b);
}

static inline double
nan_min(double a, double b)
{
    return (isnan(a) || isnan(b)) ? NAN : (a <= b ? a : b);
}

/* limit(desired, u, du, u_min, u_max, offset, quantum) -> the number of non-finite desired
 * values held. Writes u (the applied outputs) and desired (its grid multiple, offset removed). */
static PyObject *
limit(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    static const char *const names[] = {"desired", "u", "du", "u_min", "u_max", "offset", "quantum"};
    if (nargs != 7) {
        PyErr_SetString(PyExc_TypeError, "limit(desired, u, du, u_min, u_max, offset, quantum)");
        return NULL;
    }
    if (!PyArray_Check(args[0])) {
        PyErr_SetString(PyExc_TypeError, "desired: expected a numpy array");
        return NULL;
    }
    const Py_ssize_t m = PyArray_SIZE((PyArrayObject *)args[0]);
    Vec v[7];
    for (int i = 0; i < 7; i++) {
        if (borrow(args[i], &v[i], m, names[i]) < 0) {
            return NULL;
        }
    }
    if (!PyArray_ISWRITEABLE((PyArrayObject *)args[0]) || !PyArray_ISWRITEABLE((PyArrayObject *)args[1])) {
        PyErr_SetString(PyExc_ValueError, "desired and u must be writable");
        return NULL;
    }
    long held = 0;
    for (Py_ssize_t j = 0; j < m; j++) {
        const double u = item(&v[1], j), du = item(&v[2], j);
        double d = item(&v[0], j);
        if (!isfinite(d)) {
            d = u;
            held++;
        }
        d = nan_min(nan_max(d, u - du), u + du);
        d = nan_min(nan_max(d, item(&v[3], j)), item(&v[4], j));
        const double offset = item(&v[5], j), quantum = item(&v[6], j);
        d = rint((d - offset) / quantum) * quantum;
        *(double *)(v[0].data + j * v[0].stride) = d;
        *(double *)(v[1].data + j * v[1].stride) = d + offset;
    }
    return PyLong_FromLong(held);
}

static PyMethodDef methods[] = {
    {"limit", (PyCFunction)(void (*)(void))limit, METH_FASTCALL,
     "limit(desired, u, du, u_min, u_max, offset, quantum) -> non-finite values held: rate and range "
     "limits, then the actuator grid, into u"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "runtime._limits",
    .m_doc = "The supervisor's output limits and actuator grid in C.",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC
PyInit__limits(void)
{
    import_array();
    return PyModule_Create(&module);
}
