/* tiltfusion.estimators._update: TiltKalman's / AdaptiveTiltKalman's streaming update as a C type.
 *
 * The arithmetic is _update_step.h, generated from kalman_step (export/update_ext.py); this file only
 * holds the state, checks the arguments as the Python closure does (kalman_equations.make_update) and
 * packs the Estimate. Anything the fast check does not take (not a float, out of range) goes to the
 * Python `checked`, which converts or raises the closure's ParameterError: one set of messages.
 * Build without -ffast-math and with -ffp-contract=off (setup.py): the same IEEE double operations in
 * the same order as the closure and numba's batch loop, so the results are equal to the bit.
 * Step3D (Tilt3D.update) calls numba's own machine code for the 3-D step: only the call and the packing here. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>

typedef struct {
    double inv_T, drift_target, q_angle, q_drift, chi2_gate;
    int use_prev, first_order, gated;
} tf_update_params;

typedef struct {
    double angle, drift, p00, p01, p11;
} tf_update_state;

#include "_update_step.h"

/* a type of step objects (made from Python; no subclasses, no GC: they hold no cycles) */
#define TF_STEP_TYPE(var, name, object, prefix, doc)           \
    static PyTypeObject var = {                                 \
        PyVarObject_HEAD_INIT(NULL, 0)                          \
        .tp_name = "tiltfusion.estimators._update." name,       \
        .tp_basicsize = sizeof(object),                         \
        .tp_flags = Py_TPFLAGS_DEFAULT,                         \
        .tp_doc = doc,                                          \
        .tp_new = PyType_GenericNew,                            \
        .tp_init = (initproc)prefix##_init,                     \
        .tp_dealloc = (destructor)prefix##_dealloc,             \
        .tp_methods = prefix##_methods,                         \
    }

typedef struct {
    PyObject_HEAD
    tf_update_params p;
    tf_update_state x;
    double gyro_prev, r, max_time, max_reading;
    int adaptive;    /* takes extra_var, adds it to r; the gate is on */
    int keep_prev;   /* stores gyro_prev after each step (the closures: use_prev, or adaptive) */
    PyTypeObject *estimate;  /* the Estimate named tuple */
    PyObject *checked;       /* kalman_equations.checked: the slow path of the argument check */
} StepObject;

static const char *const ARG_NAMES[4] = {"gyro", "incl", "dt", "extra_var"};

/* positional and keyword arguments into a[0..nmax), the first nreq required (a[] starts NULL) */
static int
parse_args(const char *const *names, Py_ssize_t nmax, Py_ssize_t nreq, PyObject *const *args, Py_ssize_t nargs,
           PyObject *kwnames, PyObject **a)
{
    if (nargs > nmax) {
        PyErr_Format(PyExc_TypeError, "update() takes %zd positional arguments but %zd were given", nmax, nargs);
        return -1;
    }
    for (Py_ssize_t i = 0; i < nargs; i++)
        a[i] = args[i];
    Py_ssize_t nkw = kwnames ? PyTuple_GET_SIZE(kwnames) : 0;
    for (Py_ssize_t k = 0; k < nkw; k++) {
        PyObject *name = PyTuple_GET_ITEM(kwnames, k);
        Py_ssize_t i = 0;
        while (i < nmax && PyUnicode_CompareWithASCIIString(name, names[i]) != 0)
            i++;
        if (i == nmax) {
            PyErr_Format(PyExc_TypeError, "update() got an unexpected keyword argument '%U'", name);
            return -1;
        }
        if (a[i]) {
            PyErr_Format(PyExc_TypeError, "update() got multiple values for argument '%s'", names[i]);
            return -1;
        }
        a[i] = args[nargs + k];
    }
    for (Py_ssize_t i = 0; i < nreq; i++) {
        if (!a[i]) {
            PyErr_Format(PyExc_TypeError, "update() missing required argument '%s'", names[i]);
            return -1;
        }
    }
    return 0;
}

