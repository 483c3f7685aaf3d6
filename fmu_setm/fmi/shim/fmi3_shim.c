/* An FMI 3.0 Co-Simulation binary whose model is a Python object.
 *
 * The importer must itself be a running Python interpreter (fmpy, a Python master):
 * the shim never starts or finalises one, it borrows the interpreter that loaded it
 * (Py_IsInitialized) and holds the GIL only for the length of each call, because an
 * importer such as fmpy calls through ctypes with the GIL released.
 *
 * At instantiation it imports <resourcePath>/model.py under a module name unique to the
 * instance (two instances never share module globals) and builds its `Model`. Every
 * fmi3 function then converts its C arguments to Python, calls the matching
 * `_fmi3_*` method of fmu_setm.fmi.fmi3_slave.Fmi3Slave and converts the result back.
 * A Python exception becomes fmi3Error plus its text through logMessage: never a crash.
 *
 * String and Binary values handed out by fmi3GetString/fmi3GetBinary point into Python
 * bytes objects the instance keeps until its next fmi3 call (the standard's lifetime).
 */
#include "fmi_shim_core.h"

#include <stdarg.h>
#include <stdio.h>
#include <string.h>

#include "fmi3Functions.h"

/* The largest Binary value a caller may set (64 MiB): far above any LS-BUS operation
   buffer of a step, far below a size that is a wrong argument. */
#define MAX_BINARY_BYTES (64 * 1024 * 1024)

typedef struct {
    PyObject *model;       /* the Model instance */
    PyObject *module_name; /* its key in sys.modules, removed at fmi3FreeInstance */
    PyObject *keep;        /* bytes objects the last Get{String,Binary} pointed into */
    fmi3LogMessageCallback log_message;
    fmi3InstanceEnvironment environment;
} Shim;

static unsigned long instance_counter = 0; /* guarded by the GIL */

static void log_text(fmi3LogMessageCallback log_message, fmi3InstanceEnvironment env,
                     fmi3Status status, const char *category, const char *message) {
    if (log_message) log_message(env, status, category, message);
}

static void log_fmt(Shim *s, fmi3Status status, const char *fmt, ...) {
    char buffer[1024];
    va_list va;
    va_start(va, fmt);
    vsnprintf(buffer, sizeof buffer, fmt, va);
    va_end(va);
    log_text(s->log_message, s->environment, status,
             status >= fmi3Error ? "logStatusError" : "logEvents", buffer);
}

/* Logs the pending Python exception as "<function>: <Type>: <text>" and clears it. */
static void log_exception(fmi3LogMessageCallback log_message, fmi3InstanceEnvironment env,
                          const char *function) {
    char buffer[2048];
    core_exception_text(function, buffer, sizeof buffer);
    log_text(log_message, env, fmi3Error, "logStatusError", buffer);
}

/* Calls model.<method>(*Py_BuildValue(fmt, ...)); NULL (already logged) on exception. */
static PyObject *call(Shim *s, const char *function, const char *method, const char *fmt, ...) {
    va_list va;
    va_start(va, fmt);
    PyObject *args = Py_VaBuildValue(fmt, va);
    va_end(va);
    PyObject *result = NULL;
    if (args) {
        PyObject *bound = PyObject_GetAttrString(s->model, method);
        if (bound) {
            result = PyObject_CallObject(bound, args);
            Py_DECREF(bound);
        }
        Py_DECREF(args);
    }
    if (!result) log_exception(s->log_message, s->environment, function);
    return result;
}

/* Every call on an instance starts here: it takes the GIL and ends the lifetime of the
 * String/Binary buffers the previous call returned. */
#define BEGIN(function)                                                   \
    Shim *s = (Shim *)instance;                                           \
    const char *fn_name = function;                                       \
    (void)fn_name;                                                        \
    if (!s) return fmi3Error;                                             \
    PyGILState_STATE gil = PyGILState_Ensure();                           \
    Py_CLEAR(s->keep);

#define END(status)                                                       \
    PyGILState_Release(gil);                                              \
    return status;

/* A method that returns nothing of interest. */
static fmi3Status simple(fmi3Instance instance, const char *function, const char *method) {
    BEGIN(function);
    PyObject *r = call(s, function, method, "()");
    fmi3Status status = r ? fmi3OK : fmi3Error;
    Py_XDECREF(r);
    END(status);
}

static PyObject *vr_list(const fmi3ValueReference vr[], size_t n) { return core_vr_list(vr, n); }

/* A sequence of exactly n items as a new list, or NULL with a Python exception set. */
static PyObject *as_list(PyObject *result, size_t n, const char *function) {
    return core_exactly(result, n, function);
}

/* ---------------------------------------------------------------- numeric Get/Set */

