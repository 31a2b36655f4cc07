/*
 * runtime._receive: the runtime's receive table (runtime/can_io.py), in C.
 *
 * Why by hand: per received input frame the runtime checks E2E (length, CRC-8H2F over the data
 * ID and the payload, the alive counter and the freshness rules of a periodic stream,
 * protocol/e2e.py), decodes the signals it watches (protocol/compiled_codec.py) and keeps the
 * per-read bookkeeping that turns a stale or replayed frame into an unusable value; per read it
 * closes every message (timeouts, flags, the values the cycle sees). In Python that is ~4 us of
 * a frame and ~1 us a message for a few dozen integer operations; no library offers these rules
 * on preallocated buffers. The Python classes stay the reference: tests/runtime/test_receive_c.py
 * holds this table to protocol.e2e.E2EChecker and CompiledCodec.decode bit for bit.
 *
 * The table holds references to CanIO's three flag arrays (validated once: C-contiguous,
 * aligned, native bool of `rows` items, writable) and copies everything else into memory of its
 * own at construction, where every index, shift and length is checked. Per call no allocation
 * and no Python object is created but the returned bool. Frames are found by a binary search
 * over the sorted frame IDs (a few hundred input messages at most on a bus).
 *
 * Values: raw * scale + offset with the same IEEE operations in the same order as the generated
 * Python decode (which leaves out "+ offset" where it is 0 and the scale positive); an
 * integer-scaled signal exactly in integers, then rounded once to a double, as Python's
 * int -> float conversion does (in 128 bits where the compiler has them: EXACT_BITS).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "_step_buffers.h" /* Vec, borrow, module_with_type: shared by the compiled parts */

#define MAX_LENGTH 64      /* CAN FD */
#define MAX_MESSAGES 65536 /* far above any bus */
#define MAX_ROWS (1 << 20)
#define NO_REFERENCE (-1)

/* Integer-scaled values are computed exactly, as Python's ints are: in 128 bits where the
 * compiler has them (GCC, Clang), else in 64; construction refuses a signal whose
 * |scale| 2^bits + |offset| could reach 2^EXACT_BITS (two bits below the type's range). */
#ifdef __SIZEOF_INT128__
typedef __int128 exact_t;
#define EXACT_BITS 125
#else
typedef int64_t exact_t;
#define EXACT_BITS 61
#endif
#define COUNTER_MASK 0x0F

/* protocol.e2e.E2EStatus, as the read rules need them. */
enum { ST_OK, ST_REPEATED, ST_WRONG_SEQUENCE, ST_BAD_CRC, ST_BAD_LENGTH, ST_STALE, ST_EARLY };

typedef struct {
    Py_ssize_t row;
    int shift, bits, is_signed, little, integral;
    double scale, offset;  /* float-scaled */
    exact_t iscale, ioffset; /* integer-scaled */
} Field;

typedef struct {
    /* the checker: protocol.e2e.E2EChecker(periodic=True) */
    uint32_t frame_id;
    int length, reg, max_delta, timeout_cycles, max_steps;
    int steps, reference, silent, ok_this_cycle;
    unsigned char reference_frame[MAX_LENGTH];
    /* the read bookkeeping (runtime/can_io.py) */
    int has_values, has_held, dirty, flags;
    double stamp, held_stamp;
    int64_t seen, fresh_read, errors;
    Py_ssize_t first, count; /* its fields, in the table's field array */
} Message;

typedef struct {
    PyObject_HEAD
    Py_ssize_t n_messages, n_fields, rows, p, n_fb;
    Message *messages; /* sorted by frame_id */
    Field *fields;
    double *values, *held, *latest; /* per field, per field, per row */
    Py_ssize_t *fb_rows;
    unsigned char crc_table[256];
    PyObject *flag_arrays[3]; /* valid, integrity_now, timeout_now */
    npy_bool *valid, *integrity_now, *timeout_now;
    double oldest;
    int64_t cycle, timeouts, integrity, aged;
} ReceiveTable;