/* a tuple subclass (a named tuple) of n new floats, the last one a bool if last_bool */
static PyObject *
pack(PyTypeObject *type, const double *v, int n, int last_bool)
{
    PyObject *e = type->tp_alloc(type, n);
    if (!e)
        return NULL;
    for (int i = 0; i < n; i++) {
        PyObject *f;
        if (last_bool && i == n - 1) {
            f = v[i] != 0.0 ? Py_True : Py_False;
            Py_INCREF(f);
        } else if (!(f = PyFloat_FromDouble(v[i]))) {
            Py_DECREF(e);
            return NULL;
        }
        PyTuple_SET_ITEM(e, i, f);
    }
    return e;
}

static PyObject *
step_update(StepObject *self, PyObject *const *args, Py_ssize_t nargs, PyObject *kwnames)
{
    PyObject *a[4] = {NULL, NULL, NULL, NULL};
    if (!self->estimate) {
        PyErr_SetString(PyExc_TypeError, "Step.__init__ was not called");
        return NULL;
    }
    if (!kwnames && (nargs == 3 || (nargs == 4 && self->adaptive))) {
        a[0] = args[0], a[1] = args[1], a[2] = args[2], a[3] = nargs == 4 ? args[3] : NULL;
    } else if (parse_args(ARG_NAMES, self->adaptive ? 4 : 3, 3, args, nargs, kwnames, a) < 0) {
        return NULL;
    }
    double gyro = 0.0, incl = 0.0, dt = 0.0, extra = 0.0;
    int ok = PyFloat_CheckExact(a[0]) && PyFloat_CheckExact(a[1]) && PyFloat_CheckExact(a[2])
             && (!a[3] || PyFloat_CheckExact(a[3]));
    if (ok) {
        gyro = PyFloat_AS_DOUBLE(a[0]), incl = PyFloat_AS_DOUBLE(a[1]), dt = PyFloat_AS_DOUBLE(a[2]);
        extra = a[3] ? PyFloat_AS_DOUBLE(a[3]) : 0.0;
        double mr = self->max_reading;
        ok = 0.0 <= dt && dt <= self->max_time && -mr <= gyro && gyro <= mr
             && ((-mr <= incl && incl <= mr) || incl != incl)
             && (!self->adaptive || (0.0 <= extra && extra < INFINITY));
    }
    if (!ok) {  /* the closure's slow path: None -> nan, numbers -> floats, the rest refused */
        PyObject *got = PyObject_Vectorcall(self->checked, a, a[3] ? 4 : 3, NULL);
        if (!got)
            return NULL;
        PyObject *seq = PySequence_Fast(got, "checked() returns a sequence");
        Py_DECREF(got);
        if (!seq)
            return NULL;
        double v[4];
        for (int i = 0; i < 4; i++) {
            v[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(seq, i));
        }
        Py_DECREF(seq);
        if (PyErr_Occurred())
            return NULL;
        gyro = v[0], incl = v[1], dt = v[2], extra = v[3];
    }
    double y, s;
    tf_update_step(&self->p, &self->x, self->gyro_prev, gyro, incl, dt,
                   self->adaptive ? self->r + extra : self->r, &y, &s);
    if (self->keep_prev)
        self->gyro_prev = gyro;
    double out[7] = {self->x.angle, gyro - self->x.drift, self->x.drift, self->x.p00, self->x.p11, y, s};
    return pack(self->estimate, out, 7, 0);
}

static PyObject *
step_get_state(StepObject *self, PyObject *Py_UNUSED(ignored))
{
    return Py_BuildValue("(dddddd)", self->x.angle, self->x.drift, self->x.p00, self->x.p01, self->x.p11,
                         self->gyro_prev);
}

static PyObject *
step_set_state(StepObject *self, PyObject *value)
{
    PyObject *t = PySequence_Tuple(value);
    if (!t)
        return NULL;
    if (PyTuple_GET_SIZE(t) != 6) {
        PyErr_Format(PyExc_ValueError, "the state has 6 entries (angle, drift, p00, p01, p11, gyro_prev), got %zd",
                     PyTuple_GET_SIZE(t));
        Py_DECREF(t);
        return NULL;
    }
    double v[6];
    for (int i = 0; i < 6; i++)
        v[i] = PyFloat_AsDouble(PyTuple_GET_ITEM(t, i));
    Py_DECREF(t);
    if (PyErr_Occurred())
        return NULL;
    self->x.angle = v[0], self->x.drift = v[1], self->x.p00 = v[2], self->x.p01 = v[3], self->x.p11 = v[4];
    self->gyro_prev = v[5];
    Py_RETURN_NONE;
}

