/* An FMI 2.0 Co-Simulation binary whose model is a Python object (built by
 * fmu_setm/fmi/build.py; the Python side is models/fmi_slave.py's Fmi2Slave).
 *
 * Every fmi2 function takes the GIL for the length of the call (importers such as fmpy
 * call through ctypes with it released, libcosim from threads of its own), converts its
 * C arguments, calls the matching `_fmi2_*` method of the slave and converts the answer
 * back. The status of each call is the slave's: the method returns it (the worst status
 * the slave logged during the call, at most fmi2Error); a Python exception is fmi2Error
 * plus one log line "<function>: <Type>: <text>", and the instance stays as sound as the
 * slave left it: nothing is released twice, the next call works on the same object.
 *
 * Messages reach the importer's logger only while it has logging on (loggingOn,
 * fmi2SetDebugLogging): fmpy's default callbacks share one global logger that may point
 * at a freed one, so an FMU that logs unasked can crash a master.
 *
 * Interpreter: the importer is normally a Python process, whose interpreter is borrowed.
 * In a process without one the first fmi2Instantiate starts it (the Python this FMU was
 * built with, where the slave's modules must be importable) and it is never finalised:
 * the instances' objects then outlive nothing they depend on.
 *
 * At fmi2Instantiate the loader reads resources/fmu_setm_model.txt (module, class, guid),
 * refuses another GUID, and executes the module under a name unique to the instance
 * (two instances never share module globals), with the resources folder on sys.path
 * while it runs: the plant's script imports its physics, slave base and state table from there (a
 * module of the same name from another FMU's folder is imported again from this one).
 *
 * Strings handed out by fmi2GetString point into Python bytes objects the instance
 * keeps until its next call (FMI 2.0's lifetime); FMU states are Python objects, one
 * reference each, released by fmi2FreeFMUstate or fmi2FreeInstance. The FMUs never
 * declare canSerializeFMUstate: the serialisation functions answer fmi2Error here.
 */
#define _GNU_SOURCE
#include "fmi_shim_core.h"

#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

/* the slave's methods the shim calls, looked up once per (re)created slave object */
enum {
    M_SET_DEBUG_LOGGING, M_SETUP_EXPERIMENT, M_ENTER_INIT, M_EXIT_INIT, M_TERMINATE, M_RESET,
    M_GET_REAL, M_GET_INTEGER, M_GET_BOOLEAN, M_GET_STRING,
    M_SET_REAL, M_SET_INTEGER, M_SET_BOOLEAN, M_SET_STRING,
    M_GET_STATE, M_SET_STATE, M_DO_STEP, M_GET_STATUS, M_FREE_INSTANCE, N_METHODS
};

static const char *METHOD_NAMES[N_METHODS] = {
    "_fmi2_set_debug_logging", "_fmi2_setup_experiment", "_fmi2_enter_initialization_mode",
    "_fmi2_exit_initialization_mode", "_fmi2_terminate", "_fmi2_reset",
    "_fmi2_get_real", "_fmi2_get_integer", "_fmi2_get_boolean", "_fmi2_get_string",
    "_fmi2_set_real", "_fmi2_set_integer", "_fmi2_set_boolean", "_fmi2_set_string",
    "_fmi2_get_fmu_state", "_fmi2_set_fmu_state", "_fmi2_do_step", "_fmi2_get_status",
    "_fmi2_free_instance",
};

typedef struct {
    PyObject *model;
    PyObject *method[N_METHODS];
    PyObject *module_name; /* the instance's key in sys.modules, removed at fmi2FreeInstance */
    PyObject *keep;        /* the bytes the last fmi2GetString pointed into */
    PyObject *logger;      /* the callable the slave logs through (its capsule points here) */
    fmi2CallbackFunctions functions;
    int logging_on;
    char name[256];
} Shim;

static unsigned long instance_counter = 0; /* guarded by the GIL */