static void
table_clear(ReceiveTable *self)
{
    PyMem_Free(self->messages);
    PyMem_Free(self->fields);
    PyMem_Free(self->values);
    PyMem_Free(self->held);
    PyMem_Free(self->latest);
    PyMem_Free(self->fb_rows);
    self->messages = NULL;
    self->fields = NULL;
    self->values = self->held = self->latest = NULL;
    self->fb_rows = NULL;
    for (int i = 0; i < 3; i++) {
        Py_CLEAR(self->flag_arrays[i]);
    }
    self->valid = self->integrity_now = self->timeout_now = NULL;
    self->n_messages = self->n_fields = self->rows = self->p = self->n_fb = 0;
    self->cycle = self->timeouts = self->integrity = self->aged = 0;
    self->oldest = -INFINITY;
}

static void
table_dealloc(ReceiveTable *self)
{
    table_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static npy_bool *
hold_flags(ReceiveTable *self, int k, PyObject *obj, Py_ssize_t rows, const char *name)
{
    if (!PyArray_Check(obj)) {
        PyErr_Format(PyExc_TypeError, "%s: expected a numpy array", name);
        return NULL;
    }
    PyArrayObject *a = (PyArrayObject *)obj;
    if (PyArray_TYPE(a) != NPY_BOOL || PyArray_NDIM(a) != 1 || PyArray_DIM(a, 0) != rows
        || !PyArray_IS_C_CONTIGUOUS(a) || !PyArray_ISWRITEABLE(a)) {
        PyErr_Format(PyExc_ValueError, "%s: expected a writable, contiguous bool array of %zd items", name, rows);
        return NULL;
    }
    Py_INCREF(obj);
    self->flag_arrays[k] = obj;
    return (npy_bool *)PyArray_DATA(a);
}

/* An integer-scaled signal's scale or offset, exactly: an int (as the DBC reader gives it), or a
 * float holding an integer. */
static int
exact_integer(PyObject *obj, exact_t *out, double *approx)
{
    if (PyLong_Check(obj)) {
        int overflow = 0;
        const long long v = PyLong_AsLongLongAndOverflow(obj, &overflow);
        if (overflow || (v == -1 && PyErr_Occurred())) {
            PyErr_Clear();
            return -1;
        }
        *out = (exact_t)v;
        *approx = (double)v;
        return 0;
    }
    const double v = PyFloat_AsDouble(obj);
    if (v == -1.0 && PyErr_Occurred()) {
        PyErr_Clear();
        return -1;
    }
    if (!isfinite(v) || v != floor(v) || fabs(v) >= ldexp(1.0, 62)) {
        return -1;
    }
    *out = (exact_t)v;
    *approx = v;
    return 0;
}

/* One (row, shift, bits, signed, little_endian, integral, scale, offset) of message `m`. */
static int
parse_field(Field *f, PyObject *spec, Py_ssize_t rows, int length, Py_ssize_t m, Py_ssize_t k)
{
    int is_signed, little, integral;
    PyObject *scale, *offset;
    if (!PyTuple_Check(spec) || !PyArg_ParseTuple(spec, "niipppOO", &f->row, &f->shift, &f->bits, &is_signed,
                                                  &little, &integral, &scale, &offset)) {
        if (!PyErr_Occurred()) {
            PyErr_Format(PyExc_TypeError, "messages[%zd].fields[%zd]: expected a tuple", m, k);
        }
        return -1;
    }
    f->is_signed = is_signed;
    f->little = little;
    f->integral = integral;
    f->scale = PyFloat_AsDouble(scale);
    f->offset = PyFloat_AsDouble(offset);
    if (PyErr_Occurred()) {
        return -1;
    }
    if (f->row < 0 || f->row >= rows) {
        PyErr_Format(PyExc_ValueError, "messages[%zd].fields[%zd]: row %zd outside 0..%zd", m, k, f->row, rows - 1);
        return -1;
    }
    if (f->bits < 1 || f->bits > 64 || f->shift < 0 || f->shift > 8 * length - f->bits) {
        PyErr_Format(PyExc_ValueError, "messages[%zd].fields[%zd]: %d bits at shift %d do not fit %d bytes",
                     m, k, f->bits, f->shift, length);
        return -1;
    }
    if (!isfinite(f->scale) || !isfinite(f->offset) || f->scale == 0) {
        PyErr_Format(PyExc_ValueError, "messages[%zd].fields[%zd]: scale must be finite and nonzero, offset finite",
                     m, k);
        return -1;
    }
    if (integral) {
        double scale_approx, offset_approx;
        if (exact_integer(scale, &f->iscale, &scale_approx) < 0 || exact_integer(offset, &f->ioffset, &offset_approx) < 0) {
            PyErr_Format(PyExc_ValueError, "messages[%zd].fields[%zd]: integer-scaled, but scale or offset is "
                         "not an integer within 2^62", m, k);
            return -1;
        }
        /* |raw| <= 2^bits: the product and the sum must stay exact (the bound's doubles err by
         * 2^-53 relative, far inside the two bits of margin). */
        if (ldexp(fabs(scale_approx), f->bits) + fabs(offset_approx) >= ldexp(1.0, EXACT_BITS)) {
            PyErr_Format(PyExc_ValueError, "messages[%zd].fields[%zd]: an integer-scaled signal of %d bits "
                         "whose values can reach 2^%d", m, k, f->bits, EXACT_BITS);
            return -1;
        }
    }
    return 0;
}

static int
compare_ids(const void *a, const void *b)
{
    const uint32_t x = ((const Message *)a)->frame_id, y = ((const Message *)b)->frame_id;
    return (x > y) - (x < y);
}

/* (frame_id, length, register, max_delta_counter, timeout_cycles, fields) of message `m`. */
static int
parse_message(ReceiveTable *self, Message *msg, PyObject *spec, Py_ssize_t m, Py_ssize_t *next_field,
              unsigned char *row_used)
{
    PyObject *id, *fields;
    memset(msg, 0, sizeof(*msg));
    if (!PyTuple_Check(spec) || !PyArg_ParseTuple(spec, "O!iiiiO!", &PyLong_Type, &id, &msg->length, &msg->reg,
                                                  &msg->max_delta, &msg->timeout_cycles, &PyTuple_Type, &fields)) {
        if (!PyErr_Occurred()) {
            PyErr_Format(PyExc_TypeError, "messages[%zd]: expected a tuple", m);
        }
        return -1;
    }
    const unsigned long frame_id = PyLong_AsUnsignedLong(id);
    if (frame_id == (unsigned long)-1 && PyErr_Occurred()) {
        PyErr_Clear();
        PyErr_Format(PyExc_ValueError, "messages[%zd]: frame_id is no CAN identifier", m);
        return -1;
    }
    if (frame_id > 0x1FFFFFFFUL) {
        PyErr_Format(PyExc_ValueError, "messages[%zd]: frame_id 0x%lx is no CAN identifier", m, frame_id);
        return -1;
    }
    /* protocol.e2e.E2EChecker's own limits */
    if (msg->length < 2 || msg->length > MAX_LENGTH || msg->reg < 0 || msg->reg > 255
        || msg->max_delta < 1 || msg->max_delta > 14 || msg->timeout_cycles < 1) {
        PyErr_Format(PyExc_ValueError, "messages[%zd]: length 2..%d, register 0..255, max_delta_counter 1..14 "
                     "and timeout_cycles >= 1 expected", m, MAX_LENGTH);
        return -1;
    }
    msg->frame_id = (uint32_t)frame_id;
    msg->max_steps = msg->max_delta + 1;
    msg->steps = msg->max_steps;
    msg->reference = NO_REFERENCE;
    msg->stamp = msg->held_stamp = -INFINITY;
    msg->seen = msg->fresh_read = -1;
    msg->flags = -1;
    msg->first = *next_field;
    msg->count = PyTuple_GET_SIZE(fields);
    if (msg->count > self->n_fields - msg->first) {
        PyErr_SetString(PyExc_ValueError, "messages: more fields than rows");
        return -1;
    }
    for (Py_ssize_t k = 0; k < msg->count; k++) {
        Field *f = &self->fields[msg->first + k];
        if (parse_field(f, PyTuple_GET_ITEM(fields, k), self->rows, msg->length, m, k) < 0) {
            return -1;
        }
        if (row_used[f->row]) {
            PyErr_Format(PyExc_ValueError, "messages[%zd].fields[%zd]: row %zd is filled twice", m, k, f->row);
            return -1;
        }
        row_used[f->row] = 1;
    }
    *next_field += msg->count;
    return 0;
}

/* The table's own memory for `n` messages and its rows and feedback entries (zeroed). */
static int
allocate(ReceiveTable *self, Py_ssize_t n)
{
    const Py_ssize_t rows = self->rows ? self->rows : 1;
    self->messages = PyMem_Calloc(n ? n : 1, sizeof(Message));
    self->fields = PyMem_Calloc(rows, sizeof(Field));
    self->values = PyMem_Calloc(rows, sizeof(double));
    self->held = PyMem_Calloc(rows, sizeof(double));
    self->latest = PyMem_Calloc(rows, sizeof(double));
    self->fb_rows = PyMem_Calloc(self->n_fb ? self->n_fb : 1, sizeof(Py_ssize_t));
    return self->messages && self->fields && self->values && self->held && self->latest && self->fb_rows ? 0 : -1;
}

/* Per feedback entry its row, or -1 (no feedback). */
static int
parse_fb_rows(ReceiveTable *self, PyObject *fb_rows)
{
    for (Py_ssize_t j = 0; j < self->n_fb; j++) {
        const Py_ssize_t r = PyLong_AsSsize_t(PyTuple_GET_ITEM(fb_rows, j));
        if (r == -1 && PyErr_Occurred()) {
            return -1;
        }
        if (r < -1 || r >= self->rows) {
            PyErr_Format(PyExc_ValueError, "fb_rows[%zd]: row %zd outside -1..%zd", j, r, self->rows - 1);
            return -1;
        }
        self->fb_rows[j] = r;
    }
    return 0;
}

static int
table_init(ReceiveTable *self, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {"messages", "rows", "p", "fb_rows", "crc_table", "valid", "integrity_now",
                             "timeout_now", NULL};
    PyObject *messages, *fb_rows, *valid, *integrity, *timeout;
    Py_buffer crc;
    Py_ssize_t rows, p;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "O!nnO!y*OOO", kwlist, &PyTuple_Type, &messages, &rows, &p,
                                     &PyTuple_Type, &fb_rows, &crc, &valid, &integrity, &timeout)) {
        return -1;
    }
    table_clear(self);
    int ok = 0;
    unsigned char *row_used = NULL;
    const Py_ssize_t n = PyTuple_GET_SIZE(messages), n_fb = PyTuple_GET_SIZE(fb_rows);
    if (crc.len != 256) {
        PyErr_SetString(PyExc_ValueError, "crc_table: expected 256 bytes");
        goto done;
    }
    memcpy(self->crc_table, crc.buf, 256);
    if (rows < 0 || rows > MAX_ROWS || p < 0 || p > rows || n > MAX_MESSAGES || n_fb > MAX_ROWS) {
        PyErr_SetString(PyExc_ValueError, "ReceiveTable: rows, p, messages or fb_rows out of range");
        goto done;
    }
    self->rows = self->n_fields = rows; /* every row is filled by one field, so fields <= rows */
    self->p = p;
    self->n_fb = n_fb;
    row_used = PyMem_Calloc(rows ? rows : 1, 1);
    if (allocate(self, n) < 0 || row_used == NULL) {
        PyErr_NoMemory();
        goto done;
    }
    if ((self->valid = hold_flags(self, 0, valid, rows, "valid")) == NULL
        || (self->integrity_now = hold_flags(self, 1, integrity, rows, "integrity_now")) == NULL
        || (self->timeout_now = hold_flags(self, 2, timeout, rows, "timeout_now")) == NULL) {
        goto done;
    }
    Py_ssize_t next_field = 0;
    for (Py_ssize_t m = 0; m < n; m++) {
        if (parse_message(self, &self->messages[m], PyTuple_GET_ITEM(messages, m), m, &next_field, row_used) < 0) {
            goto done;
        }
    }
    self->n_fields = next_field;
    self->n_messages = n;
    qsort(self->messages, (size_t)n, sizeof(Message), compare_ids);
    for (Py_ssize_t m = 1; m < n; m++) {
        if (self->messages[m].frame_id == self->messages[m - 1].frame_id) {
            PyErr_Format(PyExc_ValueError, "messages: frame_id 0x%x twice", (unsigned)self->messages[m].frame_id);
            goto done;
        }
    }
    if (parse_fb_rows(self, fb_rows) < 0) {
        goto done;
    }
    ok = 1;