typedef enum { K_F32, K_F64, K_I8, K_U8, K_I16, K_U16, K_I32, K_U32, K_I64, K_U64, K_BOOL } Kind;

static PyObject *to_python(Kind k, const void *values, size_t i) {
    switch (k) {
    case K_F32: return PyFloat_FromDouble(((const fmi3Float32 *)values)[i]);
    case K_F64: return PyFloat_FromDouble(((const fmi3Float64 *)values)[i]);
    case K_I8: return PyLong_FromLong(((const fmi3Int8 *)values)[i]);
    case K_U8: return PyLong_FromUnsignedLong(((const fmi3UInt8 *)values)[i]);
    case K_I16: return PyLong_FromLong(((const fmi3Int16 *)values)[i]);
    case K_U16: return PyLong_FromUnsignedLong(((const fmi3UInt16 *)values)[i]);
    case K_I32: return PyLong_FromLong(((const fmi3Int32 *)values)[i]);
    case K_U32: return PyLong_FromUnsignedLong(((const fmi3UInt32 *)values)[i]);
    case K_I64: return PyLong_FromLongLong(((const fmi3Int64 *)values)[i]);
    case K_U64: return PyLong_FromUnsignedLongLong(((const fmi3UInt64 *)values)[i]);
    case K_BOOL: return PyBool_FromLong(((const fmi3Boolean *)values)[i]);
    }
    return NULL;
}

static int signed_in_range(PyObject *o, long long lo, long long hi, long long *out) {
    long long v = PyLong_AsLongLong(o);
    if (v == -1 && PyErr_Occurred()) return -1;
    if (v < lo || v > hi) {
        PyErr_Format(PyExc_OverflowError, "value %lld is out of range [%lld, %lld]", v, lo, hi);
        return -1;
    }
    *out = v;
    return 0;
}

static int unsigned_in_range(PyObject *o, unsigned long long hi, unsigned long long *out) {
    unsigned long long v = PyLong_AsUnsignedLongLong(o);
    if (v == (unsigned long long)-1 && PyErr_Occurred()) return -1;
    if (v > hi) {
        PyErr_Format(PyExc_OverflowError, "value %llu is out of range [0, %llu]", v, hi);
        return -1;
    }
    *out = v;
    return 0;
}

/* Stores item o as element i of the C array; -1 with a Python exception on a bad value. */
static int from_python(Kind k, PyObject *o, void *values, size_t i) {
    long long v;
    unsigned long long u;
    double d;
    int b;
    switch (k) {
    case K_F32:
    case K_F64:
        d = PyFloat_AsDouble(o);
        if (d == -1.0 && PyErr_Occurred()) return -1;
        if (k == K_F32) ((fmi3Float32 *)values)[i] = (fmi3Float32)d;
        else ((fmi3Float64 *)values)[i] = d;
        return 0;
    case K_I8: if (signed_in_range(o, INT8_MIN, INT8_MAX, &v)) return -1; ((fmi3Int8 *)values)[i] = (fmi3Int8)v; return 0;
    case K_I16: if (signed_in_range(o, INT16_MIN, INT16_MAX, &v)) return -1; ((fmi3Int16 *)values)[i] = (fmi3Int16)v; return 0;
    case K_I32: if (signed_in_range(o, INT32_MIN, INT32_MAX, &v)) return -1; ((fmi3Int32 *)values)[i] = (fmi3Int32)v; return 0;
    case K_I64: if (signed_in_range(o, INT64_MIN, INT64_MAX, &v)) return -1; ((fmi3Int64 *)values)[i] = (fmi3Int64)v; return 0;
    case K_U8: if (unsigned_in_range(o, UINT8_MAX, &u)) return -1; ((fmi3UInt8 *)values)[i] = (fmi3UInt8)u; return 0;
    case K_U16: if (unsigned_in_range(o, UINT16_MAX, &u)) return -1; ((fmi3UInt16 *)values)[i] = (fmi3UInt16)u; return 0;
    case K_U32: if (unsigned_in_range(o, UINT32_MAX, &u)) return -1; ((fmi3UInt32 *)values)[i] = (fmi3UInt32)u; return 0;
    case K_U64: if (unsigned_in_range(o, UINT64_MAX, &u)) return -1; ((fmi3UInt64 *)values)[i] = (fmi3UInt64)u; return 0;
    case K_BOOL:
        b = PyObject_IsTrue(o);
        if (b < 0) return -1;
        ((fmi3Boolean *)values)[i] = b ? fmi3True : fmi3False;
        return 0;
    }
    return -1;
}