static void say(const fmi2CallbackFunctions *f, const char *name, fmi2Status status, const char *category,
                const char *text) {
    if (f != NULL && f->logger != NULL)
        f->logger(f->componentEnvironment, name, status, category, "%s", text);
}

static void shim_say(Shim *s, fmi2Status status, const char *category, const char *text) {
    if (s->logging_on) say(&s->functions, s->name, status, category, text);
}

static void shim_fmt(Shim *s, const char *fmt, ...) {
    char text[1024];
    va_list va;
    va_start(va, fmt);
    vsnprintf(text, sizeof text, fmt, va);
    va_end(va);
    shim_say(s, fmi2Error, "logStatusError", text);
}

static void log_exception(Shim *s, const char *function) {
    char buffer[2048];
    core_exception_text(function, buffer, sizeof buffer);
    shim_say(s, fmi2Error, "logStatusError", buffer);
}

/* The slave's answer as a status: an int 0..4, fmi2Fatal capped at fmi2Error (a slave
 * that decides its instance is lost says so with an error: the importer may free it). */
static fmi2Status as_status(Shim *s, const char *function, PyObject *r) {
    long v = PyLong_AsLong(r);
    if (v == -1 && PyErr_Occurred()) { log_exception(s, function); return fmi2Error; }
    if (v < fmi2OK || v > fmi2Fatal) {
        shim_fmt(s, "%s: the slave answered status %ld, not an FMI 2.0 status", function, v);
        return fmi2Error;
    }
    return v > fmi2Error ? fmi2Error : (fmi2Status)v;
}

/* method(*args); NULL (logged) on an exception. Steals the reference to args. */
static PyObject *call(Shim *s, const char *function, int m, PyObject *args) {
    PyObject *r = args ? PyObject_Call(s->method[m], args, NULL) : NULL;
    Py_XDECREF(args);
    if (!r) log_exception(s, function);
    return r;
}

/* A call whose answer is a status only. */
static fmi2Status call_status(Shim *s, const char *function, int m, PyObject *args) {
    PyObject *r = call(s, function, m, args);
    if (!r) return fmi2Error;
    fmi2Status status = as_status(s, function, r);
    Py_DECREF(r);
    return status;
}

/* An answer (status, value): the status, and *value a new reference, or fmi2Error and NULL. */
static fmi2Status call_pair(Shim *s, const char *function, int m, PyObject *args, PyObject **value) {
    *value = NULL;
    PyObject *r = call(s, function, m, args);
    if (!r) return fmi2Error;
    fmi2Status status = fmi2Error;
    if (PyTuple_Check(r) && PyTuple_GET_SIZE(r) == 2) {
        status = as_status(s, function, PyTuple_GET_ITEM(r, 0));
        *value = Py_NewRef(PyTuple_GET_ITEM(r, 1));
    } else {
        shim_fmt(s, "%s: the slave answered no (status, value) pair", function);
    }
    Py_DECREF(r);
    return status;
}

static int bind_methods(Shim *s) {
    for (int m = 0; m < N_METHODS; m++) {
        Py_CLEAR(s->method[m]);
        s->method[m] = PyObject_GetAttrString(s->model, METHOD_NAMES[m]);
        if (!s->method[m]) return -1;
    }
    return 0;
}

#define BEGIN(function)                                                   \
    Shim *s = (Shim *)c;                                                  \
    const char *fn_name = function;                                       \
    (void)fn_name;                                                        \
    if (!s) return fmi2Error;                                             \
    PyGILState_STATE gil = PyGILState_Ensure();                           \
    Py_CLEAR(s->keep);

#define END(status)                                                       \
    do { fmi2Status end_status_ = (status); PyGILState_Release(gil); return end_status_; } while (0)

static PyObject *vr_list(const fmi2ValueReference vr[], size_t n) { return core_vr_list(vr, n); }

/* ---------------------------------------------------------------- logger */

