/* A python-can Message for a classic data frame, its slots filled in C.
 *
 * The compiled tick (rt_ctrl.native) builds three or four Messages a tick; setting
 * their twelve slots one attribute at a time (drivers/can_frame.py) was a fifth of
 * the in-process protocol stack's tick. This module fills the same slots with the
 * same values, found at import through the class's own member descriptors, and
 * refuses to load (ImportError; the Python builder is used) if the class is not the
 * one it knows: twelve object slots and __weakref__, as python-can 4.x has.
 * Built with the compiled tick only (rt-ctrl native build); never in a pure run.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>

/* the slots, in the order of SLOT_NAMES */
enum { ARB, BRS, CHANNEL, DATA, DLC, ESI, ERR, EXT, FD, RTR, RX, TS, NSLOTS };
static const char *const SLOT_NAMES[NSLOTS] = {
    "arbitration_id", "bitrate_switch", "channel", "data", "dlc", "error_state_indicator",
    "is_error_frame", "is_extended_id", "is_fd", "is_remote_frame", "is_rx", "timestamp",
};

static PyTypeObject *message_type; /* can.Message, one reference held */
static Py_ssize_t slot_offset[NSLOTS];
static PyObject *zero; /* 0.0 */

#define SLOT(m, i) (*(PyObject **)((char *)(m) + slot_offset[i]))

static PyObject *
frame(PyObject *module, PyObject *const *args, Py_ssize_t nargs)
{
    (void)module;
    if (nargs != 2) {
        PyErr_Format(PyExc_TypeError, "frame() takes 2 arguments (%zd given)", nargs);
        return NULL;
    }
    PyObject *arb = args[0], *data = args[1], *buf;
    if (!PyLong_Check(arb)) {
        PyErr_Format(PyExc_TypeError, "arbitration_id: int expected, got %.100s",
                     Py_TYPE(arb)->tp_name);
        return NULL;
    }
    if (PyByteArray_Check(data)) {
        buf = Py_NewRef(data);
    } else if (PyBytes_CheckExact(data)) {
        buf = PyByteArray_FromStringAndSize(PyBytes_AS_STRING(data), PyBytes_GET_SIZE(data));
    } else {
        buf = PyByteArray_FromObject(data);
    }
    if (buf == NULL)
        return NULL;
    PyObject *dlc = PyLong_FromSsize_t(PyByteArray_GET_SIZE(buf));
    if (dlc == NULL) {
        Py_DECREF(buf);
        return NULL;
    }
    PyObject *m = message_type->tp_alloc(message_type, 0);
    if (m == NULL) {
        Py_DECREF(buf);
        Py_DECREF(dlc);
        return NULL;
    }
    SLOT(m, TS) = Py_NewRef(zero);
    SLOT(m, ARB) = Py_NewRef(arb);
    SLOT(m, EXT) = Py_NewRef(Py_False);
    SLOT(m, RTR) = Py_NewRef(Py_False);
    SLOT(m, ERR) = Py_NewRef(Py_False);
    SLOT(m, CHANNEL) = Py_NewRef(Py_None);
    SLOT(m, FD) = Py_NewRef(Py_False);
    SLOT(m, RX) = Py_NewRef(Py_True);
    SLOT(m, BRS) = Py_NewRef(Py_False);
    SLOT(m, ESI) = Py_NewRef(Py_False);
    SLOT(m, DATA) = buf;
    SLOT(m, DLC) = dlc;
    return m;
}

static PyMethodDef methods[] = {
    {"frame", (PyCFunction)(void (*)(void))frame, METH_FASTCALL,
     "frame(arbitration_id, data) -> can.Message: drivers.can_frame.frame, in C."},
    {NULL, NULL, 0, NULL},
};

static int
known_layout(PyObject *cls)
{
    /* the class's __slots__ must be exactly ours plus __weakref__ */
    PyObject *slots = PyObject_GetAttrString(cls, "__slots__");
    if (slots == NULL)
        return -1;
    PyObject *have = PySet_New(slots);
    Py_DECREF(slots);
    if (have == NULL)
        return -1;
    int ok = PySet_GET_SIZE(have) == NSLOTS + 1;
    PyObject *dict = ((PyTypeObject *)cls)->tp_dict;
    for (int i = 0; ok && i < NSLOTS; i++) {
        PyObject *name = PyUnicode_FromString(SLOT_NAMES[i]);
        if (name == NULL) {
            Py_DECREF(have);
            return -1;
        }
        int in = PySet_Contains(have, name);
        PyObject *d = in == 1 ? PyDict_GetItemWithError(dict, name) : NULL;
        Py_DECREF(name);
        if (in < 0 || PyErr_Occurred()) {
            Py_DECREF(have);
            return -1;
        }
        if (d == NULL || !Py_IS_TYPE(d, &PyMemberDescr_Type)) {
            ok = 0;
            break;
        }
        PyMemberDef *def = ((PyMemberDescrObject *)d)->d_member;
        if (def->type != T_OBJECT_EX || (def->flags & READONLY)) {
            ok = 0;
            break;
        }
        slot_offset[i] = def->offset;
    }
    Py_DECREF(have);
    return ok;
}

static struct PyModuleDef module_def = {
    .m_base = PyModuleDef_HEAD_INIT,
    .m_name = "rt_ctrl.drivers._can_message",
    .m_doc = "can.Message for a classic data frame, its slots filled in C (the compiled tick).",
    .m_size = -1,
    .m_methods = methods,
};

PyMODINIT_FUNC
PyInit__can_message(void)
{
    PyObject *can = PyImport_ImportModule("can");
    if (can == NULL)
        return NULL;
    PyObject *cls = PyObject_GetAttrString(can, "Message");
    Py_DECREF(can);
    if (cls == NULL)
        return NULL;
    if (!PyType_Check(cls) || ((PyTypeObject *)cls)->tp_new != PyBaseObject_Type.tp_new) {
        Py_DECREF(cls);
        PyErr_SetString(PyExc_ImportError, "can.Message is not the class this module fills");
        return NULL;
    }
    int ok = known_layout(cls);
    if (ok != 1) {
        Py_DECREF(cls);
        if (ok == 0)
            PyErr_SetString(PyExc_ImportError,
                            "can.Message's slots are not the twelve this module fills");
        return NULL;
    }
    zero = PyFloat_FromDouble(0.0);
    if (zero == NULL) {
        Py_DECREF(cls);
        return NULL;
    }
    message_type = (PyTypeObject *)cls;
    return PyModule_Create(&module_def);
}