static fmi3Status get_numeric(fmi3Instance instance, const char *function, const char *type_name,
                              Kind k, const fmi3ValueReference vr[], size_t nvr, void *values,
                              size_t n_values) {
    BEGIN(function);
    fmi3Status status = fmi3Error;
    PyObject *list = NULL;
    PyObject *r = NULL;
    if (n_values != nvr) {
        log_fmt(s, fmi3Error, "%s: nValues %zu != nValueReferences %zu (only scalar variables)",
                function, n_values, nvr);
        goto done;
    }
    PyObject *vrs = vr_list(vr, nvr);
    r = vrs ? call(s, function, "_fmi3_get", "(sN)", type_name, vrs) : NULL;
    if (!r) goto done;
    list = as_list(r, n_values, function);
    if (!list) goto python_error;
    for (size_t i = 0; i < n_values; i++)
        if (from_python(k, PyList_GET_ITEM(list, (Py_ssize_t)i), values, i)) goto python_error;
    status = fmi3OK;
    goto done;
python_error:
    log_exception(s->log_message, s->environment, function);
done:
    Py_XDECREF(list);
    Py_XDECREF(r);
    END(status);
}

static fmi3Status set_numeric(fmi3Instance instance, const char *function, const char *type_name,
                              Kind k, const fmi3ValueReference vr[], size_t nvr,
                              const void *values, size_t n_values) {
    BEGIN(function);
    fmi3Status status = fmi3Error;
    if (n_values != nvr) {
        log_fmt(s, fmi3Error, "%s: nValues %zu != nValueReferences %zu (only scalar variables)",
                function, n_values, nvr);
        END(status);
    }
    PyObject *list = PyList_New((Py_ssize_t)n_values);
    for (size_t i = 0; list && i < n_values; i++)
        PyList_SET_ITEM(list, (Py_ssize_t)i, to_python(k, values, i));
    PyObject *vrs = vr_list(vr, nvr);
    PyObject *r = (list && vrs) ? call(s, function, "_fmi3_set", "(sOO)", type_name, vrs, list) : NULL;
    if (!list || !vrs) log_exception(s->log_message, s->environment, function);
    if (r) status = fmi3OK;
    Py_XDECREF(r);
    Py_XDECREF(list);
    Py_XDECREF(vrs);
    END(status);
}

#define NUMERIC(Type, K)                                                                    \
    fmi3Status fmi3Get##Type(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, \
                             fmi3##Type values[], size_t nValues) {                         \
        return get_numeric(instance, "fmi3Get" #Type, #Type, K, vr, nvr, values, nValues);  \
    }                                                                                       \
    fmi3Status fmi3Set##Type(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr, \
                             const fmi3##Type values[], size_t nValues) {                   \
        return set_numeric(instance, "fmi3Set" #Type, #Type, K, vr, nvr, values, nValues);  \
    }

NUMERIC(Float32, K_F32)
NUMERIC(Float64, K_F64)
NUMERIC(Int8, K_I8)
NUMERIC(UInt8, K_U8)
NUMERIC(Int16, K_I16)
NUMERIC(UInt16, K_U16)
NUMERIC(Int32, K_I32)
NUMERIC(UInt32, K_U32)
NUMERIC(Int64, K_I64)
NUMERIC(UInt64, K_U64)
NUMERIC(Boolean, K_BOOL)

/* ------------------------------------------------------- String, Binary, Clock */

/* Fetches type_name values as a list of n bytes objects (str is UTF-8 encoded), kept in
 * s->keep so the pointers handed out stay valid until the next call. */
