/*
 * runtime._cycle_sample: the Zenoh bus's cycle samples (protocol/zenoh_sample.py) packed and
 * read in C.
 *
 * Why by hand: every plant I/O round trip over Zenoh packs one sample and reads one in each
 * process, on Zenoh's callback thread and right before a put. In Python that is a few dozen
 * struct calls, slices and tuples per sample, which cost three to five times their warm cost on
 * the cold caches a round trip starts on (BENCHMARKS.md, "Zenoh I/O round trip"); no library
 * parses this format. protocol.zenoh_sample stays the reference and the source of every refusal's
 * message: decode() returns None for any sample the reference refuses, and the caller asks the
 * reference why. tests/runtime/test_cycle_sample_c.py holds both functions to the reference bit
 * for bit, on hostile random payloads too.
 *
 * frames() reads a sample straight into the frames the bus hands its reader: for each frame the
 * node takes, an object of the in-process bus's read-only frame type (runtime.inproc_bus.DataFrame)
 * with the five slots runtime.inproc_bus.data_frame fills, filled here the way it fills them
 * (object.__setattr__, i.e. PyObject_GenericSetAttr, since the type refuses ordinary assignment).
 * Building them was most of a sample's reading in Python.
 *
 * Hostile input is bounded before it is read: the payload's size first, the frame count next,
 * each frame's length against what is left; nothing is allocated for a refused sample.
 * CRC-32 (zlib's, reflected 0xEDB88320) by table: zlib's headers are not needed to build.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

/* protocol.zenoh_sample's constants; the test checks they agree. */
#define FORMAT 2
#define MAX_FRAMES 64
#define MAX_DATA_LENGTH 64
#define MAX_FRAME_ID 0x1FFFFFFFu
#define HEADER 6 /* version uint8, seq uint32, count uint8 */
#define ENTRY 5  /* frame_id uint32, length uint8 */
#define CRC 4
#define MIN_SAMPLE (HEADER + CRC)
#define MAX_SAMPLE (MIN_SAMPLE + MAX_FRAMES * (ENTRY + MAX_DATA_LENGTH))

static uint32_t crc_table[256];

static void
build_crc_table(void)
{
    for (uint32_t i = 0; i < 256; i++) {
        uint32_t c = i;
        for (int bit = 0; bit < 8; bit++) {
            c = (c & 1u) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
        }
        crc_table[i] = c;
    }
}

/* zlib.crc32(data, value) */
static uint32_t
crc32_update(uint32_t value, const unsigned char *data, Py_ssize_t n)
{
    uint32_t c = ~value;
    for (Py_ssize_t i = 0; i < n; i++) {
        c = crc_table[(c ^ data[i]) & 0xFFu] ^ (c >> 8);
    }
    return ~c;
}

static uint32_t
get_u32(const unsigned char *p)
{
    return (uint32_t)p[0] | ((uint32_t)p[1] << 8) | ((uint32_t)p[2] << 16) | ((uint32_t)p[3] << 24);
}

static void
put_u32(unsigned char *p, uint32_t v)
{
    p[0] = (unsigned char)v;
    p[1] = (unsigned char)(v >> 8);
    p[2] = (unsigned char)(v >> 16);
    p[3] = (unsigned char)(v >> 24);
}

/* An int-like `obj` (operator.index) in 0..`max` into `out`: TypeError for no integer,
 * ValueError naming `name` (and the item, for `index` >= 0) for one out of range. */
static int
as_bounded(PyObject *obj, unsigned long long max, const char *name, Py_ssize_t index, unsigned long long *out)
{
    PyObject *number = PyNumber_Index(obj);
    if (number == NULL) {
        return -1;
    }
    const unsigned long long v = PyLong_AsUnsignedLongLong(number);
    Py_DECREF(number);
    if (v == (unsigned long long)-1 && PyErr_Occurred()) {
        if (!PyErr_ExceptionMatches(PyExc_OverflowError)) {
            return -1; /* MemoryError and the like pass through */
        }
        PyErr_Clear();
    } else if (v <= max) {
        *out = v;
        return 0;
    }
    if (index >= 0) {
        PyErr_Format(PyExc_ValueError, "%s[%zd]: not in 0..%llu", name, index, max);
    } else {
        PyErr_Format(PyExc_ValueError, "%s: not in 0..%llu", name, max);
    }
    return -1;
}

/* True if `id` is among the `n` sorted native uint32 IDs at `ids` (a node's few dozen
 * messages at most; read with memcpy: bytes data need not be aligned for uint32). */