static int
step_init(StepObject *self, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {"estimate", "checked", "angle", "drift", "p00", "p01", "p11", "gyro_prev", "inv_T",
                             "drift_target", "q_angle", "q_drift", "r", "chi2_gate", "first_order", "use_prev",
                             "adaptive", "max_time", "max_reading", NULL};
    PyObject *estimate, *checked;
    int first_order, use_prev, adaptive;
    tf_update_params *p = &self->p;
    tf_update_state *x = &self->x;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "O!Oddddddddddddpppdd", kwlist, &PyType_Type, &estimate,
                                     &checked, &x->angle, &x->drift, &x->p00, &x->p01, &x->p11, &self->gyro_prev,
                                     &p->inv_T, &p->drift_target, &p->q_angle, &p->q_drift, &self->r,
                                     &p->chi2_gate, &first_order, &use_prev, &adaptive, &self->max_time,
                                     &self->max_reading))
        return -1;
    if (!PyType_IsSubtype((PyTypeObject *)estimate, &PyTuple_Type)) {
        PyErr_SetString(PyExc_TypeError, "estimate must be a tuple type (the Estimate named tuple)");
        return -1;
    }
    if (!PyCallable_Check(checked)) {
        PyErr_SetString(PyExc_TypeError, "checked must be callable");
        return -1;
    }
    p->first_order = first_order, p->use_prev = use_prev, p->gated = adaptive;
    self->adaptive = adaptive;
    self->keep_prev = use_prev || adaptive;
    Py_XSETREF(self->estimate, (PyTypeObject *)Py_NewRef(estimate));
    Py_XSETREF(self->checked, Py_NewRef(checked));
    return 0;
}

static void
step_dealloc(StepObject *self)
{
    Py_XDECREF(self->estimate); Py_XDECREF(self->checked);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyMethodDef step_methods[] = {
    {"update", (PyCFunction)(void (*)(void))step_update, METH_FASTCALL | METH_KEYWORDS,
     "update(gyro, incl, dt[, extra_var]) -> Estimate: one step (see TiltKalman.update)"},
    {"get_state", (PyCFunction)step_get_state, METH_NOARGS, "(angle, drift, p00, p01, p11, gyro_prev)"},
    {"set_state", (PyCFunction)step_set_state, METH_O, "set the state from 6 numbers, as get_state returns them"},
    {NULL, NULL, 0, NULL},
};

TF_STEP_TYPE(StepType, "Step", StepObject, step,
             "The [angle, drift] filter's streaming step with its state in C (TiltKalman's compiled update).");

/* ---- Tilt3D.update: the numba-compiled one-sample step (a C-callable function over the filter's buffer,
 * tilt3d_compiled.native_update) called with the seven floats, its 15 outputs packed into a TiltSample. */

typedef int64_t (*tf3_step_fn)(double *buf, double gx, double gy, double gz, double ax, double ay, double az,
                               double dt, double *out);

#define TF3_N_OUT 15

typedef struct {
    PyObject_HEAD
    tf3_step_fn fn;
    double *buf;             /* the data of `owner`, a float64 array the filter holds */
    Py_ssize_t ready;        /* buf[ready] != 0 once the tilt is set: then dt must be > 0 */
    PyObject *owner;
    PyTypeObject *sample;    /* the TiltSample named tuple */
    PyObject *refuse;        /* refuse(dt): raises the filter's ParameterError */
} Step3Object;

static const char *const ARG3_NAMES[7] = {"gx", "gy", "gz", "ax", "ay", "az", "dt"};

static PyObject *
step3_update(Step3Object *self, PyObject *const *args, Py_ssize_t nargs, PyObject *kwnames)
{
    PyObject *a[7] = {NULL, NULL, NULL, NULL, NULL, NULL, NULL};
    PyObject *const *in = args;
    if (!self->fn) {
        PyErr_SetString(PyExc_TypeError, "Step3D.__init__ was not called");
        return NULL;
    }
    if (kwnames || nargs != 7) {
        if (parse_args(ARG3_NAMES, 7, 7, args, nargs, kwnames, a) < 0)
            return NULL;
        in = a;
    }
    double v[7];
    for (int i = 0; i < 7; i++) {
        v[i] = PyFloat_CheckExact(in[i]) ? PyFloat_AS_DOUBLE(in[i]) : PyFloat_AsDouble(in[i]);
        if (v[i] == -1.0 && PyErr_Occurred())
            return NULL;
    }
    if (!(v[6] > 0.0) && self->buf[self->ready] != 0.0) {
        PyObject *r = PyObject_CallOneArg(self->refuse, in[6]);
        Py_XDECREF(r);
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_ValueError, "dt must be > 0 after the first sample");
        return NULL;
    }
    double out[TF3_N_OUT];
    self->fn(self->buf, v[0], v[1], v[2], v[3], v[4], v[5], v[6], out);
    return pack(self->sample, out, TF3_N_OUT, 1);
}