/* slave.logger(status, category, message): the slave's way into the importer's log. */
static PyObject *logger_call(PyObject *capsule, PyObject *args) {
    int status;
    const char *category, *message;
    if (!PyArg_ParseTuple(args, "iss", &status, &category, &message)) return NULL;
    Shim *s = (Shim *)PyCapsule_GetPointer(capsule, "fmu_setm.fmi.fmi2_shim");
    if (!s) return NULL;
    shim_say(s, (fmi2Status)status, category, message);
    Py_RETURN_NONE;
}

static PyMethodDef logger_def = {"logger", logger_call, METH_VARARGS, "log through the importer's logger"};

/* ---------------------------------------------------------------- instantiation */

static const char *LOADER =
    "def load(location, module_name, instance_name, guid, visible, logging_on):\n"
    "    import importlib.util, os, sys, urllib.parse, urllib.request\n"
    "    if location.startswith('file:'):\n"
    "        url = urllib.parse.urlparse(location)\n"
    "        if url.netloc not in ('', 'localhost'):\n"
    "            raise ValueError(f'fmuResourceLocation {location!r} is not a local file URI')\n"
    "        resources = urllib.request.url2pathname(url.path)\n"
    "    else:\n"
    "        resources = location\n"
    "    resources = os.path.normpath(resources)\n"
    "    with open(os.path.join(resources, 'fmu_setm_model.txt'), encoding='utf-8') as f:\n"
    "        info = dict(line.split('=', 1) for line in f.read().splitlines() if '=' in line)\n"
    "    if guid != info['guid']:\n"
    "        raise ValueError(f'GUID {guid} is not this FMU\\'s, {info[\"guid\"]} (its modelDescription.xml): '\n"
    "                         'instantiate it with the model description it came with')\n"
    "    # the script's own modules (the plant's physics and slave base) come from this folder:\n"
    "    # one of the same name imported from another FMU's is set aside for this import\n"
    "    here = os.path.realpath(resources)\n"
    "    for entry in os.listdir(resources):\n"
    "        name = entry[:-3] if entry.endswith('.py') else None\n"
    "        held = sys.modules.get(name) if name and name != info['module'] else None\n"
    "        if held is not None and os.path.dirname(os.path.realpath(getattr(held, '__file__', None) or '')) != here:\n"
    "            del sys.modules[name]\n"
    "    spec = importlib.util.spec_from_file_location(module_name, os.path.join(resources, info['module'] + '.py'))\n"
    "    module = importlib.util.module_from_spec(spec)\n"
    "    sys.modules[module_name] = module\n"
    "    added = resources not in sys.path\n"
    "    if added:\n"
    "        sys.path.insert(0, resources)\n"
    "    try:\n"
    "        spec.loader.exec_module(module)\n"
    "        return getattr(module, info['class'])(instance_name=instance_name, resources=resources,\n"
    "                                              visible=visible, logging_on=logging_on)\n"
    "    except BaseException:\n"
    "        del sys.modules[module_name]\n"
    "        raise\n"
    "    finally:\n"
    "        if added and resources in sys.path:\n"
    "            sys.path.remove(resources)\n";

static PyObject *load_model(const char *location, PyObject *module_name, const char *instance_name,
                            const char *guid, int visible, int logging_on) {
    return core_load(LOADER, "(sOssOO)", location, module_name, instance_name, guid,
                     visible ? Py_True : Py_False, logging_on ? Py_True : Py_False);
}

/* The slave's logger is the shim's; the capsule points at s, so it is dropped before s. */
static int attach(Shim *s) {
    if (!s->logger) {
        PyObject *capsule = PyCapsule_New(s, "fmu_setm.fmi.fmi2_shim", NULL);
        s->logger = capsule ? PyCFunction_New(&logger_def, capsule) : NULL;
        Py_XDECREF(capsule);
        if (!s->logger) return -1;
    }
    if (PyObject_SetAttrString(s->model, "logger", s->logger) < 0) return -1;
    return bind_methods(s);
}