static int
has_id(const char *ids, Py_ssize_t n, uint32_t id)
{
    Py_ssize_t lo = 0, hi = n;
    while (lo < hi) {
        const Py_ssize_t mid = lo + (hi - lo) / 2;
        uint32_t at;
        memcpy(&at, ids + mid * (Py_ssize_t)sizeof(uint32_t), sizeof at);
        if (at < id) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    uint32_t found = 0;
    if (lo < n) {
        memcpy(&found, ids + lo * (Py_ssize_t)sizeof(uint32_t), sizeof found);
    }
    return lo < n && found == id;
}

/* True if the sample is one the reference accepts (every check of protocol.zenoh_sample.decode_cycle). */
static int
well_formed(const unsigned char *p, Py_ssize_t size, const char *ids, Py_ssize_t n_ids, int check_ids,
            uint32_t prefix)
{
    if (size < MIN_SAMPLE || size > MAX_SAMPLE) {
        return 0;
    }
    const Py_ssize_t end = size - CRC;
    if (crc32_update(prefix, p, end) != get_u32(p + end) || p[0] != FORMAT || p[5] > MAX_FRAMES) {
        return 0;
    }
    Py_ssize_t at = HEADER;
    for (int i = 0; i < p[5]; i++) {
        if (at + ENTRY > end) {
            return 0;
        }
        const uint32_t id = get_u32(p + at);
        const Py_ssize_t length = p[at + 4];
        at += ENTRY;
        if (length > MAX_DATA_LENGTH || at + length > end || id > MAX_FRAME_ID) {
            return 0;
        }
        if (check_ids && !has_id(ids, n_ids, id)) {
            return 0;
        }
        at += length;
    }
    return at == end;
}

/* `obj` as a node's frame IDs: None (any ID, `*ids` NULL) or bytes of sorted native uint32 IDs. */
static int
as_ids(PyObject *obj, const char *name, int none_ok, const char **ids, Py_ssize_t *n)
{
    *ids = NULL;
    *n = 0;
    if (obj == Py_None && none_ok) {
        return 0;
    }
    if (!PyBytes_CheckExact(obj) || PyBytes_GET_SIZE(obj) % (Py_ssize_t)sizeof(uint32_t) != 0) {
        PyErr_Format(PyExc_TypeError, "%s: %sbytes of sorted native uint32 frame IDs", name, none_ok ? "None, or " : "");
        return -1;
    }
    *ids = PyBytes_AS_STRING(obj);
    *n = PyBytes_GET_SIZE(obj) / (Py_ssize_t)sizeof(uint32_t);
    return 0;
}

/* The arguments every reading takes, (payload, sends, prefix): 1 with the payload in `*p` if
 * the reference accepts the sample (its counts and lengths then bound every read of it), 0 if
 * it refuses it, -1 with an exception set. */
static int
accepted(PyObject *const *args, const unsigned char **p)
{
    if (!PyBytes_CheckExact(args[0])) {
        PyErr_SetString(PyExc_TypeError, "payload: bytes");
        return -1;
    }
    const char *ids;
    Py_ssize_t n_ids;
    unsigned long long prefix;
    if (as_ids(args[1], "sends", 1, &ids, &n_ids) < 0 || as_bounded(args[2], 0xFFFFFFFFull, "prefix", -1, &prefix) < 0) {
        return -1;
    }
    *p = (const unsigned char *)PyBytes_AS_STRING(args[0]);
    return well_formed(*p, PyBytes_GET_SIZE(args[0]), ids, n_ids, ids != NULL, (uint32_t)prefix);
}

/* (seq, frames): the sample's counter and `frames`, whose reference is stolen. */
static PyObject *
with_seq(const unsigned char *p, PyObject *frames)
{
    PyObject *seq = PyLong_FromUnsignedLong((unsigned long)get_u32(p + 1));
    PyObject *sample = seq == NULL ? NULL : PyTuple_Pack(2, seq, frames);
    Py_XDECREF(seq);
    Py_DECREF(frames);
    return sample;
}

static PyObject *
decode(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "decode(payload, sends, prefix)");
        return NULL;
    }
    const unsigned char *p;
    const int ok = accepted(args, &p);
    if (ok <= 0) {
        return ok < 0 ? NULL : Py_NewRef(Py_None);
    }
    const int count = p[5];
    PyObject *frames = PyTuple_New(count);
    if (frames == NULL) {
        return NULL;
    }
    Py_ssize_t at = HEADER;
    for (int i = 0; i < count; i++) {
        const Py_ssize_t length = p[at + 4];
        PyObject *id = PyLong_FromUnsignedLong((unsigned long)get_u32(p + at));
        PyObject *data = id == NULL ? NULL : PyBytes_FromStringAndSize((const char *)p + at + ENTRY, length);
        PyObject *frame = data == NULL ? NULL : PyTuple_Pack(2, id, data);
        Py_XDECREF(id);
        Py_XDECREF(data);
        if (frame == NULL) {
            Py_DECREF(frames);
            return NULL;
        }
        PyTuple_SET_ITEM(frames, i, frame);
        at += ENTRY + length;
    }
    return with_seq(p, frames);
}

