/* What the FMI 2.0 and FMI 3.0 shims (fmi2_shim.c, fmi3_shim.c) share: the parts of a
 * binding of FMI to a Python slave object that do not depend on the FMI version.
 *
 * - the text of a Python exception, "<function>: <Type>: <text>", for the log line that
 *   goes with the fmi*Error it becomes;
 * - value references as a Python list;
 * - the slave's answer as a list of exactly n values;
 * - a loader: Python source defining `load(...)`, run in a fresh namespace and called,
 *   which imports the FMU's slave module from its resources and makes the slave.
 *
 * Every function here needs the GIL. Included once by each shim (static functions). */
#ifndef FMU_SETM_FMI_SHIM_CORE_H
#define FMU_SETM_FMI_SHIM_CORE_H

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <stdarg.h>
#include <stdio.h>

/* "<function>: <Type>: <text>" of the pending Python exception, which is cleared. */
static void core_exception_text(const char *function, char *buffer, size_t size) {
    PyObject *type, *value, *trace;
    PyErr_Fetch(&type, &value, &trace);
    PyErr_NormalizeException(&type, &value, &trace);
    PyObject *str = value ? PyObject_Str(value) : NULL;
    const char *text = str ? PyUnicode_AsUTF8(str) : NULL;
    if (!text) { PyErr_Clear(); text = "(no message)"; }
    snprintf(buffer, size, "%s: %s: %s", function, type ? ((PyTypeObject *)type)->tp_name : "error", text);
    Py_XDECREF(str);
    Py_XDECREF(type);
    Py_XDECREF(value);
    Py_XDECREF(trace);
}

/* The value references as a new list of ints, NULL (a Python exception set) on failure. */
static PyObject *core_vr_list(const unsigned int vr[], size_t n) {
    PyObject *list = PyList_New((Py_ssize_t)n);
    if (!list) return NULL;
    for (size_t i = 0; i < n; i++) {
        PyObject *v = PyLong_FromUnsignedLong(vr[i]);
        if (!v) { Py_DECREF(list); return NULL; }
        PyList_SET_ITEM(list, (Py_ssize_t)i, v);
    }
    return list;
}

/* A sequence of exactly n items as a new list, or NULL with a Python exception set. */
static PyObject *core_exactly(PyObject *values, size_t n, const char *function) {
    PyObject *list = PySequence_List(values);
    if (list && (size_t)PyList_GET_SIZE(list) != n) {
        PyErr_Format(PyExc_ValueError, "%s: the slave returned %zd values for %zu", function,
                     PyList_GET_SIZE(list), n);
        Py_CLEAR(list);
    }
    return list;
}

/* loader (Python source defining load) run in a namespace of its own, then
 * load(*Py_BuildValue(fmt, ...)): the slave, or NULL with a Python exception set. */
static PyObject *core_load(const char *loader, const char *fmt, ...) {
    PyObject *globals = PyDict_New();
    if (!globals) return NULL;
    PyObject *result = NULL;
    if (PyDict_SetItemString(globals, "__builtins__", PyEval_GetBuiltins()) == 0) {
        PyObject *ran = PyRun_String(loader, Py_file_input, globals, globals);
        if (ran) {
            Py_DECREF(ran);
            PyObject *load = PyDict_GetItemString(globals, "load"); /* borrowed */
            va_list va;
            va_start(va, fmt);
            PyObject *args = load ? Py_VaBuildValue(fmt, va) : NULL;
            va_end(va);
            if (args) {
                result = PyObject_CallObject(load, args);
                Py_DECREF(args);
            }
        }
    }
    Py_DECREF(globals);
    return result;
}

#endif