/* A process without a Python interpreter (a C importer) gets one, never finalised. */
static int ensure_interpreter(void) {
    if (Py_IsInitialized()) return 1;
    /* the importer loaded this library, and libpython with it, privately (RTLD_LOCAL):
       the extension modules Python imports resolve the C API from the global scope */
    Dl_info info;
    if (dladdr((void *)&Py_InitializeEx, &info) && info.dli_fname)
        dlopen(info.dli_fname, RTLD_NOW | RTLD_NOLOAD | RTLD_GLOBAL);
    Py_InitializeEx(0);
    if (!Py_IsInitialized()) return 0;
    PyEval_SaveThread(); /* every call takes the GIL as in a Python importer */
    return 1;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn) {
    const char *name = instanceName ? instanceName : "";
    if (fmuType != fmi2CoSimulation) {
        if (loggingOn) say(functions, name, fmi2Error, "logStatusError",
                           "fmi2Instantiate: this FMU supports Co-Simulation only");
        return NULL;
    }
    if (!fmuResourceLocation) {
        if (loggingOn) say(functions, name, fmi2Error, "logStatusError",
                           "fmi2Instantiate: fmuResourceLocation is NULL, the model cannot be found");
        return NULL;
    }
    if (!ensure_interpreter()) {
        if (loggingOn) say(functions, name, fmi2Error, "logStatusError",
                           "fmi2Instantiate: no Python interpreter could be started in this process");
        return NULL;
    }
    Shim *s = (Shim *)calloc(1, sizeof(Shim));
    if (!s) return NULL;
    if (functions) s->functions = *functions;
    s->logging_on = loggingOn ? 1 : 0;
    snprintf(s->name, sizeof s->name, "%s", name);
    PyGILState_STATE gil = PyGILState_Ensure();
    s->module_name = PyUnicode_FromFormat("_fmu_setm_fmi2_instance_%lu", ++instance_counter);
    s->model = s->module_name ? load_model(fmuResourceLocation, s->module_name, name, fmuGUID ? fmuGUID : "",
                                           visible, loggingOn) : NULL;
    if (s->model && attach(s) < 0) Py_CLEAR(s->model);
    if (!s->model) {
        log_exception(s, "fmi2Instantiate");
        PyObject *modules = PyImport_GetModuleDict();
        if (s->module_name && PyDict_GetItem(modules, s->module_name) && PyDict_DelItem(modules, s->module_name) < 0)
            PyErr_Clear();
        for (int m = 0; m < N_METHODS; m++) Py_CLEAR(s->method[m]);
        Py_CLEAR(s->logger);
        Py_CLEAR(s->module_name);
        free(s);
        s = NULL;
    }
    PyGILState_Release(gil);
    return s;
}

void fmi2FreeInstance(fmi2Component c) {
    Shim *s = (Shim *)c;
    if (!s) return;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject *r = call(s, "fmi2FreeInstance", M_FREE_INSTANCE, PyTuple_New(0));
    Py_XDECREF(r);
    if (PyObject_SetAttrString(s->model, "logger", Py_None) < 0) PyErr_Clear();
    PyObject *modules = PyImport_GetModuleDict(); /* borrowed */
    if (PyDict_GetItem(modules, s->module_name) && PyDict_DelItem(modules, s->module_name) < 0) PyErr_Clear();
    for (int m = 0; m < N_METHODS; m++) Py_CLEAR(s->method[m]);
    Py_CLEAR(s->keep);
    Py_CLEAR(s->model);
    Py_CLEAR(s->logger);
    Py_CLEAR(s->module_name);
    PyGILState_Release(gil);
    free(s);
}

