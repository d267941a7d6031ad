/*
 * The byte layer of the transport's hot path, in C: what a receiver reads of every
 * arrival (scan_command, scan_feedback), the message it builds of the newest one
 * (build_command, build_feedback), and the bytes a sender puts on the wire
 * (encode_fields), each for the common layout of mmteleop.channel.codec only.
 *
 * The Python functions of the same names in codec.py are the reference and the
 * fallback (as heapq is to _heapq): codec rebinds its names to these when this module
 * was built, and whatever is not the common case goes to the Python function, so that
 * every result, error and message is the Python one. tests/test_wire.py holds the two to
 * equality over seeded random messages and bytes.
 *
 * Why C: on one CPU every microsecond between a wake-up and the next put costs about two
 * of latency (docs/transport.md, "Performance"); these five functions were 40 % of the
 * transport's Python work per round trip.
 *
 * Offsets (codec.py's module docstring): schema 0, version 1, seq 2 (u64), t_send 10
 * (f64), then the payload from 18. Command: twist 18 (6 f64), clutch 66 (u8), session 67
 * (u64), passivity 75 (16 f64), 203 bytes. Feedback: q 18 (10 f64), T_world_ee 98 (16
 * f64, row-major), base_moving 226 (u8), manipulability 227, command_age 235 (f64),
 * passivity 243 (8 f64), status "ok" and no extra as the 6 bytes 02 00 'o' 'k' 00 00 from
 * 307: 313 bytes.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#define NPY_NO_DEPRECATED_API NPY_1_7_API_VERSION
#include <numpy/arrayobject.h>

#include <math.h>
#include <stdint.h>
#include <string.h>

#if !defined(__BYTE_ORDER__) || __BYTE_ORDER__ != __ORDER_LITTLE_ENDIAN__
#error "the wire format is little-endian and this module copies bytes as they are"
#endif

#define VERSION 2
#define CMD_PORT 75 /* the passivity blocks: offset, number of f64 */
#define CMD_PORT_N 16
#define CMD_SIZE (CMD_PORT + 8 * CMD_PORT_N)
#define FB_PORT 243
#define FB_PORT_N 8
#define FB_SIZE (FB_PORT + 8 * FB_PORT_N)
#define FB_OK_SIZE (FB_SIZE + 6)
static const unsigned char OK_TAIL[6] = {2, 0, 'o', 'k', 0, 0};

/* Set by setup(): the classes built and the Python functions that serve the rest. */
static PyObject *Message_t, *Command_t, *Feedback_t;
static PyObject *py_scan_command, *py_scan_feedback, *py_build_command, *py_build_feedback, *py_encode_fields;
static PyObject *k_seq, *k_t_send, *k_payload, *k_twist, *k_clutch, *k_session;
static PyObject *k_q, *k_T, *k_moving, *k_manip, *k_age, *k_status, *k_extra, *k_port, *s_ok;
static PyObject *empty_tuple;

static inline uint64_t rd_u64(const unsigned char *p) {
    uint64_t v;
    memcpy(&v, p, 8);
    return v;
}

static inline double rd_f64(const unsigned char *p) {
    double v;
    memcpy(&v, p, 8);
    return v;
}

static int all_finite(const unsigned char *p, int n) {
    for (int i = 0; i < n; i++)
        if (!isfinite(rd_f64(p + 8 * i))) return 0;
    return 1;
}

static int not_ready(void) {
    if (Message_t == NULL) {
        PyErr_SetString(PyExc_RuntimeError, "mmteleop.channel._wire: setup() was not called");
        return 1;
    }
    return 0;
}

/* object.__new__(cls), then object.__setattr__ per field: what a frozen dataclass'
 * __init__ does, without its argument handling. */
static PyObject *new_obj(PyObject *cls) {
    return PyBaseObject_Type.tp_new((PyTypeObject *)cls, empty_tuple, NULL);
}