done:
    PyBuffer_Release(&crc);
    PyMem_Free(row_used);
    if (!ok) {
        table_clear(self);
        return -1;
    }
    return 0;
}

static Message *
find(ReceiveTable *self, uint32_t frame_id)
{
    Py_ssize_t lo = 0, hi = self->n_messages;
    while (lo < hi) {
        const Py_ssize_t mid = lo + (hi - lo) / 2;
        const uint32_t id = self->messages[mid].frame_id;
        if (id == frame_id) {
            return &self->messages[mid];
        }
        if (id < frame_id) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    return NULL;
}

/* protocol.e2e.E2EChecker.check, periodic. */
static int
check(ReceiveTable *self, Message *msg, const unsigned char *data, Py_ssize_t len)
{
    if (len != msg->length) {
        return ST_BAD_LENGTH;
    }
    unsigned reg = (unsigned)msg->reg;
    for (Py_ssize_t i = 1; i < len; i++) {
        reg = self->crc_table[reg ^ data[i]];
    }
    if ((unsigned)(data[0] ^ 0xFF) != reg) {
        return ST_BAD_CRC;
    }
    const int counter = data[1] & COUNTER_MASK;
    /* No reference: resynchronise, i.e. accept as if it were the next counter. */
    const int delta = msg->reference == NO_REFERENCE ? 1 : (counter - msg->reference) & COUNTER_MASK;
    if (delta == 0) {
        if (memcmp(data, msg->reference_frame, (size_t)len) == 0) {
            return ST_REPEATED;
        }
        msg->steps = 0;
        msg->ok_this_cycle = 0;
        return ST_STALE;
    }
    msg->reference = counter;
    memcpy(msg->reference_frame, data, (size_t)len);
    if (delta > msg->max_delta) {
        msg->steps = 0;
        return ST_WRONG_SEQUENCE;
    }
    if (delta > msg->steps) {
        msg->steps = 0;
        return ST_EARLY;
    }
    msg->steps -= delta;
    msg->ok_this_cycle = 1;
    return ST_OK;
}

/* protocol.e2e.E2EChecker.end_cycle: 1 for TIMEOUT. */
static int
end_cycle(Message *msg)
{
    if (msg->ok_this_cycle) {
        msg->ok_this_cycle = 0;
        msg->silent = 0;
        msg->steps = 1;
        return 0;
    }
    if (msg->silent < msg->timeout_cycles) {
        msg->silent++;
    }
    msg->steps = msg->silent + 1 < msg->max_steps ? msg->silent + 1 : msg->max_steps;
    if (msg->silent < msg->timeout_cycles) {
        return 0;
    }
    msg->reference = NO_REFERENCE;
    return 1;
}

/* Bits shift..shift+bits-1 of the payload read as one integer in the field's byte order. */
static uint64_t
raw_bits(const Field *f, const unsigned char *data, int length)
{
    uint64_t raw = 0;
    for (int k = f->bits - 1; k >= 0; k--) {
        const int q = f->shift + k;
        const int byte = f->little ? q / 8 : length - 1 - q / 8;
        raw = (raw << 1) | ((data[byte] >> (q % 8)) & 1u);
    }
    return raw;
}

static double
physical(const Field *f, uint64_t raw)
{
    int64_t value = 0; /* a signed raw value, two's complement */
    if (f->is_signed) {
        const uint64_t sign = f->bits < 64 ? (uint64_t)1 << (f->bits - 1) : 0;
        value = f->bits < 64 ? (int64_t)(raw ^ sign) - (int64_t)sign : (int64_t)raw;
    }
    if (f->integral) { /* exact (bounded at construction), then rounded once */
        const exact_t v = f->is_signed ? (exact_t)value : (exact_t)raw;
        return (double)(v * f->iscale + f->ioffset);
    }
    const double product = (f->is_signed ? (double)value : (double)raw) * f->scale;
    return (f->offset == 0 && f->scale > 0) ? product : product + f->offset;
}

static void
decode(ReceiveTable *self, const Message *msg, const unsigned char *data)
{
    if (msg->length <= 8) { /* one little- and one big-endian word, then shifts */
        uint64_t le = 0, be = 0;
        for (int i = msg->length - 1; i >= 0; i--) {
            le = (le << 8) | data[i];
        }
        for (int i = 0; i < msg->length; i++) {
            be = (be << 8) | data[i];
        }
        for (Py_ssize_t k = msg->first; k < msg->first + msg->count; k++) {
            const Field *f = &self->fields[k];
            const uint64_t mask = f->bits == 64 ? ~(uint64_t)0 : (((uint64_t)1 << f->bits) - 1);
            self->values[k] = physical(f, ((f->little ? le : be) >> f->shift) & mask);
        }
        return;
    }
    for (Py_ssize_t k = msg->first; k < msg->first + msg->count; k++) {
        self->values[k] = physical(&self->fields[k], raw_bits(&self->fields[k], data, msg->length));
    }
}

static int
callable_with(ReceiveTable *self, Py_ssize_t nargs, Py_ssize_t expected, const char *signature)
{
    if (self->messages == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "ReceiveTable: not initialised");
        return 0;
    }
    if (nargs != expected) {
        PyErr_Format(PyExc_TypeError, "%s: %zd arguments expected, got %zd", signature, expected, nargs);
        return 0;
    }
    return 1;
}