/* ---------------------------------------------------------------- life cycle */

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[]) {
    BEGIN("fmi2SetDebugLogging");
    s->logging_on = loggingOn ? 1 : 0;
    PyObject *list = PyList_New((Py_ssize_t)nCategories);
    for (size_t i = 0; list && i < nCategories; i++) {
        PyObject *name = PyUnicode_FromString(categories && categories[i] ? categories[i] : "");
        if (!name) { Py_CLEAR(list); break; }
        PyList_SET_ITEM(list, (Py_ssize_t)i, name);
    }
    fmi2Status status = list ? call_status(s, fn_name, M_SET_DEBUG_LOGGING,
                                           Py_BuildValue("(ON)", loggingOn ? Py_True : Py_False, list))
                             : (log_exception(s, fn_name), fmi2Error);
    END(status);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime) {
    BEGIN("fmi2SetupExperiment");
    PyObject *tol = toleranceDefined ? PyFloat_FromDouble(tolerance) : Py_NewRef(Py_None);
    PyObject *stop = stopTimeDefined ? PyFloat_FromDouble(stopTime) : Py_NewRef(Py_None);
    fmi2Status status = call_status(s, fn_name, M_SETUP_EXPERIMENT, Py_BuildValue("(NdN)", tol, startTime, stop));
    END(status);
}

static fmi2Status simple(fmi2Component c, const char *function, int m) {
    BEGIN(function);
    fmi2Status status = call_status(s, fn_name, m, PyTuple_New(0));
    END(status);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) {
    return simple(c, "fmi2EnterInitializationMode", M_ENTER_INIT);
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    return simple(c, "fmi2ExitInitializationMode", M_EXIT_INIT);
}

fmi2Status fmi2Terminate(fmi2Component c) {
    return simple(c, "fmi2Terminate", M_TERMINATE);
}

/* The slave answers (status, the object that is the instance from now on): a new one
 * as at instantiation, or the same when it refuses. */
fmi2Status fmi2Reset(fmi2Component c) {
    BEGIN("fmi2Reset");
    PyObject *fresh = NULL;
    fmi2Status status = call_pair(s, fn_name, M_RESET, PyTuple_New(0), &fresh);
    if (fresh && fresh != s->model && fresh != Py_None) {
        PyObject *old = s->model;
        s->model = fresh;
        fresh = NULL;
        if (attach(s) < 0) {
            log_exception(s, fn_name);
            Py_SETREF(s->model, old);   /* the old object, as it was */
            if (bind_methods(s) < 0) PyErr_Clear();
            status = fmi2Error;
        } else {
            PyObject *r = PyObject_CallMethod(old, "_fmi2_free_instance", NULL);
            if (!r) log_exception(s, fn_name);
            Py_XDECREF(r);
            if (PyObject_SetAttrString(old, "logger", Py_None) < 0) PyErr_Clear();
            Py_DECREF(old);
        }
    }
    Py_XDECREF(fresh);
    END(status);
}

/* ---------------------------------------------------------------- variables */

typedef enum { K_REAL, K_INTEGER, K_BOOLEAN } Kind;

static int store(Kind k, PyObject *o, void *values, size_t i) {
    if (k == K_REAL) {
        double d = PyFloat_AsDouble(o);
        if (d == -1.0 && PyErr_Occurred()) return -1;
        ((fmi2Real *)values)[i] = d;
    } else if (k == K_INTEGER) {
        long v = PyLong_AsLong(o);
        if (v == -1 && PyErr_Occurred()) return -1;
        if (v < INT32_MIN || v > INT32_MAX) {
            PyErr_Format(PyExc_OverflowError, "value %ld is out of the fmi2Integer range", v);
            return -1;
        }
        ((fmi2Integer *)values)[i] = (fmi2Integer)v;
    } else {
        int b = PyObject_IsTrue(o);
        if (b < 0) return -1;
        ((fmi2Boolean *)values)[i] = b ? fmi2True : fmi2False;
    }
    return 0;
}

