/* The FMI 2.0 status shim of this package's FMUs (built by fmu_setm/fmi/build.py).

   pythonfmu 0.7 lets a Python slave choose the status of one call only: doStep answers
   fmi2Discard when do_step returns False. Every other call answers fmi2OK, or fmi2Fatal
   when the Python code raises (after which the wrapper's Python objects are released
   twice and the host crashes later). A call the FMI 2.0 state machine forbids, or a
   value an FMU refuses, must be an fmi2Error, and the instance must stay sound.

   This library is the FMU's binary; pythonfmu's own binary sits beside it under the
   name <modelIdentifier>.pythonfmu.so and is loaded privately (RTLD_LOCAL). Every
   function is forwarded; the shim hands the inner instance a logger of its own, and a
   call during which the FMU logged a message of status s answers at least s (a Python
   slave's `self.log(text, Fmi2Status.error)` makes its call an fmi2Error; fmi2Fatal is
   never raised this way, it is capped at fmi2Error). The messages go on to the master's
   logger unchanged while the master has logging on (loggingOn, fmi2SetDebugLogging), and
   none while it is off, as pythonfmu does: fmpy's default callbacks share one global
   logger that may point at a freed one, so an FMU that logs unasked can crash a master.

   The FMUs never declare canSerializeFMUstate (pythonfmu serialises the state as JSON,
   which the FMUs' states are not): the three serialisation functions answer fmi2Error
   here without reaching Python. Nothing else is decided here: the rules are the Python
   slaves' (models/fmi_slave.py, models/fmu/). */

#define _GNU_SOURCE
#include <dlfcn.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fmi2Functions.h"

typedef struct {
    fmi2Component inner;
    fmi2CallbackFunctions master;   /* the master's callbacks, as given */
    fmi2CallbackFunctions own;      /* what the inner instance gets */
    fmi2Boolean logging_on;
    fmi2Status worst;               /* worst status logged during the current call */
    char name[256];
} Shim;

static void *inner_lib = NULL;

#define INNER(fn) static fn##TYPE *inner_##fn = NULL;
INNER(fmi2GetTypesPlatform) INNER(fmi2GetVersion) INNER(fmi2SetDebugLogging)
INNER(fmi2Instantiate) INNER(fmi2FreeInstance) INNER(fmi2SetupExperiment)
INNER(fmi2EnterInitializationMode) INNER(fmi2ExitInitializationMode) INNER(fmi2Terminate)
INNER(fmi2Reset) INNER(fmi2GetReal) INNER(fmi2GetInteger) INNER(fmi2GetBoolean)
INNER(fmi2GetString) INNER(fmi2SetReal) INNER(fmi2SetInteger) INNER(fmi2SetBoolean)
INNER(fmi2SetString) INNER(fmi2GetFMUstate) INNER(fmi2SetFMUstate) INNER(fmi2FreeFMUstate)
INNER(fmi2GetDirectionalDerivative) INNER(fmi2SetRealInputDerivatives)
INNER(fmi2GetRealOutputDerivatives) INNER(fmi2DoStep) INNER(fmi2CancelStep)
INNER(fmi2GetStatus) INNER(fmi2GetRealStatus) INNER(fmi2GetIntegerStatus)
INNER(fmi2GetBooleanStatus) INNER(fmi2GetStringStatus)

static void say(const fmi2CallbackFunctions *f, const char *name, fmi2Status status, const char *text)
{
    if (f != NULL && f->logger != NULL)
        f->logger(f->componentEnvironment, name, status, "logStatusError", "%s", text);
}

/* a refusal of the shim's own, logged as the FMU's messages are */
static void refuse(Shim *s, const char *text)
{
    if (s->logging_on)
        say(&s->master, s->name, fmi2Error, text);
}