static PyObject *get_buffers(Shim *s, const char *function, const char *type_name,
                             const fmi3ValueReference vr[], size_t nvr) {
    PyObject *vrs = vr_list(vr, nvr);
    PyObject *r = vrs ? call(s, function, "_fmi3_get", "(sN)", type_name, vrs) : NULL;
    if (!r) return NULL;
    PyObject *list = as_list(r, nvr, function);
    Py_DECREF(r);
    for (size_t i = 0; list && i < nvr; i++) {
        PyObject *item = PyList_GET_ITEM(list, (Py_ssize_t)i);
        PyObject *b = PyUnicode_Check(item) ? PyUnicode_AsUTF8String(item) : PyBytes_FromObject(item);
        if (!b) { Py_CLEAR(list); break; }
        PyList_SetItem(list, (Py_ssize_t)i, b);
    }
    if (!list) { log_exception(s->log_message, s->environment, function); return NULL; }
    s->keep = list;
    return list;
}

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         fmi3String values[], size_t nValues) {
    BEGIN("fmi3GetString");
    fmi3Status status = fmi3Error;
    if (nValues != nvr) {
        log_fmt(s, fmi3Error, "fmi3GetString: nValues != nValueReferences");
    } else if (get_buffers(s, fn_name, "String", vr, nvr)) {
        for (size_t i = 0; i < nvr; i++) values[i] = PyBytes_AS_STRING(PyList_GET_ITEM(s->keep, (Py_ssize_t)i));
        status = fmi3OK;
    }
    END(status);
}

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         size_t valueSizes[], fmi3Binary values[], size_t nValues) {
    BEGIN("fmi3GetBinary");
    fmi3Status status = fmi3Error;
    if (nValues != nvr) {
        log_fmt(s, fmi3Error, "fmi3GetBinary: nValues != nValueReferences");
    } else if (get_buffers(s, fn_name, "Binary", vr, nvr)) {
        for (size_t i = 0; i < nvr; i++) {
            PyObject *b = PyList_GET_ITEM(s->keep, (Py_ssize_t)i);
            values[i] = (fmi3Binary)PyBytes_AS_STRING(b);
            valueSizes[i] = (size_t)PyBytes_GET_SIZE(b);
        }
        status = fmi3OK;
    }
    END(status);
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const fmi3String values[], size_t nValues) {
    BEGIN("fmi3SetString");
    fmi3Status status = fmi3Error;
    if (nValues != nvr) {
        log_fmt(s, fmi3Error, "fmi3SetString: nValues != nValueReferences");
        END(status);
    }
    PyObject *list = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; list && i < nvr; i++) {
        PyObject *str = PyUnicode_DecodeUTF8(values[i] ? values[i] : "", values[i] ? (Py_ssize_t)strlen(values[i]) : 0, "replace");
        if (!str) { Py_CLEAR(list); break; }
        PyList_SET_ITEM(list, (Py_ssize_t)i, str);
    }
    PyObject *vrs = list ? vr_list(vr, nvr) : NULL;
    PyObject *r = vrs ? call(s, fn_name, "_fmi3_set", "(sOO)", "String", vrs, list) : NULL;
    if (!vrs) log_exception(s->log_message, s->environment, fn_name);
    if (r) status = fmi3OK;
    Py_XDECREF(r);
    Py_XDECREF(list);
    Py_XDECREF(vrs);
    END(status);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                         const size_t valueSizes[], const fmi3Binary values[], size_t nValues) {
    BEGIN("fmi3SetBinary");
    fmi3Status status = fmi3Error;
    if (nValues != nvr) {
        log_fmt(s, fmi3Error, "fmi3SetBinary: nValues != nValueReferences");
        END(status);
    }
    if (nvr > 0 && (vr == NULL || valueSizes == NULL || values == NULL)) {
        log_fmt(s, fmi3Error, "fmi3SetBinary: valueReferences, valueSizes and values must not be NULL");
        END(status);
    }
    for (size_t i = 0; i < nvr; i++) {
        /* a size no bus operation buffer has: a wrong argument, not bytes to read */
        if (valueSizes[i] > MAX_BINARY_BYTES) {
            log_fmt(s, fmi3Error, "fmi3SetBinary: valueSizes[%zu] = %zu is over the %d bytes "
                    "a Binary of this FMU may hold", i, valueSizes[i], MAX_BINARY_BYTES);
            END(status);
        }
    }
    /* The bytes are copied: the importer may reuse its buffer after the call. */
    PyObject *list = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; list && i < nvr; i++) {
        PyObject *b = PyBytes_FromStringAndSize(values[i] ? (const char *)values[i] : "",
                                                values[i] ? (Py_ssize_t)valueSizes[i] : 0);
        if (!b) { Py_CLEAR(list); break; }
        PyList_SET_ITEM(list, (Py_ssize_t)i, b);
    }
    PyObject *vrs = list ? vr_list(vr, nvr) : NULL;
    PyObject *r = vrs ? call(s, fn_name, "_fmi3_set", "(sOO)", "Binary", vrs, list) : NULL;
    if (!vrs) log_exception(s->log_message, s->environment, fn_name);
    if (r) status = fmi3OK;
    Py_XDECREF(r);
    Py_XDECREF(list);
    Py_XDECREF(vrs);
    END(status);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        fmi3Clock values[]) {
    return get_numeric(instance, "fmi3GetClock", "Clock", K_BOOL, vr, nvr, values, nvr);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                        const fmi3Clock values[]) {
    return set_numeric(instance, "fmi3SetClock", "Clock", K_BOOL, vr, nvr, values, nvr);
}

/* ---------------------------------------------------------------- lifecycle */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[]) {
    BEGIN("fmi3SetDebugLogging");
    PyObject *list = PyList_New((Py_ssize_t)nCategories);
    for (size_t i = 0; list && i < nCategories; i++)
        PyList_SET_ITEM(list, (Py_ssize_t)i, PyUnicode_FromString(categories[i] ? categories[i] : ""));
    PyObject *r = list ? call(s, fn_name, "_fmi3_set_debug_logging", "(ON)", loggingOn ? Py_True : Py_False, list) : NULL;
    fmi3Status status = r ? fmi3OK : fmi3Error;
    Py_XDECREF(r);
    END(status);
}