static int
step3_init(Step3Object *self, PyObject *args, PyObject *kwds)
{
    static char *kwlist[] = {"sample", "refuse", "address", "owner", "buf_address", "ready", NULL};
    PyObject *sample, *refuse, *owner;
    unsigned long long address, buf_address;
    Py_ssize_t ready;
    if (!PyArg_ParseTupleAndKeywords(args, kwds, "O!OKOKn", kwlist, &PyType_Type, &sample, &refuse, &address,
                                     &owner, &buf_address, &ready))
        return -1;
    if (!PyType_IsSubtype((PyTypeObject *)sample, &PyTuple_Type) || !PyCallable_Check(refuse) || !address
        || !buf_address || ready < 0) {
        PyErr_SetString(PyExc_TypeError, "Step3D(sample tuple type, refuse callable, function address, owner, "
                                         "buffer address, ready index)");
        return -1;
    }
    self->fn = (tf3_step_fn)(uintptr_t)address;
    self->buf = (double *)(uintptr_t)buf_address;
    self->ready = ready;
    Py_XSETREF(self->owner, Py_NewRef(owner));
    Py_XSETREF(self->sample, (PyTypeObject *)Py_NewRef(sample));
    Py_XSETREF(self->refuse, Py_NewRef(refuse));
    return 0;
}

static void
step3_dealloc(Step3Object *self)
{
    Py_XDECREF(self->owner); Py_XDECREF(self->sample); Py_XDECREF(self->refuse);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyMethodDef step3_methods[] = {
    {"update", (PyCFunction)(void (*)(void))step3_update, METH_FASTCALL | METH_KEYWORDS,
     "update(gx, gy, gz, ax, ay, az, dt) -> TiltSample: one sample (see Tilt3D.update)"},
    {NULL, NULL, 0, NULL},
};

TF_STEP_TYPE(Step3Type, "Step3D", Step3Object, step3,
             "Tilt3D's compiled one-sample step called from C (Tilt3D.update).");

static struct PyModuleDef update_module = {
    PyModuleDef_HEAD_INIT, "_update", "TiltKalman's streaming step compiled (see estimators/_update.c).", -1,
    NULL, NULL, NULL, NULL, NULL,
};

PyMODINIT_FUNC
PyInit__update(void)
{
    if (PyType_Ready(&StepType) < 0 || PyType_Ready(&Step3Type) < 0)
        return NULL;
    PyObject *m = PyModule_Create(&update_module);
    if (!m)
        return NULL;
    Py_INCREF(&StepType);
    Py_INCREF(&Step3Type);
    if (PyModule_AddObject(m, "Step", (PyObject *)&StepType) < 0
        || PyModule_AddObject(m, "Step3D", (PyObject *)&Step3Type) < 0
        || PyModule_AddStringConstant(m, "STEP_DIGEST", TF_UPDATE_STEP_DIGEST) < 0) {
        Py_DECREF(&StepType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