/* A caller's vector this table writes into: borrow()'s checks, and writable. */
static int
borrow_writable(PyObject *obj, Vec *v, Py_ssize_t count, const char *name)
{
    if (borrow(obj, v, count, name) < 0) {
        return -1;
    }
    if (!PyArray_ISWRITEABLE((PyArrayObject *)obj)) {
        PyErr_Format(PyExc_ValueError, "%s: the array is read-only", name);
        return -1;
    }
    return 0;
}

/* begin(oldest): a read starts; frames stamped before `oldest` (s) are too old to use. */
static PyObject *
table_begin(ReceiveTable *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!callable_with(self, nargs, 1, "begin(oldest)")) {
        return NULL;
    }
    const double oldest = PyFloat_AsDouble(args[0]);
    if (oldest == -1.0 && PyErr_Occurred()) {
        return NULL;
    }
    self->oldest = oldest;
    Py_RETURN_NONE;
}

/* One input frame of `msg`: its check, and its value where it is good and fresh. */
static void
take_frame(ReceiveTable *self, Message *msg, const unsigned char *data, Py_ssize_t len, double timestamp)
{
    double *values = self->values + msg->first, *held = self->held + msg->first;
    if (msg->seen != self->cycle) { /* its first frame this read: the per-read state starts here */
        msg->seen = self->cycle;
        memcpy(held, values, (size_t)msg->count * sizeof(double));
        msg->has_held = msg->has_values;
        msg->held_stamp = msg->stamp;
        msg->errors = 0;
    }
    switch (check(self, msg, data, len)) {
    case ST_OK:
        if (timestamp < self->oldest) {
            self->aged++; /* checked, so the counter follows the stream; too old to use */
            break;
        }
        decode(self, msg, data);
        msg->has_values = msg->dirty = 1;
        msg->stamp = timestamp;
        msg->fresh_read = self->cycle;
        break;
    case ST_STALE: /* two frames with one counter: one is old, so neither is this cycle's value */
        memcpy(values, held, (size_t)msg->count * sizeof(double));
        msg->has_values = msg->has_held;
        msg->dirty = 1;
        msg->stamp = msg->held_stamp;
        msg->fresh_read = -1;
        msg->errors++;
        break;
    case ST_EARLY: /* alone, a burst after a stall: no error */
        break;
    default:
        msg->errors++;
    }
}

