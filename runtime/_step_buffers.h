/* Helpers shared by the compiled parts (_lti_step.c, _mpc_step.c, _detect.c, _limits.c,
 * _receive.c, _transmit.c): buffer views and the module set-up.
 *
 * Included by each extension after <Python.h> and <numpy/arrayobject.h>; every function is
 * static (inline, so a module that does not use one is not warned about it), so each module has
 * its own copy and no symbol is shared between them. */

#ifndef FIELDLOOP_STEP_BUFFERS_H
#define FIELDLOOP_STEP_BUFFERS_H

#include <stdint.h>
#include <string.h>

static inline int
is_float64(const Py_buffer *v)
{
    return v->itemsize == 8 && v->format != NULL
           && (strcmp(v->format, "d") == 0 || strcmp(v->format, "=d") == 0);
}

/* A held view of one of the kernel's own buffers: C-contiguous float64 of `count` items. */
static inline int
hold(PyObject *obj, Py_buffer *view, Py_ssize_t count, int writable, const char *name)
{
    int flags = PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, view, flags) < 0) {
        return -1;
    }
    if (!is_float64(view) || view->len != count * 8
        || (count > 0 && ((uintptr_t)view->buf % sizeof(double)) != 0)) {
        PyErr_Format(PyExc_ValueError,
                     "%s: expected %zd aligned, contiguous float64 values, got %zd bytes of '%s'",
                     name, count, view->len, view->format ? view->format : "?");
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* The caller's 1-D float64 vector of `count` items, strided or not (numpy's C API: the
 * buffer protocol would cost ~60 ns per argument, as much as the arithmetic). */
typedef struct {
    const char *data;
    npy_intp stride;
} Vec;

/* ... of numpy type `type`: NPY_DOUBLE, NPY_BOOL or NPY_INT64 (the fault detector's flags). */
static inline int
borrow_as(PyObject *obj, Vec *v, int type, Py_ssize_t count, const char *name)
{
    if (!PyArray_Check(obj)) {
        PyErr_Format(PyExc_TypeError, "%s: expected a numpy array", name);
        return -1;
    }
    PyArrayObject *a = (PyArrayObject *)obj;
    if (PyArray_TYPE(a) != type || PyArray_NDIM(a) != 1 || PyArray_DIM(a, 0) != count
        || !PyArray_ISALIGNED(a) || !PyArray_ISNOTSWAPPED(a)) {
        PyErr_Format(PyExc_ValueError, "%s: expected a 1-D native %s vector of %zd values", name,
                     type == NPY_DOUBLE ? "float64" : type == NPY_BOOL ? "bool" : "int64", count);
        return -1;
    }
    v->data = PyArray_BYTES(a);
    v->stride = PyArray_STRIDE(a, 0);
    return 0;
}

static inline int
borrow(PyObject *obj, Vec *v, Py_ssize_t count, const char *name)
{
    return borrow_as(obj, v, NPY_DOUBLE, count, name);
}

static inline double
item(const Vec *v, Py_ssize_t i)
{
    return *(const double *)(v->data + i * v->stride);
}

/* Item i of a borrowed vector of C type T. */
#define VEC_AT(v, T, i) (*(const T *)((v).data + (i) * (v).stride))

/* The module `def` holding its one type under `name`; NULL with the error set on failure.
 * (import_array() stays in each PyInit_: it returns from the function it is written in.) */
static inline PyObject *
module_with_type(struct PyModuleDef *def, PyTypeObject *type, const char *name)
{
    if (PyType_Ready(type) < 0) {
        return NULL;
    }
    PyObject *mod = PyModule_Create(def);
    if (mod == NULL) {
        return NULL;
    }
    Py_INCREF(type);
    if (PyModule_AddObject(mod, name, (PyObject *)type) < 0) {
        Py_DECREF(type);
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}

#endif /* FIELDLOOP_STEP_BUFFERS_H */