static int set_field(PyObject *o, PyObject *name, PyObject *value) { /* steals value */
    if (value == NULL) return -1;
    int r = PyObject_GenericSetAttr(o, name, value);
    Py_DECREF(value);
    return r;
}

static PyObject *new_array(const unsigned char *src, int nd, npy_intp *dims, int n) {
    PyObject *a = PyArray_SimpleNew(nd, dims, NPY_FLOAT64); /* owns its data, writable */
    if (a != NULL) memcpy(PyArray_DATA((PyArrayObject *)a), src, 8 * (size_t)n);
    return a;
}

static PyObject *message(const unsigned char *u, PyObject *payload) { /* steals payload */
    if (payload == NULL) return NULL;
    PyObject *m = new_obj(Message_t);
    if (m == NULL || set_field(m, k_seq, PyLong_FromUnsignedLongLong(rd_u64(u + 2))) < 0 ||
        set_field(m, k_t_send, PyFloat_FromDouble(rd_f64(u + 10))) < 0) {
        Py_XDECREF(m);
        Py_DECREF(payload);
        return NULL;
    }
    if (set_field(m, k_payload, payload) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}

static PyObject *scan_command(PyObject *self, PyObject *data) {
    if (not_ready()) return NULL;
    if (!PyBytes_CheckExact(data)) return PyObject_CallOneArg(py_scan_command, data);
    const unsigned char *u = (const unsigned char *)PyBytes_AS_STRING(data);
    if (PyBytes_GET_SIZE(data) != CMD_SIZE || u[0] != 1 || u[1] != VERSION || u[66] > 1) Py_RETURN_NONE;
    /* t_send, the twist and the passivity block */
    int finite = all_finite(u + 10, 7) && all_finite(u + CMD_PORT, CMD_PORT_N);
    return Py_BuildValue("(KdOK)", (unsigned long long)rd_u64(u + 2), rd_f64(u + 10), finite ? Py_True : Py_False,
                         (unsigned long long)rd_u64(u + 67));
}

static PyObject *scan_feedback(PyObject *self, PyObject *data) {
    if (not_ready()) return NULL;
    if (!PyBytes_CheckExact(data)) return PyObject_CallOneArg(py_scan_feedback, data);
    const unsigned char *u = (const unsigned char *)PyBytes_AS_STRING(data);
    if (PyBytes_GET_SIZE(data) != FB_OK_SIZE || u[0] != 2 || u[1] != VERSION ||
        memcmp(u + FB_SIZE, OK_TAIL, sizeof OK_TAIL) != 0 || u[226] > 1)
        Py_RETURN_NONE;
    /* t_send, q, T, manipulability and the passivity block finite; command_age >= 0 (inf
     * is fine, NaN is not) */
    int finite = all_finite(u + 10, 27) && isfinite(rd_f64(u + 227)) && rd_f64(u + 235) >= 0.0 &&
                 all_finite(u + FB_PORT, FB_PORT_N);
    return Py_BuildValue("(KdOi)", (unsigned long long)rd_u64(u + 2), rd_f64(u + 10), finite ? Py_True : Py_False, 0);
}

static PyObject *build_command(PyObject *self, PyObject *data) {
    if (not_ready()) return NULL;
    if (!PyBytes_CheckExact(data) || PyBytes_GET_SIZE(data) != CMD_SIZE)
        return PyObject_CallOneArg(py_build_command, data);
    const unsigned char *u = (const unsigned char *)PyBytes_AS_STRING(data);
    npy_intp d6[1] = {6}, dp[1] = {CMD_PORT_N};
    PyObject *c = new_obj(Command_t);
    if (c == NULL) return NULL;
    if (set_field(c, k_twist, new_array(u + 18, 1, d6, 6)) < 0 ||
        set_field(c, k_clutch, PyBool_FromLong(u[66] == 1)) < 0 ||
        set_field(c, k_session, PyLong_FromUnsignedLongLong(rd_u64(u + 67))) < 0 ||
        set_field(c, k_port, new_array(u + CMD_PORT, 1, dp, CMD_PORT_N)) < 0) {
        Py_DECREF(c);
        return NULL;
    }
    return message(u, c);
}

static PyObject *build_feedback(PyObject *self, PyObject *data) {
    if (not_ready()) return NULL;
    if (!PyBytes_CheckExact(data) || PyBytes_GET_SIZE(data) != FB_OK_SIZE)
        return PyObject_CallOneArg(py_build_feedback, data);
    const unsigned char *u = (const unsigned char *)PyBytes_AS_STRING(data);
    npy_intp d10[1] = {10}, d44[2] = {4, 4}, dp[1] = {FB_PORT_N};
    PyObject *f = new_obj(Feedback_t);
    if (f == NULL) return NULL;
    if (set_field(f, k_q, new_array(u + 18, 1, d10, 10)) < 0 ||
        set_field(f, k_T, new_array(u + 98, 2, d44, 16)) < 0 ||
        set_field(f, k_moving, PyBool_FromLong(u[226] == 1)) < 0 ||
        set_field(f, k_manip, PyFloat_FromDouble(rd_f64(u + 227))) < 0 ||
        set_field(f, k_age, PyFloat_FromDouble(rd_f64(u + 235))) < 0 || set_field(f, k_status, Py_NewRef(s_ok)) < 0 ||
        set_field(f, k_extra, PyDict_New()) < 0 || set_field(f, k_port, new_array(u + FB_PORT, 1, dp, FB_PORT_N)) < 0) {
        Py_DECREF(f);
        return NULL;
    }
    return message(u, f);
}

/* The data of a float64 array as the Python path takes it without converting: exactly an
 * ndarray, native (little-endian) float64, shape `shape`; C-contiguous so that its bytes
 * are tobytes()'s. Returns NULL for anything else (no exception set). */
static const unsigned char *f8_data(PyObject *a, int nd, const npy_intp *shape) {
    if (Py_TYPE(a) != &PyArray_Type) return NULL;
    PyArrayObject *x = (PyArrayObject *)a;
    if (PyArray_TYPE(x) != NPY_FLOAT64 || !PyArray_ISNOTSWAPPED(x) || PyArray_NDIM(x) != nd ||
        !PyArray_IS_C_CONTIGUOUS(x))
        return NULL;
    for (int i = 0; i < nd; i++)
        if (PyArray_DIM(x, i) != shape[i]) return NULL;
    return (const unsigned char *)PyArray_DATA(x);
}

/* An exact int in [0, 2**64) (bool and numpy integers go to Python, which says what it
 * accepts); 0 if not. */
static int as_u64(PyObject *v, uint64_t *out) {
    if (!PyLong_CheckExact(v)) return 0;
    unsigned long long x = PyLong_AsUnsignedLongLong(v);
    if (x == (unsigned long long)-1 && PyErr_Occurred()) {
        PyErr_Clear();
        return 0;
    }
    *out = x;
    return 1;
}

static int is_empty_ok(PyObject *status, PyObject *extra) {
    return PyUnicode_CheckExact(status) && PyUnicode_CompareWithASCIIString(status, "ok") == 0 &&
           PyDict_CheckExact(extra) && PyDict_GET_SIZE(extra) == 0;
}

/* 1: written, 0: not the common case, -1: error set. */
static int encode_command(PyObject *p, PyObject *session, unsigned char *buf) {
    static const npy_intp s6[1] = {6}, sp[1] = {CMD_PORT_N};
    PyObject *tw = PyObject_GetAttr(p, k_twist), *cl = PyObject_GetAttr(p, k_clutch), *se = NULL, *pv = NULL;
    int r = -1;
    if (tw == NULL || cl == NULL || (pv = PyObject_GetAttr(p, k_port)) == NULL) goto done;
    se = session == Py_None ? PyObject_GetAttr(p, k_session) : Py_NewRef(session);
    if (se == NULL) goto done;
    const unsigned char *a = f8_data(tw, 1, s6), *b = f8_data(pv, 1, sp);
    uint64_t s;
    r = 0;
    if (a == NULL || b == NULL || !PyBool_Check(cl) || !as_u64(se, &s)) goto done;
    buf[0] = 1;
    memcpy(buf + 18, a, 48);
    buf[66] = cl == Py_True;
    memcpy(buf + 67, &s, 8);
    memcpy(buf + CMD_PORT, b, 8 * CMD_PORT_N);
    r = 1;
done:
    Py_XDECREF(tw);
    Py_XDECREF(cl);
    Py_XDECREF(se);
    Py_XDECREF(pv);
    return r;
}

static int encode_feedback(PyObject *p, unsigned char *buf) {
    static const npy_intp s10[1] = {10}, s44[2] = {4, 4}, sp[1] = {FB_PORT_N};
    PyObject *f[8] = {NULL};
    PyObject *names[8] = {k_q, k_T, k_moving, k_manip, k_age, k_status, k_extra, k_port};
    int r = -1;
    for (int i = 0; i < 8; i++)
        if ((f[i] = PyObject_GetAttr(p, names[i])) == NULL) goto done;
    const unsigned char *q = f8_data(f[0], 1, s10), *T = f8_data(f[1], 2, s44), *pv = f8_data(f[7], 1, sp);
    r = 0;
    if (q == NULL || T == NULL || pv == NULL || !PyBool_Check(f[2]) || !PyFloat_Check(f[3]) ||
        !PyFloat_Check(f[4]) || !is_empty_ok(f[5], f[6]))
        goto done;
    double m = PyFloat_AsDouble(f[3]), g = PyFloat_AsDouble(f[4]); /* float(): numpy's too */
    buf[0] = 2;
    memcpy(buf + 18, q, 80);
    memcpy(buf + 98, T, 128);
    buf[226] = f[2] == Py_True;
    memcpy(buf + 227, &m, 8);
    memcpy(buf + 235, &g, 8);
    memcpy(buf + FB_PORT, pv, 8 * FB_PORT_N);
    memcpy(buf + FB_SIZE, OK_TAIL, sizeof OK_TAIL);
    r = 1;
done:
    for (int i = 0; i < 8; i++) Py_XDECREF(f[i]);
    return r;
}

static PyObject *encode_fields(PyObject *self, PyObject *const *args, Py_ssize_t nargs, PyObject *kwnames) {
    if (not_ready()) return NULL;
    if (kwnames != NULL || nargs < 3 || nargs > 4) /* keywords, or a wrong call: Python's */
        return PyObject_Vectorcall(py_encode_fields, args, nargs, kwnames);
    PyObject *p = args[2], *session = nargs == 4 ? args[3] : Py_None;
    uint64_t seq;
    if (!as_u64(args[0], &seq) || !PyFloat_Check(args[1]))
        return PyObject_Vectorcall(py_encode_fields, args, nargs, NULL);
    double t = PyFloat_AsDouble(args[1]);
    unsigned char buf[FB_OK_SIZE];
    int r = 0;
    Py_ssize_t n = 0;
    if ((PyObject *)Py_TYPE(p) == Command_t) {
        r = encode_command(p, session, buf);
        n = CMD_SIZE;
    } else if ((PyObject *)Py_TYPE(p) == Feedback_t && session == Py_None) {
        r = encode_feedback(p, buf);
        n = FB_OK_SIZE;
    }
    if (r < 0) return NULL;
    if (r == 0) return PyObject_Vectorcall(py_encode_fields, args, nargs, NULL);
    buf[1] = VERSION;
    memcpy(buf + 2, &seq, 8);
    memcpy(buf + 10, &t, 8);
    return PyBytes_FromStringAndSize((const char *)buf, n);
}

static PyObject *setup(PyObject *self, PyObject *args) {
    PyObject *o[8];
    if (!PyArg_ParseTuple(args, "OOOOOOOO:setup", &o[0], &o[1], &o[2], &o[3], &o[4], &o[5], &o[6], &o[7]))
        return NULL;
    for (int i = 0; i < 3; i++)
        if (!PyType_Check(o[i])) return PyErr_Format(PyExc_TypeError, "setup: argument %d must be a class", i + 1);
    for (int i = 0; i < 8; i++) Py_INCREF(o[i]);
    Py_XSETREF(Message_t, o[0]);
    Py_XSETREF(Command_t, o[1]);
    Py_XSETREF(Feedback_t, o[2]);
    Py_XSETREF(py_scan_command, o[3]);
    Py_XSETREF(py_scan_feedback, o[4]);
    Py_XSETREF(py_build_command, o[5]);
    Py_XSETREF(py_build_feedback, o[6]);
    Py_XSETREF(py_encode_fields, o[7]);
    Py_RETURN_NONE;
}

static PyMethodDef methods[] = {
    {"setup", setup, METH_VARARGS,
     "setup(Message, MasterCommand, SlaveFeedback, scan_command, scan_feedback, build_command, "
     "build_feedback, encode_fields): the classes to build and the Python functions for the rest."},
    {"scan_command", scan_command, METH_O, "C version of mmteleop.channel.codec.scan_command."},
    {"scan_feedback", scan_feedback, METH_O, "C version of mmteleop.channel.codec.scan_feedback."},
    {"build_command", build_command, METH_O, "C version of mmteleop.channel.codec.build_command."},
    {"build_feedback", build_feedback, METH_O, "C version of mmteleop.channel.codec.build_feedback."},
    {"encode_fields", (PyCFunction)(void (*)(void))encode_fields, METH_FASTCALL | METH_KEYWORDS,
     "C version of mmteleop.channel.codec.encode_fields."},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "mmteleop.channel._wire",
                                    "The transport's byte layer in C (see codec.py).", -1, methods,
                                    NULL, NULL, NULL, NULL};

PyMODINIT_FUNC PyInit__wire(void) {
    import_array(); /* an ImportError on a numpy it was not built for: codec falls back */
    struct {
        PyObject **slot;
        const char *text;
    } names[] = {{&k_seq, "seq"},           {&k_t_send, "t_send"},       {&k_payload, "payload"},
                 {&k_twist, "twist_ee"},    {&k_clutch, "clutch"},       {&k_session, "session"},
                 {&k_q, "q"},               {&k_T, "T_world_ee"},        {&k_moving, "base_moving"},
                 {&k_manip, "manipulability"}, {&k_age, "command_age"}, {&k_status, "status"},
                 {&k_extra, "extra"},       {&k_port, "passivity"}, {&s_ok, "ok"}};
    for (size_t i = 0; i < sizeof names / sizeof names[0]; i++)
        if ((*names[i].slot = PyUnicode_InternFromString(names[i].text)) == NULL) return NULL;
    if ((empty_tuple = PyTuple_New(0)) == NULL) return NULL;
    PyObject *m = PyModule_Create(&module);
    /* The layout this file was written for: codec.py uses it only if its own agrees. */
    if (m == NULL || PyModule_AddIntConstant(m, "VERSION", VERSION) < 0 ||
        PyModule_AddIntConstant(m, "CMD_SIZE", CMD_SIZE) < 0 || PyModule_AddIntConstant(m, "FB_OK_SIZE", FB_OK_SIZE) < 0 ||
        PyModule_AddObject(m, "OK_TAIL", PyBytes_FromStringAndSize((const char *)OK_TAIL, sizeof OK_TAIL)) < 0) {
        Py_XDECREF(m);
        return NULL;
    }
    return m;
}