/* model.logger(status, category, message): the model's way into the importer's log. */
static PyObject *logger_call(PyObject *capsule, PyObject *args) {
    int status;
    const char *category, *message;
    if (!PyArg_ParseTuple(args, "iss", &status, &category, &message)) return NULL;
    Shim *s = (Shim *)PyCapsule_GetPointer(capsule, "fmu_setm.fmi.fmi3_shim");
    if (!s) return NULL;
    log_text(s->log_message, s->environment, (fmi3Status)status, category, message);
    Py_RETURN_NONE;
}

static PyMethodDef logger_def = {"logger", logger_call, METH_VARARGS, "log through logMessage"};

static const char *LOADER =
    "def load(resource_dir, module_name, instance_name, token, logging_on, event_mode_used,\n"
    "         early_return_allowed):\n"
    "    import importlib.util, os, sys\n"
    "    with open(os.path.join(resource_dir, 'instantiation_token.txt'), encoding='utf-8') as f:\n"
    "        expected = f.read().strip()\n"
    "    if token != expected:\n"
    "        raise ValueError(f'instantiationToken {token!r} does not match this FMU ({expected!r})')\n"
    "    spec = importlib.util.spec_from_file_location(module_name, os.path.join(resource_dir, 'model.py'))\n"
    "    module = importlib.util.module_from_spec(spec)\n"
    "    sys.modules[module_name] = module\n"
    "    try:\n"
    "        spec.loader.exec_module(module)\n"
    "        return module.Model(instance_name=instance_name, resource_dir=resource_dir,\n"
    "                            logging_on=logging_on, event_mode_used=event_mode_used,\n"
    "                            early_return_allowed=early_return_allowed)\n"
    "    except BaseException:\n"
    "        del sys.modules[module_name]\n"
    "        raise\n";