/* The slots runtime.inproc_bus.data_frame fills, by name (interned at import). */
static PyObject *name_id, *name_channel, *name_dlc, *name_data, *name_timestamp;

/* A frame of `type` as runtime.inproc_bus.data_frame builds it: object.__new__, then its five
 * slots set with object.__setattr__ (channel None). */
static PyObject *
new_frame(PyTypeObject *type, uint32_t frame_id, const unsigned char *data, Py_ssize_t length, PyObject *stamp)
{
    PyObject *frame = type->tp_alloc(type, 0);
    if (frame == NULL) {
        return NULL;
    }
    PyObject *id = PyLong_FromUnsignedLong((unsigned long)frame_id);
    PyObject *dlc = PyLong_FromSsize_t(length);
    PyObject *bytes = PyBytes_FromStringAndSize((const char *)data, length);
    int failed = id == NULL || dlc == NULL || bytes == NULL;
    failed = failed || PyObject_GenericSetAttr(frame, name_id, id) < 0;
    failed = failed || PyObject_GenericSetAttr(frame, name_channel, Py_None) < 0;
    failed = failed || PyObject_GenericSetAttr(frame, name_dlc, dlc) < 0;
    failed = failed || PyObject_GenericSetAttr(frame, name_data, bytes) < 0;
    failed = failed || PyObject_GenericSetAttr(frame, name_timestamp, stamp) < 0;
    Py_XDECREF(id);
    Py_XDECREF(dlc);
    Py_XDECREF(bytes);
    if (failed) {
        Py_DECREF(frame);
        return NULL;
    }
    return frame;
}

static PyObject *
frames(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 6) {
        PyErr_SetString(PyExc_TypeError, "frames(payload, sends, prefix, takes, frame_type, stamp)");
        return NULL;
    }
    const char *takes;
    Py_ssize_t n_takes;
    if (as_ids(args[3], "takes", 0, &takes, &n_takes) < 0) {
        return NULL;
    }
    /* A class made in Python whose instances object.__new__ makes (as data_frame makes them):
     * tp_alloc without its type's own tp_new is sound for such a class only. */
    PyTypeObject *type = PyType_Check(args[4]) ? (PyTypeObject *)args[4] : NULL;
    if (type == NULL || !PyType_HasFeature(type, Py_TPFLAGS_HEAPTYPE) || type->tp_new != PyBaseObject_Type.tp_new
        || type->tp_itemsize != 0) {
        PyErr_SetString(PyExc_TypeError, "frame_type: a Python class that object.__new__ makes (runtime.inproc_bus.DataFrame)");
        return NULL;
    }
    if (!PyFloat_CheckExact(args[5])) {
        PyErr_SetString(PyExc_TypeError, "stamp: float");
        return NULL;
    }
    const unsigned char *p;
    const int ok = accepted(args, &p);
    if (ok <= 0) {
        return ok < 0 ? NULL : Py_NewRef(Py_None);
    }
    PyObject *out = PyList_New(0);
    if (out == NULL) {
        return NULL;
    }
    Py_ssize_t at = HEADER;
    for (int i = 0; i < p[5]; i++) {
        const uint32_t id = get_u32(p + at);
        const Py_ssize_t length = p[at + 4];
        if (has_id(takes, n_takes, id)) {
            PyObject *frame = new_frame(type, id, p + at + ENTRY, length, args[5]);
            if (frame == NULL || PyList_Append(out, frame) < 0) {
                Py_XDECREF(frame);
                Py_DECREF(out);
                return NULL;
            }
            Py_DECREF(frame);
        }
        at += ENTRY + length;
    }
    return with_seq(p, out);
}