static PyObject *load_value(Kind k, const void *values, size_t i) {
    if (k == K_REAL) return PyFloat_FromDouble(((const fmi2Real *)values)[i]);
    if (k == K_INTEGER) return PyLong_FromLong(((const fmi2Integer *)values)[i]);
    return PyBool_FromLong(((const fmi2Boolean *)values)[i] != fmi2False);
}

/* The slave's values as a list of exactly n items (a new reference), or NULL (logged). */
static PyObject *exactly(Shim *s, const char *function, PyObject *values, size_t n) {
    PyObject *list = core_exactly(values, n, function);
    if (!list) log_exception(s, function);
    return list;
}

static fmi2Status get_values(fmi2Component c, const char *function, int m, Kind k,
                             const fmi2ValueReference vr[], size_t nvr, void *values) {
    BEGIN(function);
    if (nvr == 0) END(fmi2OK);
    if (!vr || !values) {
        shim_fmt(s, "%s: a null pointer for %zu values", fn_name, nvr);
        END(fmi2Error);
    }
    PyObject *got = NULL;
    fmi2Status status = call_pair(s, fn_name, m, Py_BuildValue("(N)", vr_list(vr, nvr)), &got);
    PyObject *list = got ? exactly(s, fn_name, got, nvr) : NULL;
    Py_XDECREF(got);
    if (!list) status = fmi2Error;
    for (size_t i = 0; list && i < nvr; i++) {
        if (store(k, PyList_GET_ITEM(list, (Py_ssize_t)i), values, i) < 0) {
            log_exception(s, fn_name);
            status = fmi2Error;
            break;
        }
    }
    Py_XDECREF(list);
    END(status);
}