static PyObject *load_model(const char *resource_dir, PyObject *module_name, fmi3String instance_name,
                            fmi3String token, int logging_on, int event_mode_used,
                            int early_return_allowed) {
    return core_load(LOADER, "(sOssOOO)", resource_dir, module_name, instance_name ? instance_name : "",
                     token ? token : "", logging_on ? Py_True : Py_False,
                     event_mode_used ? Py_True : Py_False, early_return_allowed ? Py_True : Py_False);
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible,
                                         fmi3Boolean loggingOn, fmi3Boolean eventModeUsed,
                                         fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate) {
    (void)visible; (void)requiredIntermediateVariables; (void)intermediateUpdate;
    if (!Py_IsInitialized()) {
        log_text(logMessage, instanceEnvironment, fmi3Error, "logStatusError",
                 "fmi3InstantiateCoSimulation: this FMU needs a Python importer "
                 "(no initialised Python interpreter in this process)");
        return NULL;
    }
    if (!resourcePath) {
        log_text(logMessage, instanceEnvironment, fmi3Error, "logStatusError",
                 "fmi3InstantiateCoSimulation: resourcePath is NULL, the model cannot be found");
        return NULL;
    }
    if (nRequiredIntermediateVariables > 0) {
        log_text(logMessage, instanceEnvironment, fmi3Error, "logStatusError",
                 "fmi3InstantiateCoSimulation: intermediate update is not provided");
        return NULL;
    }
    Shim *s = (Shim *)calloc(1, sizeof(Shim));
    if (!s) return NULL;
    s->log_message = logMessage;
    s->environment = instanceEnvironment;
    PyGILState_STATE gil = PyGILState_Ensure();
    s->module_name = PyUnicode_FromFormat("_fmu_setm_fmi3_instance_%lu", ++instance_counter);
    s->model = s->module_name ? load_model(resourcePath, s->module_name, instanceName,
                                           instantiationToken, loggingOn, eventModeUsed,
                                           earlyReturnAllowed) : NULL;
    if (s->model) {
        PyObject *capsule = PyCapsule_New(s, "fmu_setm.fmi.fmi3_shim", NULL);
        PyObject *logger = capsule ? PyCFunction_New(&logger_def, capsule) : NULL;
        Py_XDECREF(capsule);
        if (!logger || PyObject_SetAttrString(s->model, "logger", logger) < 0) Py_CLEAR(s->model);
        Py_XDECREF(logger);
    }
    if (!s->model) {
        log_exception(logMessage, instanceEnvironment, "fmi3InstantiateCoSimulation");
        Py_XDECREF(s->module_name);
        free(s);
        s = NULL;
    }
    PyGILState_Release(gil);
    return s;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible,
                                          fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    log_text(logMessage, instanceEnvironment, fmi3Error, "logStatusError",
             "fmi3InstantiateModelExchange: this FMU supports Co-Simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn,
                                               fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage,
                                               fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption) {
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    log_text(logMessage, instanceEnvironment, fmi3Error, "logStatusError",
             "fmi3InstantiateScheduledExecution: this FMU supports Co-Simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance) {
    Shim *s = (Shim *)instance;
    if (!s) return;
    PyGILState_STATE gil = PyGILState_Ensure();
    PyObject *r = call(s, "fmi3FreeInstance", "_fmi3_free_instance", "()");
    Py_XDECREF(r);
    /* The logger's capsule points at s: drop it before s goes. */
    if (PyObject_SetAttrString(s->model, "logger", Py_None) < 0) PyErr_Clear();
    PyObject *modules = PyImport_GetModuleDict(); /* borrowed */
    if (PyDict_DelItem(modules, s->module_name) < 0) PyErr_Clear();
    Py_CLEAR(s->keep);
    Py_CLEAR(s->model);
    Py_CLEAR(s->module_name);
    PyGILState_Release(gil);
    free(s);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined,
                                       fmi3Float64 tolerance, fmi3Float64 startTime,
                                       fmi3Boolean stopTimeDefined, fmi3Float64 stopTime) {
    BEGIN("fmi3EnterInitializationMode");
    PyObject *tol = toleranceDefined ? PyFloat_FromDouble(tolerance) : Py_NewRef(Py_None);
    PyObject *stop = stopTimeDefined ? PyFloat_FromDouble(stopTime) : Py_NewRef(Py_None);
    PyObject *r = call(s, fn_name, "_fmi3_enter_initialization_mode", "(NdN)", tol, startTime, stop);
    fmi3Status status = r ? fmi3OK : fmi3Error;
    Py_XDECREF(r);
    END(status);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance) {
    return simple(instance, "fmi3ExitInitializationMode", "_fmi3_exit_initialization_mode");
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance) {
    return simple(instance, "fmi3EnterEventMode", "_fmi3_enter_event_mode");
}

fmi3Status fmi3Terminate(fmi3Instance instance) {
    return simple(instance, "fmi3Terminate", "_fmi3_terminate");
}

fmi3Status fmi3Reset(fmi3Instance instance) {
    return simple(instance, "fmi3Reset", "_fmi3_reset");
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance) {
    return simple(instance, "fmi3EvaluateDiscreteStates", "_fmi3_evaluate_discrete_states");
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance) {
    return simple(instance, "fmi3EnterStepMode", "_fmi3_enter_step_mode");
}

/* Unpacks a returned tuple with PyArg_ParseTuple's format; logs a mismatch. */
static int unpack(Shim *s, const char *function, PyObject *r, const char *fmt, ...) {
    va_list va;
    va_start(va, fmt);
    PyObject *tuple = PySequence_Tuple(r);
    int ok = tuple && PyArg_VaParse(tuple, fmt, va);
    va_end(va);
    Py_XDECREF(tuple);
    if (!ok) log_exception(s->log_message, s->environment, function);
    return ok;
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime) {
    BEGIN("fmi3UpdateDiscreteStates");
    fmi3Status status = fmi3Error;
    PyObject *r = call(s, fn_name, "_fmi3_update_discrete_states", "()");
    int f[5];
    double t;
    if (r && unpack(s, fn_name, r, "pppppd", &f[0], &f[1], &f[2], &f[3], &f[4], &t)) {
        *discreteStatesNeedUpdate = f[0];
        *terminateSimulation = f[1];
        *nominalsOfContinuousStatesChanged = f[2];
        *valuesOfContinuousStatesChanged = f[3];
        *nextEventTimeDefined = f[4];
        *nextEventTime = t;
        status = fmi3OK;
    }
    Py_XDECREF(r);
    END(status);
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime) {
    BEGIN("fmi3DoStep");
    fmi3Status status = fmi3Error;
    PyObject *r = call(s, fn_name, "_fmi3_do_step", "(ddO)", currentCommunicationPoint,
                       communicationStepSize, noSetFMUStatePriorToCurrentPoint ? Py_True : Py_False);
    int event, terminate, early;
    double last;
    if (r && unpack(s, fn_name, r, "pppd", &event, &terminate, &early, &last)) {
        *eventHandlingNeeded = event;
        *terminateSimulation = terminate;
        *earlyReturn = early;
        *lastSuccessfulTime = last;
        status = fmi3OK;
    }
    Py_XDECREF(r);
    END(status);
}

/* ---------------------------------------------------------------- clocks */

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[]) {
    BEGIN("fmi3GetIntervalDecimal");
    fmi3Status status = fmi3Error;
    PyObject *vrs = vr_list(vr, nvr);
    PyObject *r = vrs ? call(s, fn_name, "_fmi3_get_interval_decimal", "(N)", vrs) : NULL;
    PyObject *list = r ? as_list(r, nvr, fn_name) : NULL;
    if (r && !list) log_exception(s->log_message, s->environment, fn_name);
    size_t i = 0;
    for (; list && i < nvr; i++) {
        int q;
        if (!unpack(s, fn_name, PyList_GET_ITEM(list, (Py_ssize_t)i), "di", &intervals[i], &q)) break;
        qualifiers[i] = (fmi3IntervalQualifier)q;
    }
    if (list && i == nvr) status = fmi3OK;
    Py_XDECREF(list);
    Py_XDECREF(r);
    END(status);
}

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[]) {
    BEGIN("fmi3GetIntervalFraction");
    fmi3Status status = fmi3Error;
    PyObject *vrs = vr_list(vr, nvr);
    PyObject *r = vrs ? call(s, fn_name, "_fmi3_get_interval_fraction", "(N)", vrs) : NULL;
    PyObject *list = r ? as_list(r, nvr, fn_name) : NULL;
    if (r && !list) log_exception(s->log_message, s->environment, fn_name);
    size_t i = 0;
    for (; list && i < nvr; i++) {
        unsigned long long c, res;
        int q;
        if (!unpack(s, fn_name, PyList_GET_ITEM(list, (Py_ssize_t)i), "KKi", &c, &res, &q)) break;
        counters[i] = c;
        resolutions[i] = res;
        qualifiers[i] = (fmi3IntervalQualifier)q;
    }
    if (list && i == nvr) status = fmi3OK;
    Py_XDECREF(list);
    Py_XDECREF(r);
    END(status);
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               fmi3Float64 shifts[]) {
    BEGIN("fmi3GetShiftDecimal");
    fmi3Status status = fmi3Error;
    PyObject *vrs = vr_list(vr, nvr);
    PyObject *r = vrs ? call(s, fn_name, "_fmi3_get_shift_decimal", "(N)", vrs) : NULL;
    PyObject *list = r ? as_list(r, nvr, fn_name) : NULL;
    size_t i = 0;
    for (; list && i < nvr; i++)
        if (from_python(K_F64, PyList_GET_ITEM(list, (Py_ssize_t)i), shifts, i)) break;
    if (r && (!list || i < nvr)) log_exception(s->log_message, s->environment, fn_name);
    if (list && i == nvr) status = fmi3OK;
    Py_XDECREF(list);
    Py_XDECREF(r);
    END(status);
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[]) {
    BEGIN("fmi3GetShiftFraction");
    fmi3Status status = fmi3Error;
    PyObject *vrs = vr_list(vr, nvr);
    PyObject *r = vrs ? call(s, fn_name, "_fmi3_get_shift_fraction", "(N)", vrs) : NULL;
    PyObject *list = r ? as_list(r, nvr, fn_name) : NULL;
    if (r && !list) log_exception(s->log_message, s->environment, fn_name);
    size_t i = 0;
    for (; list && i < nvr; i++) {
        unsigned long long c, res;
        if (!unpack(s, fn_name, PyList_GET_ITEM(list, (Py_ssize_t)i), "KK", &c, &res)) break;
        counters[i] = c;
        resolutions[i] = res;
    }
    if (list && i == nvr) status = fmi3OK;
    Py_XDECREF(list);
    Py_XDECREF(r);
    END(status);
}