static PyObject *
pack(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "pack(seq, frames, prefix)");
        return NULL;
    }
    unsigned long long prefix;
    const unsigned long long seq = PyLong_AsUnsignedLongLongMask(args[0]); /* & 0xFFFFFFFF, as the reference */
    if (seq == (unsigned long long)-1 && PyErr_Occurred()) {
        return NULL;
    }
    if (as_bounded(args[2], 0xFFFFFFFFull, "prefix", -1, &prefix) < 0) {
        return NULL;
    }
    /* A tuple of its own: its items stay alive and in place whatever a buffer export runs. */
    PyObject *seqobj = PySequence_Tuple(args[1]);
    if (seqobj == NULL) {
        return NULL;
    }
    const Py_ssize_t count = PyTuple_GET_SIZE(seqobj);
    if (count > MAX_FRAMES) {
        Py_DECREF(seqobj);
        PyErr_Format(PyExc_ValueError, "frames: %zd, at most %d", count, MAX_FRAMES);
        return NULL;
    }
    unsigned char out[MAX_SAMPLE];
    out[0] = FORMAT;
    put_u32(out + 1, (uint32_t)seq);
    out[5] = (unsigned char)count;
    Py_ssize_t at = HEADER;
    for (Py_ssize_t i = 0; i < count; i++) {
        PyObject *frame = PyTuple_GET_ITEM(seqobj, i);
        if (!PyTuple_Check(frame) || PyTuple_GET_SIZE(frame) != 2) {
            Py_DECREF(seqobj);
            PyErr_Format(PyExc_TypeError, "frames[%zd]: a (frame ID, bytes) tuple", i);
            return NULL;
        }
        unsigned long long id;
        if (as_bounded(PyTuple_GET_ITEM(frame, 0), MAX_FRAME_ID, "frames", i, &id) < 0) {
            Py_DECREF(seqobj);
            return NULL;
        }
        Py_buffer data;
        if (PyObject_GetBuffer(PyTuple_GET_ITEM(frame, 1), &data, PyBUF_SIMPLE) < 0) {
            Py_DECREF(seqobj);
            return NULL;
        }
        if (data.len > MAX_DATA_LENGTH) {
            PyErr_Format(PyExc_ValueError, "frames[%zd]: %zd data bytes, at most %d", i, data.len, MAX_DATA_LENGTH);
            PyBuffer_Release(&data);
            Py_DECREF(seqobj);
            return NULL;
        }
        put_u32(out + at, (uint32_t)id);
        out[at + 4] = (unsigned char)data.len;
        memcpy(out + at + ENTRY, data.buf, (size_t)data.len);
        at += ENTRY + data.len;
        PyBuffer_Release(&data);
    }
    Py_DECREF(seqobj);
    put_u32(out + at, crc32_update((uint32_t)prefix, out, at));
    return PyBytes_FromStringAndSize((const char *)out, at + CRC);
}

static PyMethodDef methods[] = {
    {"decode", (PyCFunction)(void (*)(void))decode, METH_FASTCALL,
     "decode(payload, sends, prefix) -> (seq, ((frame ID, data), ...)), or None for a sample "
     "protocol.zenoh_sample.decode_cycle refuses; sends: None (any ID) or bytes of sorted native uint32 IDs"},
    {"frames", (PyCFunction)(void (*)(void))frames, METH_FASTCALL,
     "frames(payload, sends, prefix, takes, frame_type, stamp) -> (seq, [frame, ...]), or None as decode: "
     "the frames whose IDs are in takes (bytes of sorted native uint32 IDs), in the sample's order, each a "
     "frame_type built as runtime.inproc_bus.data_frame builds one, stamped stamp (float, s)"},
    {"pack", (PyCFunction)(void (*)(void))pack, METH_FASTCALL,
     "pack(seq, frames, prefix) -> bytes: protocol.zenoh_sample.pack_cycle"},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef module = {
    PyModuleDef_HEAD_INIT,
    .m_name = "runtime._cycle_sample",
    .m_doc = "The Zenoh bus's cycle samples packed and read in C (protocol/zenoh_sample.py).",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC
PyInit__cycle_sample(void)
{
    build_crc_table();
    name_id = PyUnicode_InternFromString("arbitration_id");
    name_channel = PyUnicode_InternFromString("channel");
    name_dlc = PyUnicode_InternFromString("dlc");
    name_data = PyUnicode_InternFromString("data");
    name_timestamp = PyUnicode_InternFromString("timestamp");
    if (name_id == NULL || name_channel == NULL || name_dlc == NULL || name_data == NULL || name_timestamp == NULL) {
        return NULL;
    }
    PyObject *mod = PyModule_Create(&module);
    if (mod == NULL) {
        return NULL;
    }
    if (PyModule_AddIntConstant(mod, "FORMAT", FORMAT) < 0 || PyModule_AddIntConstant(mod, "MAX_FRAMES", MAX_FRAMES) < 0
        || PyModule_AddIntConstant(mod, "MAX_DATA_LENGTH", MAX_DATA_LENGTH) < 0
        || PyModule_AddIntConstant(mod, "MAX_SAMPLE_LENGTH", MAX_SAMPLE) < 0) {
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