/* The input message `id` names, or NULL: a frame ID that is no integer, negative or beyond 29
 * bits is no input (for the caller's other frames), never an error. */
static Message *
message_of(ReceiveTable *self, PyObject *id)
{
    PyObject *index = PyNumber_Index(id); /* an int, or numpy's and any other integer type */
    if (index == NULL) {
        PyErr_Clear();
        return NULL;
    }
    const unsigned long frame_id = PyLong_AsUnsignedLong(index);
    Py_DECREF(index);
    if (frame_id == (unsigned long)-1 && PyErr_Occurred()) {
        PyErr_Clear();
        return NULL;
    }
    return frame_id > 0x1FFFFFFFUL ? NULL : find(self, (uint32_t)frame_id);
}

/* take(frame_id, data, timestamp) -> False where the frame is no input message. */
static PyObject *
table_take(ReceiveTable *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!callable_with(self, nargs, 3, "take(frame_id, data, timestamp)")) {
        return NULL;
    }
    Message *msg = message_of(self, args[0]);
    if (msg == NULL) {
        Py_RETURN_FALSE;
    }
    const double timestamp = PyFloat_AsDouble(args[2]);
    if (timestamp == -1.0 && PyErr_Occurred()) {
        return NULL; /* the receiving bus's own stamp, not the sender's: a bus bug, not a bad frame */
    }
    if (PyBytes_CheckExact(args[1])) { /* the in-process and the Zenoh bus */
        take_frame(self, msg, (const unsigned char *)PyBytes_AS_STRING(args[1]), PyBytes_GET_SIZE(args[1]),
                   timestamp);
    } else if (PyByteArray_Check(args[1])) { /* python-can's buses */
        take_frame(self, msg, (const unsigned char *)PyByteArray_AS_STRING(args[1]), PyByteArray_GET_SIZE(args[1]),
                   timestamp);
    } else {
        Py_buffer view;
        if (PyObject_GetBuffer(args[1], &view, PyBUF_SIMPLE) < 0) { /* no bytes at all: a frame of no length */
            PyErr_Clear();
            take_frame(self, msg, NULL, -1, timestamp);
        } else { /* any other contiguous bytes-like payload */
            take_frame(self, msg, (const unsigned char *)view.buf, view.len, timestamp);
            PyBuffer_Release(&view);
        }
    }
    Py_RETURN_TRUE;
}