/* Setting an interval or shift is for countdown/tunable clocks; the model decides. */
static fmi3Status set_interval(fmi3Instance instance, const char *function,
                               const fmi3ValueReference vr[], size_t nvr) {
    BEGIN(function);
    PyObject *vrs = vr_list(vr, nvr);
    PyObject *r = vrs ? call(s, function, "_fmi3_set_interval", "(sN)", function, vrs) : NULL;
    fmi3Status status = r ? fmi3OK : fmi3Error;
    Py_XDECREF(r);
    END(status);
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                  const fmi3Float64 intervals[]) {
    (void)intervals;
    return set_interval(instance, "fmi3SetIntervalDecimal", vr, nvr);
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)counters; (void)resolutions;
    return set_interval(instance, "fmi3SetIntervalFraction", vr, nvr);
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                               const fmi3Float64 shifts[]) {
    (void)shifts;
    return set_interval(instance, "fmi3SetShiftDecimal", vr, nvr);
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[]) {
    (void)counters; (void)resolutions;
    return set_interval(instance, "fmi3SetShiftFraction", vr, nvr);
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vr[], size_t nvr,
                                    const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues) {
    BEGIN("fmi3GetOutputDerivatives");
    fmi3Status status = fmi3Error;
    PyObject *vrs = vr_list(vr, nvr);
    PyObject *ord = PyList_New((Py_ssize_t)nvr);
    for (size_t i = 0; ord && i < nvr; i++) PyList_SET_ITEM(ord, (Py_ssize_t)i, PyLong_FromLong(orders[i]));
    PyObject *r = (vrs && ord) ? call(s, fn_name, "_fmi3_get_output_derivatives", "(OO)", vrs, ord) : NULL;
    PyObject *list = r ? as_list(r, nValues, fn_name) : NULL;
    size_t i = 0;
    for (; list && i < nValues; i++)
        if (from_python(K_F64, PyList_GET_ITEM(list, (Py_ssize_t)i), values, i)) break;
    if (r && (!list || i < nValues)) log_exception(s->log_message, s->environment, fn_name);
    if (list && i == nValues) status = fmi3OK;
    Py_XDECREF(list);
    Py_XDECREF(r);
    Py_XDECREF(vrs);
    Py_XDECREF(ord);
    END(status);
}

