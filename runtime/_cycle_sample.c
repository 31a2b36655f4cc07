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
sends_id(const char *ids, Py_ssize_t n, uint32_t id)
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
        if (check_ids && !sends_id(ids, n_ids, id)) {
            return 0;
        }
        at += length;
    }
    return at == end;
}

static PyObject *
decode(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 3) {
        PyErr_SetString(PyExc_TypeError, "decode(payload, sends, prefix)");
        return NULL;
    }
    if (!PyBytes_CheckExact(args[0])) {
        PyErr_SetString(PyExc_TypeError, "payload: bytes");
        return NULL;
    }
    const char *ids = NULL;
    Py_ssize_t n_ids = 0;
    const int check_ids = args[1] != Py_None;
    if (check_ids) {
        if (!PyBytes_CheckExact(args[1]) || PyBytes_GET_SIZE(args[1]) % (Py_ssize_t)sizeof(uint32_t) != 0) {
            PyErr_SetString(PyExc_TypeError, "sends: None, or bytes of sorted native uint32 frame IDs");
            return NULL;
        }
        ids = PyBytes_AS_STRING(args[1]);
        n_ids = PyBytes_GET_SIZE(args[1]) / (Py_ssize_t)sizeof(uint32_t);
    }
    unsigned long long prefix;
    if (as_bounded(args[2], 0xFFFFFFFFull, "prefix", -1, &prefix) < 0) {
        return NULL;
    }
    const unsigned char *p = (const unsigned char *)PyBytes_AS_STRING(args[0]);
    const Py_ssize_t size = PyBytes_GET_SIZE(args[0]);
    if (!well_formed(p, size, ids, n_ids, check_ids, (uint32_t)prefix)) {
        Py_RETURN_NONE;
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
    PyObject *seq = PyLong_FromUnsignedLong((unsigned long)get_u32(p + 1));
    PyObject *sample = seq == NULL ? NULL : PyTuple_Pack(2, seq, frames);
    Py_XDECREF(seq);
    Py_DECREF(frames);
    return sample;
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