static fmi2Status set_values(fmi2Component c, const char *function, int m, Kind k,
                             const fmi2ValueReference vr[], size_t nvr, const void *values) {
    BEGIN(function);
    if (nvr == 0) END(fmi2OK);
    if (!vr || !values) {
        shim_fmt(s, "%s: a null pointer for %zu values; nothing set", fn_name, nvr);
        END(fmi2Error);
    }
    PyObject *list = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; list && i < nvr; i++) {
        PyObject *v = load_value(k, values, i);
        if (!v) { Py_CLEAR(list); break; }
        PyList_SET_ITEM(list, (Py_ssize_t)i, v);
    }
    fmi2Status status = list ? call_status(s, fn_name, m, Py_BuildValue("(NN)", vr_list(vr, nvr), list))
                             : (log_exception(s, fn_name), fmi2Error);
    END(status);
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[]) {
    return get_values(c, "fmi2GetReal", M_GET_REAL, K_REAL, vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[]) {
    return get_values(c, "fmi2GetInteger", M_GET_INTEGER, K_INTEGER, vr, nvr, value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[]) {
    return get_values(c, "fmi2GetBoolean", M_GET_BOOLEAN, K_BOOLEAN, vr, nvr, value);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[]) {
    return set_values(c, "fmi2SetReal", M_SET_REAL, K_REAL, vr, nvr, value);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[]) {
    return set_values(c, "fmi2SetInteger", M_SET_INTEGER, K_INTEGER, vr, nvr, value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[]) {
    return set_values(c, "fmi2SetBoolean", M_SET_BOOLEAN, K_BOOLEAN, vr, nvr, value);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[]) {
    BEGIN("fmi2GetString");
    if (nvr == 0) END(fmi2OK);
    if (!vr || !value) {
        shim_fmt(s, "%s: a null pointer for %zu values", fn_name, nvr);
        END(fmi2Error);
    }
    PyObject *got = NULL;
    fmi2Status status = call_pair(s, fn_name, M_GET_STRING, Py_BuildValue("(N)", vr_list(vr, nvr)), &got);
    PyObject *list = got ? exactly(s, fn_name, got, nvr) : NULL;
    Py_XDECREF(got);
    for (size_t i = 0; list && i < nvr; i++) {
        PyObject *item = PyList_GET_ITEM(list, (Py_ssize_t)i);
        PyObject *b = PyUnicode_Check(item) ? PyUnicode_AsUTF8String(item) : PyBytes_FromObject(item);
        if (!b) { log_exception(s, fn_name); Py_CLEAR(list); break; }
        PyList_SetItem(list, (Py_ssize_t)i, b);
    }
    if (list) {
        for (size_t i = 0; i < nvr; i++) value[i] = PyBytes_AS_STRING(PyList_GET_ITEM(list, (Py_ssize_t)i));
        s->keep = list;
    } else {
        status = fmi2Error;
    }
    END(status);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[]) {
    BEGIN("fmi2SetString");
    if (nvr == 0) END(fmi2OK);
    if (!vr || !value) {
        shim_fmt(s, "%s: a null pointer for %zu values; nothing set", fn_name, nvr);
        END(fmi2Error);
    }
    for (size_t i = 0; i < nvr; i++) {
        if (!value[i]) {
            shim_fmt(s, "fmi2SetString: value %zu is a null pointer; nothing set", i);
            END(fmi2Error);
        }
    }
    PyObject *list = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; list && i < nvr; i++) {
        PyObject *str = PyUnicode_DecodeUTF8(value[i], (Py_ssize_t)strlen(value[i]), "replace");
        if (!str) { Py_CLEAR(list); break; }
        PyList_SET_ITEM(list, (Py_ssize_t)i, str);
    }
    fmi2Status status = list ? call_status(s, fn_name, M_SET_STRING, Py_BuildValue("(NN)", vr_list(vr, nvr), list))
                             : (log_exception(s, fn_name), fmi2Error);
    END(status);
}

/* ---------------------------------------------------------------- FMU state */

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN("fmi2GetFMUstate");
    if (!FMUstate) {
        shim_fmt(s, "fmi2GetFMUstate: FMUstate is a null pointer");
        END(fmi2Error);
    }
    PyObject *state = NULL;
    fmi2Status status = call_pair(s, fn_name, M_GET_STATE, PyTuple_New(0), &state);
    if (state == Py_None) Py_CLEAR(state);
    if (state && status < fmi2Error) {
        /* FMI 2.0: a state handed in again is overwritten */
        Py_XDECREF((PyObject *)*FMUstate);
        *FMUstate = (fmi2FMUstate)state;
    } else {
        Py_XDECREF(state);
        if (status < fmi2Error) {
            shim_fmt(s, "fmi2GetFMUstate: the slave gave no state");
            status = fmi2Error;
        }
    }
    END(status);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate) {
    BEGIN("fmi2SetFMUstate");
    if (!FMUstate) {
        shim_fmt(s, "fmi2SetFMUstate: FMUstate is a null pointer");
        END(fmi2Error);
    }
    fmi2Status status = call_status(s, fn_name, M_SET_STATE, Py_BuildValue("(O)", (PyObject *)FMUstate));
    END(status);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate) {
    BEGIN("fmi2FreeFMUstate");
    if (FMUstate && *FMUstate) {
        Py_DECREF((PyObject *)*FMUstate);
        *FMUstate = NULL;
    }
    END(fmi2OK);
}

static fmi2Status refused(fmi2Component c, const char *function, const char *why) {
    BEGIN(function);
    shim_fmt(s, "%s: %s", fn_name, why);
    END(fmi2Error);
}

#define NO_SERIALISATION "this FMU does not serialise its state (canSerializeFMUstate=\"false\")"

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size) {
    (void)FMUstate;
    if (size) *size = 0;
    return refused(c, "fmi2SerializedFMUstateSize", NO_SERIALISATION);
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size) {
    (void)FMUstate; (void)serializedState; (void)size;
    return refused(c, "fmi2SerializeFMUstate", NO_SERIALISATION);
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate) {
    (void)serializedState; (void)size; (void)FMUstate;
    return refused(c, "fmi2DeSerializeFMUstate", NO_SERIALISATION);
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[]) {
    (void)vUnknown_ref; (void)nUnknown; (void)vKnown_ref; (void)nKnown; (void)dvKnown; (void)dvUnknown;
    return refused(c, "fmi2GetDirectionalDerivative",
                   "not provided (providesDirectionalDerivative=\"false\")");
}