/* Load the inner library from beside this one; on failure say why through `f`. */
static int load_inner(const fmi2CallbackFunctions *f, const char *name)
{
    Dl_info info;
    char path[4096];
    size_t n;
    if (inner_lib != NULL)
        return 1;
    if (dladdr((void *)&load_inner, &info) == 0 || info.dli_fname == NULL) {
        say(f, name, fmi2Fatal, "fmi2 status shim: cannot find its own file");
        return 0;
    }
    n = strlen(info.dli_fname);
    if (n < 3 || n + 16 > sizeof path || strcmp(info.dli_fname + n - 3, ".so") != 0) {
        say(f, name, fmi2Fatal, "fmi2 status shim: its own file name does not end in .so");
        return 0;
    }
    memcpy(path, info.dli_fname, n - 3);
    strcpy(path + n - 3, ".pythonfmu.so");
    inner_lib = dlopen(path, RTLD_NOW | RTLD_LOCAL);
    if (inner_lib == NULL) {
        say(f, name, fmi2Fatal, dlerror());
        return 0;
    }
#define LOAD(fn) inner_##fn = (fn##TYPE *)dlsym(inner_lib, #fn); \
    if (inner_##fn == NULL) { say(f, name, fmi2Fatal, "fmi2 status shim: inner library lacks " #fn); return 0; }
    LOAD(fmi2GetTypesPlatform) LOAD(fmi2GetVersion) LOAD(fmi2SetDebugLogging)
    LOAD(fmi2Instantiate) LOAD(fmi2FreeInstance) LOAD(fmi2SetupExperiment)
    LOAD(fmi2EnterInitializationMode) LOAD(fmi2ExitInitializationMode) LOAD(fmi2Terminate)
    LOAD(fmi2Reset) LOAD(fmi2GetReal) LOAD(fmi2GetInteger) LOAD(fmi2GetBoolean)
    LOAD(fmi2GetString) LOAD(fmi2SetReal) LOAD(fmi2SetInteger) LOAD(fmi2SetBoolean)
    LOAD(fmi2SetString) LOAD(fmi2GetFMUstate) LOAD(fmi2SetFMUstate) LOAD(fmi2FreeFMUstate)
    LOAD(fmi2GetDirectionalDerivative) LOAD(fmi2SetRealInputDerivatives)
    LOAD(fmi2GetRealOutputDerivatives) LOAD(fmi2DoStep) LOAD(fmi2CancelStep)
    LOAD(fmi2GetStatus) LOAD(fmi2GetRealStatus) LOAD(fmi2GetIntegerStatus)
    LOAD(fmi2GetBooleanStatus) LOAD(fmi2GetStringStatus)
#undef LOAD
    return 1;
}

static void shim_logger(fmi2ComponentEnvironment env, fmi2String instanceName, fmi2Status status,
                        fmi2String category, fmi2String message, ...)
{
    Shim *s = (Shim *)env;
    char text[8192];
    va_list args;
    if (s == NULL)
        return;
    if (status != fmi2Pending && status > s->worst)
        s->worst = status;
    va_start(args, message);
    vsnprintf(text, sizeof text, message != NULL ? message : "", args);
    va_end(args);
    if (s->master.logger != NULL && s->logging_on)
        s->master.logger(s->master.componentEnvironment, instanceName, status, category, "%s", text);
}

/* The status of a call: what the inner call answered, raised to the worst status the
   FMU logged meanwhile (at most fmi2Error). */
static fmi2Status settle(Shim *s, fmi2Status status)
{
    fmi2Status logged = s->worst > fmi2Error ? fmi2Error : s->worst;
    if (status < fmi2Error && logged > status)
        status = logged;
    return status;
}

#define SHIM(c) Shim *s = (Shim *)(c); if (s == NULL) return fmi2Error; s->worst = fmi2OK
#define FORWARD(fn, ...) return settle(s, inner_##fn(s->inner, __VA_ARGS__))

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean loggingOn, size_t nCategories,
                               const fmi2String categories[])
{
    SHIM(c);
    (void)nCategories;
    (void)categories;
    /* the inner instance always logs: the shim must see its errors */
    s->logging_on = loggingOn;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String instanceName, fmi2Type fmuType, fmi2String fmuGUID,
                              fmi2String fmuResourceLocation, const fmi2CallbackFunctions *functions,
                              fmi2Boolean visible, fmi2Boolean loggingOn)
{
    Shim *s;
    const char *name = instanceName != NULL ? instanceName : "";
#ifdef FMU_SETM_GUID
    /* pythonfmu instantiates whatever GUID it is given: an importer that pairs a model
       description with another FMU's binary must hear of it here */
    if (fmuGUID == NULL || strcmp(fmuGUID, FMU_SETM_GUID) != 0) {
        char text[512];
        snprintf(text, sizeof text, "fmi2Instantiate: GUID %.200s is not this FMU's, %s (its "
                 "modelDescription.xml): instantiate it with the model description it came with",
                 fmuGUID != NULL ? fmuGUID : "(null)", FMU_SETM_GUID);
        if (loggingOn)
            say(functions, name, fmi2Error, text);
        return NULL;
    }
#endif
    if (!load_inner(functions, name))
        return NULL;
    s = (Shim *)calloc(1, sizeof *s);
    if (s == NULL)
        return NULL;
    if (functions != NULL)
        s->master = *functions;
    s->own = s->master;
    s->own.logger = shim_logger;
    s->own.componentEnvironment = s;
    s->logging_on = loggingOn;
    snprintf(s->name, sizeof s->name, "%s", name);
    s->inner = inner_fmi2Instantiate(instanceName, fmuType, fmuGUID, fmuResourceLocation, &s->own,
                                     visible, fmi2True);
    if (s->inner == NULL) {
        free(s);
        return NULL;
    }
    return s;
}