/* close(y, fb): end the read on every message, then the values the cycle sees. */
static PyObject *
table_close(ReceiveTable *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!callable_with(self, nargs, 2, "close(y, fb)")) {
        return NULL;
    }
    Vec y, fb;
    if (borrow_writable(args[0], &y, self->p, "y") < 0 || borrow_writable(args[1], &fb, self->n_fb, "fb") < 0) {
        return NULL;
    }
    for (Py_ssize_t m = 0; m < self->n_messages; m++) {
        Message *msg = &self->messages[m];
        const int timeout = end_cycle(msg);
        const int64_t errors = msg->seen == self->cycle ? msg->errors : 0;
        /* By receive time too: a value held from before a stall is as old as its frame. */
        const int too_old = msg->stamp < self->oldest;
        const int timed_out = !msg->has_values || timeout || too_old;
        if (timeout || (too_old && msg->has_values)) {
            self->timeouts++;
        }
        self->integrity += errors;
        const int flags = timed_out + 2 * (errors > 0);
        const Field *fields = self->fields + msg->first;
        if (flags != msg->flags) {
            msg->flags = flags;
            for (Py_ssize_t k = 0; k < msg->count; k++) {
                self->timeout_now[fields[k].row] = (npy_bool)timed_out;
                self->integrity_now[fields[k].row] = (npy_bool)(errors > 0);
                self->valid[fields[k].row] = (npy_bool)!timed_out;
            }
        }
        if (!timed_out && msg->dirty) {
            msg->dirty = 0;
            for (Py_ssize_t k = 0; k < msg->count; k++) {
                self->latest[fields[k].row] = self->values[msg->first + k];
            }
        }
    }
    self->cycle++;
    for (Py_ssize_t i = 0; i < self->p; i++) {
        *(double *)(y.data + i * y.stride) = self->latest[i];
    }
    for (Py_ssize_t j = 0; j < self->n_fb; j++) {
        if (self->fb_rows[j] >= 0) {
            *(double *)(fb.data + j * fb.stride) = self->latest[self->fb_rows[j]];
        }
    }
    Py_RETURN_NONE;
}

