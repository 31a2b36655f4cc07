/*
 * runtime._transmit: the runtime's output frames (runtime/can_io.py), packed in C.
 *
 * Why by hand: every cycle the runtime packs its actuator frames and its status frame from
 * float64 vectors: per signal a range check, a scaling, a rounding and a shift, then the E2E
 * counter and CRC-8H2F. protocol/compiled_codec.py's generated Python does that per frame at
 * ~1 us plus a list of Python floats, which was half of a boiler cycle's write; no library
 * packs CAN signals from a numpy vector without building Python objects per signal. The Python
 * codec stays the reference: tests/runtime/test_transmit_c.py holds this table to
 * CompiledCodec.encode bit for bit, and a refused value is handed back to it, so the error that
 * names the signal is the codec's own.
 *
 * Raw values: round((value - offset) / scale), half to even (Python's round), masked to the
 * signal's bits (two's complement for a negative raw), placed at its bits in its byte order;
 * then the counter in the low nibble of byte 1 and the CRC over the data ID and bytes 1.. in
 * byte 0 (protocol/e2e.py). A value outside [low, high], NaN, or a fraction for an
 * integer-scaled signal is refused (encode returns None). Signals of at most 52 bits: every raw
 * value is then exact in a double.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "_step_buffers.h" /* Vec, borrow, module_with_type: shared by the compiled parts */

#define MAX_LENGTH 64 /* CAN FD */
#define MAX_BITS 52
#define MAX_MESSAGES 65536
#define MAX_VALUES (1 << 20)

typedef struct {
    Py_ssize_t source; /* its value's index in the vector encode is given */
    int shift, bits, little, integral;
    double scale, offset, low, high;
} Field;

typedef struct {
    int length, reg; /* reg: the CRC register after the data ID; -1 unprotected */
    Py_ssize_t first, count;
} Message;

typedef struct {
    PyObject_HEAD
    Py_ssize_t n_messages, n_fields, n_values;
    Message *messages;
    Field *fields;
    unsigned char crc_table[256];
} TransmitTable;

static void
table_clear(TransmitTable *self)
{
    PyMem_Free(self->messages);
    PyMem_Free(self->fields);
    self->messages = NULL;
    self->fields = NULL;
    self->n_messages = self->n_fields = self->n_values = 0;
}

