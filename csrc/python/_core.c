/* nanoscan._core: the CPython C-API binding of the C99 core.
 *
 * Arrays arrive through the buffer protocol (C-contiguous float64, validated in
 * Python beforehand), so nothing is copied and numpy headers are not needed at
 * build time. Long runs release the GIL.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include "nanoscan/ns_common.h"

static PyObject *core_version(PyObject *self, PyObject *args) {
    (void)self; (void)args;
    return PyUnicode_FromString(ns_version());
}

static PyMethodDef core_methods[] = {
    {"version", core_version, METH_NOARGS, "Version of the C core."},
    {NULL, NULL, 0, NULL}
};

static struct PyModuleDef core_module = {
    PyModuleDef_HEAD_INIT, "_core", "nanoscan C99 core", -1, core_methods,
    NULL, NULL, NULL, NULL
};

PyMODINIT_FUNC PyInit__core(void) { return PyModule_Create(&core_module); }