/* ---------------------------------------------------------------- co-simulation */

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return refused(c, "fmi2SetRealInputDerivatives", "not provided (canInterpolateInputs=\"false\")");
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[]) {
    (void)vr; (void)nvr; (void)order; (void)value;
    return refused(c, "fmi2GetRealOutputDerivatives", "not provided (maxOutputDerivativeOrder=0)");
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint) {
    BEGIN("fmi2DoStep");
    fmi2Status status = call_status(s, fn_name, M_DO_STEP,
                                    Py_BuildValue("(ddO)", currentCommunicationPoint, communicationStepSize,
                                                  noSetFMUStatePriorToCurrentPoint ? Py_True : Py_False));
    END(status);
}

fmi2Status fmi2CancelStep(fmi2Component c) {
    return refused(c, "fmi2CancelStep", "not supported: doStep never answers fmi2Pending");
}

/* The status family: the slave answers (status, value) for the kind asked, as the type
 * the function names ("status", "real", "integer", "boolean", "string"). */
static fmi2Status get_status(fmi2Component c, const char *function, const char *type_name,
                             fmi2StatusKind k, PyObject **value) {
    Shim *s = (Shim *)c;
    return call_pair(s, function, M_GET_STATUS, Py_BuildValue("(ssi)", function, type_name, (int)k), value);
}

#define STATUS_BEGIN(function)                                            \
    BEGIN(function);                                                      \
    if (!value) { shim_fmt(s, "%s: value is a null pointer", fn_name); END(fmi2Error); }      \
    PyObject *got = NULL;

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *value) {
    STATUS_BEGIN("fmi2GetStatus");
    fmi2Status status = get_status(c, fn_name, "status", k, &got);
    if (got) {
        fmi2Status v = as_status(s, fn_name, got);
        if (status < fmi2Error) *value = v;
    }
    Py_XDECREF(got);
    END(status);
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *value) {
    STATUS_BEGIN("fmi2GetRealStatus");
    fmi2Status status = get_status(c, fn_name, "real", k, &got);
    if (got && status < fmi2Error && store(K_REAL, got, value, 0) < 0) { log_exception(s, fn_name); status = fmi2Error; }
    Py_XDECREF(got);
    END(status);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *value) {
    STATUS_BEGIN("fmi2GetIntegerStatus");
    fmi2Status status = get_status(c, fn_name, "integer", k, &got);
    if (got && status < fmi2Error && store(K_INTEGER, got, value, 0) < 0) { log_exception(s, fn_name); status = fmi2Error; }
    Py_XDECREF(got);
    END(status);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *value) {
    STATUS_BEGIN("fmi2GetBooleanStatus");
    fmi2Status status = get_status(c, fn_name, "boolean", k, &got);
    if (got && status < fmi2Error && store(K_BOOLEAN, got, value, 0) < 0) { log_exception(s, fn_name); status = fmi2Error; }
    Py_XDECREF(got);
    END(status);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *value) {
    STATUS_BEGIN("fmi2GetStringStatus");
    fmi2Status status = get_status(c, fn_name, "string", k, &got);
    if (got && status < fmi2Error) {
        PyObject *b = PyUnicode_Check(got) ? PyUnicode_AsUTF8String(got) : PyBytes_FromObject(got);
        if (b) { *value = PyBytes_AS_STRING(b); s->keep = b; }
        else { log_exception(s, fn_name); status = fmi2Error; }
    }
    Py_XDECREF(got);
    END(status);
}