/* all_fresh() -> every message took a good, fresh frame in this read (SYNC mode's wait). */
static PyObject *
table_all_fresh(ReceiveTable *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!callable_with(self, nargs, 0, "all_fresh()")) {
        return NULL;
    }
    for (Py_ssize_t m = 0; m < self->n_messages; m++) {
        if (self->messages[m].fresh_read != self->cycle) {
            Py_RETURN_FALSE;
        }
    }
    Py_RETURN_TRUE;
}

/* counts() -> (timeouts, integrity errors, aged frames), cumulative. */
static PyObject *
table_counts(ReceiveTable *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!callable_with(self, nargs, 0, "counts()")) {
        return NULL;
    }
    return Py_BuildValue("(LLL)", (long long)self->timeouts, (long long)self->integrity, (long long)self->aged);
}

static PyMemberDef table_members[] = {
    {"timeouts", T_LONGLONG, offsetof(ReceiveTable, timeouts), READONLY, "receiver cycles that ended in TIMEOUT"},
    {"integrity", T_LONGLONG, offsetof(ReceiveTable, integrity), READONLY, "input frames that were not OK"},
    {"aged", T_LONGLONG, offsetof(ReceiveTable, aged), READONLY, "OK input frames too old to use"},
    {NULL, 0, 0, 0, NULL},
};