static void
table_dealloc(TransmitTable *self)
{
    table_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* (source, shift, bits, little_endian, integral, scale, offset, low, high) of message m. */
static int
parse_field(TransmitTable *self, Field *f, PyObject *spec, int length, Py_ssize_t m, Py_ssize_t k)
{
    int little, integral;
    if (!PyTuple_Check(spec) || !PyArg_ParseTuple(spec, "niippdddd", &f->source, &f->shift, &f->bits, &little,
                                                  &integral, &f->scale, &f->offset, &f->low, &f->high)) {
        if (!PyErr_Occurred()) {
            PyErr_Format(PyExc_TypeError, "messages[%zd].fields[%zd]: expected a tuple", m, k);
        }
        return -1;
    }
    f->little = little;
    f->integral = integral;
    if (f->source < 0 || f->source >= self->n_values) {
        PyErr_Format(PyExc_ValueError, "messages[%zd].fields[%zd]: source %zd outside 0..%zd", m, k, f->source,
                     self->n_values - 1);
        return -1;
    }
    if (f->bits < 1 || f->bits > MAX_BITS || f->shift < 0 || f->shift > 8 * length - f->bits) {
        PyErr_Format(PyExc_ValueError, "messages[%zd].fields[%zd]: %d bits at shift %d: at most %d bits, "
                     "within %d bytes", m, k, f->bits, f->shift, MAX_BITS, length);
        return -1;
    }
    if (!isfinite(f->scale) || f->scale == 0 || !isfinite(f->offset) || !isfinite(f->low) || !isfinite(f->high)) {
        PyErr_Format(PyExc_ValueError, "messages[%zd].fields[%zd]: scale finite and nonzero, offset and range "
                     "finite expected", m, k);
        return -1;
    }
    return 0;
}

/* (length, register or -1, fields) of message m. */
static int
parse_message(TransmitTable *self, Message *msg, PyObject *spec, Py_ssize_t m, Py_ssize_t *next)
{
    PyObject *fields;
    if (!PyTuple_Check(spec) || !PyArg_ParseTuple(spec, "iiO!", &msg->length, &msg->reg, &PyTuple_Type, &fields)) {
        if (!PyErr_Occurred()) {
            PyErr_Format(PyExc_TypeError, "messages[%zd]: expected a tuple", m);
        }
        return -1;
    }
    if (msg->length < 1 || msg->length > MAX_LENGTH || msg->reg < -1 || msg->reg > 255
        || (msg->reg >= 0 && msg->length < 2)) {
        PyErr_Format(PyExc_ValueError, "messages[%zd]: length 1..%d (2.. protected), register -1..255 expected",
                     m, MAX_LENGTH);
        return -1;
    }
    msg->first = *next;
    msg->count = PyTuple_GET_SIZE(fields);
    if (msg->count > self->n_fields - msg->first) {
        PyErr_SetString(PyExc_ValueError, "messages: more fields than declared");
        return -1;
    }
    for (Py_ssize_t k = 0; k < msg->count; k++) {
        if (parse_field(self, &self->fields[msg->first + k], PyTuple_GET_ITEM(fields, k), msg->length, m, k) < 0) {
            return -1;
        }
    }
    *next += msg->count;
    return 0;
}

static int
table_init(TransmitTable *self, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {"messages", "n_values", "crc_table", NULL};
    PyObject *messages;
    Py_ssize_t n_values;
    Py_buffer crc;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "O!ny*", kwlist, &PyTuple_Type, &messages, &n_values, &crc)) {
        return -1;
    }
    table_clear(self);
    int ok = 0;
    const Py_ssize_t n = PyTuple_GET_SIZE(messages);
    Py_ssize_t total = 0;
    if (crc.len != 256) {
        PyErr_SetString(PyExc_ValueError, "crc_table: expected 256 bytes");
        goto done;
    }
    memcpy(self->crc_table, crc.buf, 256);
    if (n > MAX_MESSAGES || n_values < 0 || n_values > MAX_VALUES) {
        PyErr_SetString(PyExc_ValueError, "TransmitTable: messages or n_values out of range");
        goto done;
    }
    for (Py_ssize_t m = 0; m < n; m++) { /* fields counted first: one allocation */
        PyObject *spec = PyTuple_GET_ITEM(messages, m);
        if (!PyTuple_Check(spec) || PyTuple_GET_SIZE(spec) != 3 || !PyTuple_Check(PyTuple_GET_ITEM(spec, 2))) {
            PyErr_Format(PyExc_TypeError, "messages[%zd]: expected (length, register, fields)", m);
            goto done;
        }
        total += PyTuple_GET_SIZE(PyTuple_GET_ITEM(spec, 2));
        if (total > MAX_VALUES) {
            PyErr_SetString(PyExc_ValueError, "TransmitTable: too many fields");
            goto done;
        }
    }
    self->n_values = n_values;
    self->n_fields = total;
    self->messages = PyMem_Calloc(n ? n : 1, sizeof(Message));
    self->fields = PyMem_Calloc(total ? total : 1, sizeof(Field));
    if (!self->messages || !self->fields) {
        PyErr_NoMemory();
        goto done;
    }
    Py_ssize_t next = 0;
    for (Py_ssize_t m = 0; m < n; m++) {
        if (parse_message(self, &self->messages[m], PyTuple_GET_ITEM(messages, m), m, &next) < 0) {
            goto done;
        }
    }
    self->n_messages = n;
    ok = 1;
done:
    PyBuffer_Release(&crc);
    if (!ok) {
        table_clear(self);
        return -1;
    }
    return 0;
}