/* ------------------------------------------- what this binding does not provide */

static fmi3Status unsupported(fmi3Instance instance, const char *function, const char *why) {
    BEGIN(function);
    log_fmt(s, fmi3Error, "%s: not supported (%s)", function, why);
    END(fmi3Error);
}

#define STATE "canGetAndSetFMUState=false"
#define ME "Co-Simulation only"

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    (void)FMUState; return unsupported(instance, "fmi3GetFMUState", STATE);
}
fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState) {
    (void)FMUState; return unsupported(instance, "fmi3SetFMUState", STATE);
}
fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState) {
    (void)FMUState; return unsupported(instance, "fmi3FreeFMUState", STATE);
}
fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size) {
    (void)FMUState; (void)size; return unsupported(instance, "fmi3SerializedFMUStateSize", STATE);
}
fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState,
                                 fmi3Byte serializedState[], size_t size) {
    (void)FMUState; (void)serializedState; (void)size;
    return unsupported(instance, "fmi3SerializeFMUState", STATE);
}
fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[],
                                   size_t size, fmi3FMUState *FMUState) {
    (void)serializedState; (void)size; (void)FMUState;
    return unsupported(instance, "fmi3DeserializeFMUState", STATE);
}
fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies) {
    (void)valueReference; (void)nDependencies;
    return unsupported(instance, "fmi3GetNumberOfVariableDependencies", "providesPerElementDependencies=false");
}
fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[],
                                       fmi3DependencyKind dependencyKinds[], size_t nDependencies) {
    (void)dependent; (void)elementIndicesOfDependent; (void)independents;
    (void)elementIndicesOfIndependents; (void)dependencyKinds; (void)nDependencies;
    return unsupported(instance, "fmi3GetVariableDependencies", "providesPerElementDependencies=false");
}
fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                        size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
                                        const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                        size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    return unsupported(instance, "fmi3GetDirectionalDerivative", "providesDirectionalDerivatives=false");
}
fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[],
                                    size_t nUnknowns, const fmi3ValueReference knowns[], size_t nKnowns,
                                    const fmi3Float64 seed[], size_t nSeed, fmi3Float64 sensitivity[],
                                    size_t nSensitivity) {
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed;
    (void)sensitivity; (void)nSensitivity;
    return unsupported(instance, "fmi3GetAdjointDerivative", "providesAdjointDerivatives=false");
}
fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterConfigurationMode", "no structural parameters");
}
fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3ExitConfigurationMode", "no structural parameters");
}
fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime) {
    (void)clockReference; (void)activationTime;
    return unsupported(instance, "fmi3ActivateModelPartition", "Scheduled Execution is not provided");
}

/* Model Exchange functions: exported because the standard's header declares them all,
 * never reachable since fmi3InstantiateModelExchange returns NULL. */
fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) {
    return unsupported(instance, "fmi3EnterContinuousTimeMode", ME);
}
fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation) {
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    return unsupported(instance, "fmi3CompletedIntegratorStep", ME);
}
fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time) {
    (void)time; return unsupported(instance, "fmi3SetTime", ME);
}
fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates; (void)nContinuousStates;
    return unsupported(instance, "fmi3SetContinuousStates", ME);
}
fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates) {
    (void)derivatives; (void)nContinuousStates;
    return unsupported(instance, "fmi3GetContinuousStateDerivatives", ME);
}
fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[],
                                  size_t nEventIndicators) {
    (void)eventIndicators; (void)nEventIndicators;
    return unsupported(instance, "fmi3GetEventIndicators", ME);
}
fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[],
                                   size_t nContinuousStates) {
    (void)continuousStates; (void)nContinuousStates;
    return unsupported(instance, "fmi3GetContinuousStates", ME);
}
fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[],
                                             size_t nContinuousStates) {
    (void)nominals; (void)nContinuousStates;
    return unsupported(instance, "fmi3GetNominalsOfContinuousStates", ME);
}
fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators) {
    (void)nEventIndicators; return unsupported(instance, "fmi3GetNumberOfEventIndicators", ME);
}
fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates) {
    (void)nContinuousStates; return unsupported(instance, "fmi3GetNumberOfContinuousStates", ME);
}