static PyMethodDef table_methods[] = {
    {"begin", (PyCFunction)(void (*)(void))table_begin, METH_FASTCALL,
     "begin(oldest): a read starts; a frame stamped before oldest (s) is checked but not used"},
    {"take", (PyCFunction)(void (*)(void))table_take, METH_FASTCALL,
     "take(frame_id, data, timestamp) -> False if the frame is no input message"},
    {"close", (PyCFunction)(void (*)(void))table_close, METH_FASTCALL,
     "close(y, fb): end the read; the inputs into y, the feedback into fb"},
    {"all_fresh", (PyCFunction)(void (*)(void))table_all_fresh, METH_FASTCALL,
     "all_fresh() -> every input message took a good, fresh frame in this read"},
    {"counts", (PyCFunction)(void (*)(void))table_counts, METH_FASTCALL,
     "counts() -> (timeouts, integrity errors, aged frames), cumulative"},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject ReceiveTableType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "runtime._receive.ReceiveTable",
    .tp_doc = PyDoc_STR("ReceiveTable(messages, rows, p, fb_rows, crc_table, valid, integrity_now, timeout_now): "
                        "the runtime's E2E check, decode and read bookkeeping of its input messages "
                        "(runtime/can_io.py)"),
    .tp_basicsize = sizeof(ReceiveTable),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)table_init,
    .tp_dealloc = (destructor)table_dealloc,
    .tp_methods = table_methods,
    .tp_members = table_members,
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "runtime._receive",
    .m_doc = "The runtime's receive table in C (runtime/can_io.py).",
    .m_size = -1,
};

PyMODINIT_FUNC
PyInit__receive(void)
{
    import_array();
    PyObject *mod = module_with_type(&module, &ReceiveTableType, "ReceiveTable");
    if (mod != NULL && PyModule_AddIntConstant(mod, "EXACT_BITS", EXACT_BITS) < 0) {
        Py_CLEAR(mod);
    }
    return mod;
}