/* The raw value of `v`, masked to the field's bits; -1 where the value is refused. */
static int64_t
raw_value(const Field *f, double v)
{
    if (!(v >= f->low && v <= f->high)) { /* NaN fails too */
        return -1;
    }
    if (f->integral && v != floor(v)) {
        return -1;
    }
    const double raw = nearbyint(f->offset == 0 ? v / f->scale : (v - f->offset) / f->scale);
    if (!(fabs(raw) <= 0x1p53)) { /* only a range wider than the signal's bits gets here: no cast past int64 */
        return -1;
    }
    const uint64_t mask = ((uint64_t)1 << f->bits) - 1;
    return (int64_t)((uint64_t)(int64_t)raw & mask);
}

/* Bits shift..shift+bits-1 of the frame read as one integer in the field's byte order. */
static void
place(const Field *f, uint64_t raw, unsigned char *frame, int length)
{
    for (int k = 0; k < f->bits; k++) {
        if ((raw >> k) & 1u) {
            const int q = f->shift + k;
            frame[f->little ? q / 8 : length - 1 - q / 8] |= (unsigned char)(1u << (q % 8));
        }
    }
}

/* Message msg's frame from `values` into `frame` (zeroed here); 0, or -1 if a value is refused. */
static int
pack(const TransmitTable *self, const Message *msg, const Vec *values, int counter, unsigned char *frame)
{
    memset(frame, 0, (size_t)msg->length);
    for (Py_ssize_t k = msg->first; k < msg->first + msg->count; k++) {
        const Field *f = &self->fields[k];
        const int64_t raw = raw_value(f, item(values, f->source));
        if (raw < 0) {
            return -1;
        }
        place(f, (uint64_t)raw, frame, msg->length);
    }
    if (msg->reg >= 0) {
        frame[1] |= (unsigned char)(counter & 0x0F);
        unsigned reg = (unsigned)msg->reg;
        for (int i = 1; i < msg->length; i++) {
            reg = self->crc_table[reg ^ frame[i]];
        }
        frame[0] = (unsigned char)(reg ^ 0xFF);
    }
    return 0;
}

/* encode(values, counter) -> one bytes object per message, or None if a value is refused. */
static PyObject *
table_encode(TransmitTable *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (self->messages == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "TransmitTable: not initialised");
        return NULL;
    }
    if (nargs != 2) {
        PyErr_SetString(PyExc_TypeError, "encode(values, counter) takes two arguments");
        return NULL;
    }
    Vec values;
    if (borrow(args[0], &values, self->n_values, "values") < 0) {
        return NULL;
    }
    const long counter = PyLong_AsLong(args[1]);
    if (counter == -1 && PyErr_Occurred()) {
        return NULL;
    }
    PyObject *frames = PyTuple_New(self->n_messages);
    if (frames == NULL) {
        return NULL;
    }
    unsigned char frame[MAX_LENGTH];
    for (Py_ssize_t m = 0; m < self->n_messages; m++) {
        const Message *msg = &self->messages[m];
        if (pack(self, msg, &values, (int)(counter & 0x0F), frame) < 0) {
            Py_DECREF(frames);
            Py_RETURN_NONE;
        }
        PyObject *data = PyBytes_FromStringAndSize((const char *)frame, msg->length);
        if (data == NULL) {
            Py_DECREF(frames);
            return NULL;
        }
        PyTuple_SET_ITEM(frames, m, data);
    }
    return frames;
}

static PyMethodDef table_methods[] = {
    {"encode", (PyCFunction)(void (*)(void))table_encode, METH_FASTCALL,
     "encode(values, counter) -> one frame (bytes) per message, or None if a value is refused"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject TransmitTableType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "runtime._transmit.TransmitTable",
    .tp_doc = PyDoc_STR("TransmitTable(messages, n_values, crc_table): the runtime's output frames packed from "
                        "a float64 vector (runtime/can_io.py)"),
    .tp_basicsize = sizeof(TransmitTable),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)table_init,
    .tp_dealloc = (destructor)table_dealloc,
    .tp_methods = table_methods,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "runtime._transmit",
    .m_doc = "The runtime's output frames packed in C (runtime/can_io.py).",
    .m_size = -1,
};

PyMODINIT_FUNC
PyInit__transmit(void)
{
    import_array();
    return module_with_type(&module, &TransmitTableType, "TransmitTable");
}