void fmi2FreeInstance(fmi2Component c)
{
    Shim *s = (Shim *)c;
    if (s == NULL)
        return;
    inner_fmi2FreeInstance(s->inner);
    free(s);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean toleranceDefined, fmi2Real tolerance,
                               fmi2Real startTime, fmi2Boolean stopTimeDefined, fmi2Real stopTime)
{
    SHIM(c);
    FORWARD(fmi2SetupExperiment, toleranceDefined, tolerance, startTime, stopTimeDefined, stopTime);
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c)
{
    SHIM(c);
    return settle(s, inner_fmi2EnterInitializationMode(s->inner));
}

fmi2Status fmi2ExitInitializationMode(fmi2Component c)
{
    SHIM(c);
    return settle(s, inner_fmi2ExitInitializationMode(s->inner));
}

fmi2Status fmi2Terminate(fmi2Component c)
{
    SHIM(c);
    return settle(s, inner_fmi2Terminate(s->inner));
}

fmi2Status fmi2Reset(fmi2Component c)
{
    SHIM(c);
    return settle(s, inner_fmi2Reset(s->inner));
}

fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Real value[])
{
    SHIM(c);
    FORWARD(fmi2GetReal, vr, nvr, value);
}

fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Integer value[])
{
    SHIM(c);
    FORWARD(fmi2GetInteger, vr, nvr, value);
}

fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2Boolean value[])
{
    SHIM(c);
    FORWARD(fmi2GetBoolean, vr, nvr, value);
}

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, fmi2String value[])
{
    SHIM(c);
    FORWARD(fmi2GetString, vr, nvr, value);
}

fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Real value[])
{
    SHIM(c);
    FORWARD(fmi2SetReal, vr, nvr, value);
}

fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Integer value[])
{
    SHIM(c);
    FORWARD(fmi2SetInteger, vr, nvr, value);
}

fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2Boolean value[])
{
    SHIM(c);
    FORWARD(fmi2SetBoolean, vr, nvr, value);
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t nvr, const fmi2String value[])
{
    SHIM(c);
    /* pythonfmu builds a Python str from each pointer: a NULL would crash it */
    for (size_t i = 0; i < nvr; i++) {
        if (value == NULL || value[i] == NULL) {
            refuse(s, "fmi2SetString: a value is a null pointer; nothing set");
            return fmi2Error;
        }
    }
    FORWARD(fmi2SetString, vr, nvr, value);
}

fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    SHIM(c);
    if (FMUstate == NULL) {
        refuse(s, "fmi2GetFMUstate: FMUstate is a null pointer");
        return fmi2Error;
    }
    FORWARD(fmi2GetFMUstate, FMUstate);
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate FMUstate)
{
    SHIM(c);
    if (FMUstate == NULL) {
        refuse(s, "fmi2SetFMUstate: FMUstate is a null pointer");
        return fmi2Error;
    }
    FORWARD(fmi2SetFMUstate, FMUstate);
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *FMUstate)
{
    SHIM(c);
    if (FMUstate == NULL || *FMUstate == NULL)
        return fmi2OK;   /* FMI 2.0: freeing a null state does nothing */
    s->worst = fmi2OK;
    {
        fmi2Status status = settle(s, inner_fmi2FreeFMUstate(s->inner, FMUstate));
        *FMUstate = NULL;
        return status;
    }
}

static fmi2Status no_serialisation(Shim *s, const char *call)
{
    char text[256];
    snprintf(text, sizeof text, "%s: this FMU does not serialise its state "
             "(canSerializeFMUstate=\"false\")", call);
    refuse(s, text);
    return fmi2Error;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate FMUstate, size_t *size)
{
    SHIM(c);
    (void)FMUstate;
    if (size != NULL)
        *size = 0;
    return no_serialisation(s, "fmi2SerializedFMUstateSize");
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate FMUstate, fmi2Byte serializedState[], size_t size)
{
    SHIM(c);
    (void)FMUstate;
    (void)serializedState;
    (void)size;
    return no_serialisation(s, "fmi2SerializeFMUstate");
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte serializedState[], size_t size,
                                   fmi2FMUstate *FMUstate)
{
    SHIM(c);
    (void)serializedState;
    (void)size;
    (void)FMUstate;
    return no_serialisation(s, "fmi2DeSerializeFMUstate");
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference vUnknown_ref[], size_t nUnknown,
                                        const fmi2ValueReference vKnown_ref[], size_t nKnown,
                                        const fmi2Real dvKnown[], fmi2Real dvUnknown[])
{
    SHIM(c);
    FORWARD(fmi2GetDirectionalDerivative, vUnknown_ref, nUnknown, vKnown_ref, nKnown, dvKnown, dvUnknown);
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                       const fmi2Integer order[], const fmi2Real value[])
{
    SHIM(c);
    FORWARD(fmi2SetRealInputDerivatives, vr, nvr, order, value);
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t nvr,
                                        const fmi2Integer order[], fmi2Real value[])
{
    SHIM(c);
    FORWARD(fmi2GetRealOutputDerivatives, vr, nvr, order, value);
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real currentCommunicationPoint, fmi2Real communicationStepSize,
                      fmi2Boolean noSetFMUStatePriorToCurrentPoint)
{
    SHIM(c);
    FORWARD(fmi2DoStep, currentCommunicationPoint, communicationStepSize, noSetFMUStatePriorToCurrentPoint);
}

fmi2Status fmi2CancelStep(fmi2Component c)
{
    SHIM(c);
    return settle(s, inner_fmi2CancelStep(s->inner));
}

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *value)
{
    SHIM(c);
    FORWARD(fmi2GetStatus, k, value);
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *value)
{
    SHIM(c);
    FORWARD(fmi2GetRealStatus, k, value);
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *value)
{
    SHIM(c);
    FORWARD(fmi2GetIntegerStatus, k, value);
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *value)
{
    SHIM(c);
    FORWARD(fmi2GetBooleanStatus, k, value);
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *value)
{
    SHIM(c);
    FORWARD(fmi2GetStringStatus, k, value);
}
