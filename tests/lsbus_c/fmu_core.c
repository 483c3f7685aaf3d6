/* The FMI 3.0 co-simulation frame of the test FMUs (see fmu_core.h). Only what a
 * co-simulation FMU with Event Mode, clocks and binaries needs is implemented; every other
 * FMI 3.0 function exists (an importer may look all of them up) and answers fmi3Error. */
#include "fmu_core.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define CORE(instance) ((Core *)(instance))

const char *core_mode_name(Mode mode)
{
    switch (mode) {
    case MODE_INSTANTIATED: return "Instantiated";
    case MODE_INIT: return "Initialization Mode";
    case MODE_EVENT: return "Event Mode";
    case MODE_STEP: return "Step Mode";
    case MODE_TERMINATED: return "Terminated";
    }
    return "?";
}

static void vlog(Core *c, fmi3Status status, const char *category, const char *fmt, va_list ap)
{
    char text[1024];
    vsnprintf(text, sizeof text, fmt, ap);
    if (status > c->logged)
        c->logged = status;
    if (c->log_message)
        c->log_message(c->env, status, category, text);
}

void core_log(Core *c, fmi3Status status, const char *category, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(c, status, category, fmt, ap);
    va_end(ap);
}

fmi3Status core_error(Core *c, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(c, fmi3Error, "logStatusError", fmt, ap);
    va_end(ap);
    return fmi3Error;
}

/* every API call starts with a clean slate and returns the worse of its own status and
 * what it logged */
static fmi3Status done(Core *c, fmi3Status status)
{
    fmi3Status out = status > c->logged ? status : c->logged;
    c->logged = fmi3OK;
    return out;
}

const ScalarVar *scalar_in(const ScalarVar *table, size_t n, fmi3ValueReference vr, VarType type)
{
    for (size_t i = 0; i < n; i++)
        if (table[i].vr == vr && table[i].type == type)
            return &table[i];
    return NULL;
}

static void *field(Core *c, const ScalarVar *v)
{
    return (char *)c->model + v->offset;
}

static fmi3Status may_set(Core *c, const ScalarVar *v)
{
    if (v->settable == SET_NEVER)
        return core_error(c, "value reference %u cannot be set", (unsigned)v->vr);
    if (c->mode != MODE_INSTANTIATED && c->mode != MODE_INIT)
        return core_error(c, "parameter %u is fixed: set it before fmi3ExitInitializationMode (mode: %s)",
                          (unsigned)v->vr, core_mode_name(c->mode));
    return fmi3OK;
}

/* ---- instantiation and modes ---------------------------------------------------------- */

const char *fmi3GetVersion(void) { return fmi3Version; }

fmi3Status fmi3SetDebugLogging(fmi3Instance instance, fmi3Boolean loggingOn, size_t nCategories,
                               const fmi3String categories[])
{
    (void)instance; (void)loggingOn; (void)nCategories; (void)categories;
    return fmi3OK;
}

fmi3Instance fmi3InstantiateModelExchange(fmi3String instanceName, fmi3String instantiationToken,
                                          fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                          fmi3InstanceEnvironment instanceEnvironment,
                                          fmi3LogMessageCallback logMessage)
{
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError", "this FMU is co-simulation only");
    return NULL;
}

fmi3Instance fmi3InstantiateCoSimulation(fmi3String instanceName, fmi3String instantiationToken,
                                         fmi3String resourcePath, fmi3Boolean visible, fmi3Boolean loggingOn,
                                         fmi3Boolean eventModeUsed, fmi3Boolean earlyReturnAllowed,
                                         const fmi3ValueReference requiredIntermediateVariables[],
                                         size_t nRequiredIntermediateVariables,
                                         fmi3InstanceEnvironment instanceEnvironment,
                                         fmi3LogMessageCallback logMessage,
                                         fmi3IntermediateUpdateCallback intermediateUpdate)
{
    (void)resourcePath; (void)visible; (void)loggingOn; (void)earlyReturnAllowed;
    (void)requiredIntermediateVariables; (void)nRequiredIntermediateVariables; (void)intermediateUpdate;
    if (!instantiationToken || strcmp(instantiationToken, MODEL_TOKEN) != 0) {
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "instantiation token does not match this FMU's");
        return NULL;
    }
    /* the LS-BUS clocks tick in Event Mode: without it no operation can pass */
    if (!eventModeUsed) {
        if (logMessage)
            logMessage(instanceEnvironment, fmi3Error, "logStatusError",
                       "instantiate with eventModeUsed = fmi3True: bus operations are exchanged in Event Mode");
        return NULL;
    }
    Core *c = calloc(1, sizeof *c);
    if (!c)
        return NULL;
    c->name = strdup(instanceName ? instanceName : "");
    c->env = instanceEnvironment;
    c->log_message = logMessage;
    c->mode = MODE_INSTANTIATED;
    c->model = model_new(c);
    if (!c->model || !c->name) {
        free(c->name);
        free(c);
        return NULL;
    }
    return c;
}

fmi3Instance fmi3InstantiateScheduledExecution(fmi3String instanceName, fmi3String instantiationToken,
                                               fmi3String resourcePath, fmi3Boolean visible,
                                               fmi3Boolean loggingOn, fmi3InstanceEnvironment instanceEnvironment,
                                               fmi3LogMessageCallback logMessage, fmi3ClockUpdateCallback clockUpdate,
                                               fmi3LockPreemptionCallback lockPreemption,
                                               fmi3UnlockPreemptionCallback unlockPreemption)
{
    (void)instanceName; (void)instantiationToken; (void)resourcePath; (void)visible; (void)loggingOn;
    (void)clockUpdate; (void)lockPreemption; (void)unlockPreemption;
    if (logMessage)
        logMessage(instanceEnvironment, fmi3Error, "logStatusError", "this FMU is co-simulation only");
    return NULL;
}

void fmi3FreeInstance(fmi3Instance instance)
{
    Core *c = CORE(instance);
    if (!c)
        return;
    model_free(c);
    free(c->name);
    free(c);
}

fmi3Status fmi3EnterInitializationMode(fmi3Instance instance, fmi3Boolean toleranceDefined, fmi3Float64 tolerance,
                                       fmi3Float64 startTime, fmi3Boolean stopTimeDefined, fmi3Float64 stopTime)
{
    Core *c = CORE(instance);
    (void)toleranceDefined; (void)tolerance; (void)stopTimeDefined; (void)stopTime;
    if (c->mode != MODE_INSTANTIATED)
        return done(c, core_error(c, "fmi3EnterInitializationMode in %s", core_mode_name(c->mode)));
    c->time_s = startTime;
    c->mode = MODE_INIT;
    return done(c, fmi3OK);
}

fmi3Status fmi3ExitInitializationMode(fmi3Instance instance)
{
    Core *c = CORE(instance);
    if (c->mode != MODE_INIT)
        return done(c, core_error(c, "fmi3ExitInitializationMode in %s", core_mode_name(c->mode)));
    fmi3Status status = model_exit_init(c);
    if (status <= fmi3Warning)
        c->mode = MODE_EVENT;   /* eventModeUsed: initialisation ends in Event Mode */
    return done(c, status);
}

fmi3Status fmi3EnterEventMode(fmi3Instance instance)
{
    Core *c = CORE(instance);
    if (c->mode != MODE_STEP)
        return done(c, core_error(c, "fmi3EnterEventMode in %s", core_mode_name(c->mode)));
    c->mode = MODE_EVENT;
    return done(c, fmi3OK);
}

fmi3Status fmi3EnterStepMode(fmi3Instance instance)
{
    Core *c = CORE(instance);
    if (c->mode != MODE_EVENT)
        return done(c, core_error(c, "fmi3EnterStepMode in %s", core_mode_name(c->mode)));
    fmi3Status status = model_enter_step(c);
    c->mode = MODE_STEP;
    return done(c, status);
}

fmi3Status fmi3Terminate(fmi3Instance instance)
{
    Core *c = CORE(instance);
    if (c->mode != MODE_EVENT && c->mode != MODE_STEP)
        return done(c, core_error(c, "fmi3Terminate in %s", core_mode_name(c->mode)));
    model_terminate(c);
    c->mode = MODE_TERMINATED;
    return done(c, fmi3OK);
}

fmi3Status fmi3Reset(fmi3Instance instance)
{
    Core *c = CORE(instance);
    model_free(c);
    c->model = model_new(c);
    c->mode = MODE_INSTANTIATED;
    c->time_s = 0.0;
    return done(c, c->model ? fmi3OK : fmi3Fatal);
}

fmi3Status fmi3DoStep(fmi3Instance instance, fmi3Float64 currentCommunicationPoint,
                      fmi3Float64 communicationStepSize, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                      fmi3Boolean *eventHandlingNeeded, fmi3Boolean *terminateSimulation,
                      fmi3Boolean *earlyReturn, fmi3Float64 *lastSuccessfulTime)
{
    Core *c = CORE(instance);
    (void)noSetFMUStatePriorToCurrentPoint;
    *eventHandlingNeeded = fmi3False;
    *terminateSimulation = fmi3False;
    *earlyReturn = fmi3False;   /* never: mightReturnEarlyFromDoStep = false */
    *lastSuccessfulTime = c->time_s;
    if (c->mode != MODE_STEP)
        return done(c, core_error(c, "fmi3DoStep in %s", core_mode_name(c->mode)));
    if (!(communicationStepSize > 0.0))
        return done(c, core_error(c, "fmi3DoStep: communicationStepSize %.17g is not > 0", communicationStepSize));
    /* an importer whose time disagrees with ours is stepping someone else's schedule */
    double slack = 1e-9 * (1.0 + (c->time_s < 0 ? -c->time_s : c->time_s));
    if (currentCommunicationPoint < c->time_s - slack || currentCommunicationPoint > c->time_s + slack)
        return done(c, core_error(c, "fmi3DoStep from t = %.17g, but this FMU is at t = %.17g",
                                  currentCommunicationPoint, c->time_s));
    fmi3Status status = model_do_step(c, currentCommunicationPoint, communicationStepSize, eventHandlingNeeded);
    *lastSuccessfulTime = c->time_s;
    return done(c, status);
}

fmi3Status fmi3UpdateDiscreteStates(fmi3Instance instance, fmi3Boolean *discreteStatesNeedUpdate,
                                    fmi3Boolean *terminateSimulation,
                                    fmi3Boolean *nominalsOfContinuousStatesChanged,
                                    fmi3Boolean *valuesOfContinuousStatesChanged,
                                    fmi3Boolean *nextEventTimeDefined, fmi3Float64 *nextEventTime)
{
    Core *c = CORE(instance);
    *discreteStatesNeedUpdate = fmi3False;
    *terminateSimulation = fmi3False;
    *nominalsOfContinuousStatesChanged = fmi3False;
    *valuesOfContinuousStatesChanged = fmi3False;
    *nextEventTimeDefined = fmi3False;
    *nextEventTime = 0.0;
    if (c->mode != MODE_EVENT)
        return done(c, core_error(c, "fmi3UpdateDiscreteStates in %s", core_mode_name(c->mode)));
    return done(c, model_update_discrete(c));
}

fmi3Status fmi3EvaluateDiscreteStates(fmi3Instance instance)
{
    Core *c = CORE(instance);
    return done(c, core_error(c, "fmi3EvaluateDiscreteStates is not provided"));
}

/* ---- scalars --------------------------------------------------------------------------- */

fmi3Status fmi3GetFloat64(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n, fmi3Float64 values[],
                          size_t nValues)
{
    Core *c = CORE(instance);
    if (n != nValues)
        return done(c, core_error(c, "fmi3GetFloat64: %zu values for %zu references", nValues, n));
    for (size_t i = 0; i < n; i++) {
        if (vrs[i] == 0) {          /* the independent variable */
            values[i] = c->time_s;
            continue;
        }
        const ScalarVar *v = model_scalar(vrs[i], VT_FLOAT64);
        if (!v)
            return done(c, core_error(c, "fmi3GetFloat64: no Float64 with value reference %u", (unsigned)vrs[i]));
        values[i] = *(double *)field(c, v);
    }
    return done(c, fmi3OK);
}

fmi3Status fmi3SetFloat64(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n,
                          const fmi3Float64 values[], size_t nValues)
{
    Core *c = CORE(instance);
    if (n != nValues)
        return done(c, core_error(c, "fmi3SetFloat64: %zu values for %zu references", nValues, n));
    for (size_t i = 0; i < n; i++) {
        const ScalarVar *v = model_scalar(vrs[i], VT_FLOAT64);
        if (!v)
            return done(c, core_error(c, "fmi3SetFloat64: no Float64 with value reference %u", (unsigned)vrs[i]));
        if (may_set(c, v) != fmi3OK)
            return done(c, fmi3Error);
        *(double *)field(c, v) = values[i];
    }
    return done(c, fmi3OK);
}

fmi3Status fmi3GetInt32(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n, fmi3Int32 values[],
                        size_t nValues)
{
    Core *c = CORE(instance);
    if (n != nValues)
        return done(c, core_error(c, "fmi3GetInt32: %zu values for %zu references", nValues, n));
    for (size_t i = 0; i < n; i++) {
        const ScalarVar *v = model_scalar(vrs[i], VT_INT32);
        if (!v)
            return done(c, core_error(c, "fmi3GetInt32: no Int32 with value reference %u", (unsigned)vrs[i]));
        values[i] = *(int *)field(c, v);
    }
    return done(c, fmi3OK);
}

fmi3Status fmi3SetInt32(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n, const fmi3Int32 values[],
                        size_t nValues)
{
    Core *c = CORE(instance);
    if (n != nValues)
        return done(c, core_error(c, "fmi3SetInt32: %zu values for %zu references", nValues, n));
    for (size_t i = 0; i < n; i++) {
        const ScalarVar *v = model_scalar(vrs[i], VT_INT32);
        if (!v)
            return done(c, core_error(c, "fmi3SetInt32: no Int32 with value reference %u", (unsigned)vrs[i]));
        if (may_set(c, v) != fmi3OK)
            return done(c, fmi3Error);
        *(int *)field(c, v) = values[i];
    }
    return done(c, fmi3OK);
}

fmi3Status fmi3GetBoolean(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n, fmi3Boolean values[],
                          size_t nValues)
{
    Core *c = CORE(instance);
    if (n != nValues)
        return done(c, core_error(c, "fmi3GetBoolean: %zu values for %zu references", nValues, n));
    for (size_t i = 0; i < n; i++) {
        const ScalarVar *v = model_scalar(vrs[i], VT_BOOLEAN);
        if (!v)
            return done(c, core_error(c, "fmi3GetBoolean: no Boolean with value reference %u", (unsigned)vrs[i]));
        values[i] = *(int *)field(c, v) != 0;
    }
    return done(c, fmi3OK);
}

fmi3Status fmi3SetBoolean(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n,
                          const fmi3Boolean values[], size_t nValues)
{
    Core *c = CORE(instance);
    if (n != nValues)
        return done(c, core_error(c, "fmi3SetBoolean: %zu values for %zu references", nValues, n));
    for (size_t i = 0; i < n; i++) {
        const ScalarVar *v = model_scalar(vrs[i], VT_BOOLEAN);
        if (!v)
            return done(c, core_error(c, "fmi3SetBoolean: no Boolean with value reference %u", (unsigned)vrs[i]));
        if (may_set(c, v) != fmi3OK)
            return done(c, fmi3Error);
        *(int *)field(c, v) = values[i] ? 1 : 0;
    }
    return done(c, fmi3OK);
}

fmi3Status fmi3GetString(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n, fmi3String values[],
                         size_t nValues)
{
    Core *c = CORE(instance);
    if (n != nValues)
        return done(c, core_error(c, "fmi3GetString: %zu values for %zu references", nValues, n));
    for (size_t i = 0; i < n; i++) {
        const ScalarVar *v = model_scalar(vrs[i], VT_STRING);
        if (!v)
            return done(c, core_error(c, "fmi3GetString: no String with value reference %u", (unsigned)vrs[i]));
        char *s = *(char **)field(c, v);
        values[i] = s ? s : "";
    }
    return done(c, fmi3OK);
}

fmi3Status fmi3SetString(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n, const fmi3String values[],
                         size_t nValues)
{
    Core *c = CORE(instance);
    if (n != nValues)
        return done(c, core_error(c, "fmi3SetString: %zu values for %zu references", nValues, n));
    for (size_t i = 0; i < n; i++) {
        const ScalarVar *v = model_scalar(vrs[i], VT_STRING);
        if (!v)
            return done(c, core_error(c, "fmi3SetString: no String with value reference %u", (unsigned)vrs[i]));
        if (may_set(c, v) != fmi3OK)
            return done(c, fmi3Error);
        char **slot = (char **)field(c, v);
        char *copy = strdup(values[i] ? values[i] : "");
        if (!copy)
            return done(c, fmi3Fatal);
        free(*slot);
        *slot = copy;
    }
    return done(c, fmi3OK);
}

/* types no variable of these FMUs has */
#define NO_SUCH_TYPE(fname, T, CONST)                                                               \
    fmi3Status fname(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n, CONST T values[], \
                     size_t nValues)                                                                \
    {                                                                                               \
        (void)vrs; (void)n; (void)values; (void)nValues;                                            \
        return done(CORE(instance), core_error(CORE(instance), #fname ": this FMU has no such variable")); \
    }
NO_SUCH_TYPE(fmi3GetFloat32, fmi3Float32, )
NO_SUCH_TYPE(fmi3GetInt8, fmi3Int8, )
NO_SUCH_TYPE(fmi3GetUInt8, fmi3UInt8, )
NO_SUCH_TYPE(fmi3GetInt16, fmi3Int16, )
NO_SUCH_TYPE(fmi3GetUInt16, fmi3UInt16, )
NO_SUCH_TYPE(fmi3GetUInt32, fmi3UInt32, )
NO_SUCH_TYPE(fmi3GetInt64, fmi3Int64, )
NO_SUCH_TYPE(fmi3GetUInt64, fmi3UInt64, )
NO_SUCH_TYPE(fmi3SetFloat32, fmi3Float32, const)
NO_SUCH_TYPE(fmi3SetInt8, fmi3Int8, const)
NO_SUCH_TYPE(fmi3SetUInt8, fmi3UInt8, const)
NO_SUCH_TYPE(fmi3SetInt16, fmi3Int16, const)
NO_SUCH_TYPE(fmi3SetUInt16, fmi3UInt16, const)
NO_SUCH_TYPE(fmi3SetUInt32, fmi3UInt32, const)
NO_SUCH_TYPE(fmi3SetInt64, fmi3Int64, const)
NO_SUCH_TYPE(fmi3SetUInt64, fmi3UInt64, const)

/* ---- binaries and clocks: the model's ------------------------------------------------ */

fmi3Status fmi3GetBinary(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n, size_t valueSizes[],
                         fmi3Binary values[], size_t nValues)
{
    Core *c = CORE(instance);
    if (n != nValues)
        return done(c, core_error(c, "fmi3GetBinary: %zu values for %zu references", nValues, n));
    fmi3Status status = fmi3OK;
    for (size_t i = 0; i < n && status <= fmi3Warning; i++) {
        const fmi3Byte *value = NULL;
        size_t size = 0;
        fmi3Status s = model_get_binary(c, vrs[i], &value, &size);
        values[i] = value;
        valueSizes[i] = size;
        if (s > status)
            status = s;
    }
    return done(c, status);
}

fmi3Status fmi3SetBinary(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n, const size_t valueSizes[],
                         const fmi3Binary values[], size_t nValues)
{
    Core *c = CORE(instance);
    if (n != nValues)
        return done(c, core_error(c, "fmi3SetBinary: %zu values for %zu references", nValues, n));
    fmi3Status status = fmi3OK;
    for (size_t i = 0; i < n && status <= fmi3Warning; i++) {
        fmi3Status s = model_set_binary(c, vrs[i], values[i], valueSizes[i]);
        if (s > status)
            status = s;
    }
    return done(c, status);
}

fmi3Status fmi3GetClock(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n, fmi3Clock values[])
{
    Core *c = CORE(instance);
    if (c->mode != MODE_EVENT)
        return done(c, core_error(c, "fmi3GetClock in %s", core_mode_name(c->mode)));
    fmi3Status status = fmi3OK;
    for (size_t i = 0; i < n && status <= fmi3Warning; i++) {
        fmi3Status s = model_get_clock(c, vrs[i], &values[i]);
        if (s > status)
            status = s;
    }
    return done(c, status);
}

fmi3Status fmi3SetClock(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n, const fmi3Clock values[])
{
    Core *c = CORE(instance);
    if (c->mode != MODE_EVENT)
        return done(c, core_error(c, "fmi3SetClock in %s", core_mode_name(c->mode)));
    fmi3Status status = fmi3OK;
    for (size_t i = 0; i < n && status <= fmi3Warning; i++) {
        fmi3Status s = model_set_clock(c, vrs[i], values[i]);
        if (s > status)
            status = s;
    }
    return done(c, status);
}

fmi3Status fmi3GetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n,
                                  fmi3Float64 intervals[], fmi3IntervalQualifier qualifiers[])
{
    Core *c = CORE(instance);
    if (c->mode != MODE_EVENT && c->mode != MODE_STEP && c->mode != MODE_INIT)
        return done(c, core_error(c, "fmi3GetIntervalDecimal in %s", core_mode_name(c->mode)));
    fmi3Status status = fmi3OK;
    for (size_t i = 0; i < n && status <= fmi3Warning; i++) {
        fmi3Status s = model_get_interval(c, vrs[i], &intervals[i], &qualifiers[i]);
        if (s > status)
            status = s;
    }
    return done(c, status);
}

/* ---- everything else: not provided ----------------------------------------------------- */

#define NOT_PROVIDED(call) return done(CORE(instance), core_error(CORE(instance), call " is not provided"))

fmi3Status fmi3GetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n,
                                   fmi3UInt64 counters[], fmi3UInt64 resolutions[],
                                   fmi3IntervalQualifier qualifiers[])
{
    (void)vrs; (void)n; (void)counters; (void)resolutions; (void)qualifiers;
    NOT_PROVIDED("fmi3GetIntervalFraction (use fmi3GetIntervalDecimal)");
}

fmi3Status fmi3GetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n, fmi3Float64 shifts[])
{
    (void)vrs; (void)n; (void)shifts;
    NOT_PROVIDED("fmi3GetShiftDecimal");
}

fmi3Status fmi3GetShiftFraction(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n,
                                fmi3UInt64 counters[], fmi3UInt64 resolutions[])
{
    (void)vrs; (void)n; (void)counters; (void)resolutions;
    NOT_PROVIDED("fmi3GetShiftFraction");
}

fmi3Status fmi3SetIntervalDecimal(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n,
                                  const fmi3Float64 intervals[])
{
    (void)vrs; (void)n; (void)intervals;
    NOT_PROVIDED("fmi3SetIntervalDecimal");
}

fmi3Status fmi3SetIntervalFraction(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n,
                                   const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    (void)vrs; (void)n; (void)counters; (void)resolutions;
    NOT_PROVIDED("fmi3SetIntervalFraction");
}

fmi3Status fmi3SetShiftDecimal(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n,
                               const fmi3Float64 shifts[])
{
    (void)vrs; (void)n; (void)shifts;
    NOT_PROVIDED("fmi3SetShiftDecimal");
}

fmi3Status fmi3SetShiftFraction(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n,
                                const fmi3UInt64 counters[], const fmi3UInt64 resolutions[])
{
    (void)vrs; (void)n; (void)counters; (void)resolutions;
    NOT_PROVIDED("fmi3SetShiftFraction");
}

fmi3Status fmi3GetNumberOfVariableDependencies(fmi3Instance instance, fmi3ValueReference valueReference,
                                               size_t *nDependencies)
{
    (void)valueReference; (void)nDependencies;
    NOT_PROVIDED("fmi3GetNumberOfVariableDependencies");
}

fmi3Status fmi3GetVariableDependencies(fmi3Instance instance, fmi3ValueReference dependent,
                                       size_t elementIndicesOfDependent[], fmi3ValueReference independents[],
                                       size_t elementIndicesOfIndependents[], fmi3DependencyKind dependencyKinds[],
                                       size_t nDependencies)
{
    (void)dependent; (void)elementIndicesOfDependent; (void)independents; (void)elementIndicesOfIndependents;
    (void)dependencyKinds; (void)nDependencies;
    NOT_PROVIDED("fmi3GetVariableDependencies");
}

fmi3Status fmi3GetFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    (void)FMUState;
    NOT_PROVIDED("fmi3GetFMUState");
}

fmi3Status fmi3SetFMUState(fmi3Instance instance, fmi3FMUState FMUState)
{
    (void)FMUState;
    NOT_PROVIDED("fmi3SetFMUState");
}

fmi3Status fmi3FreeFMUState(fmi3Instance instance, fmi3FMUState *FMUState)
{
    (void)FMUState;
    NOT_PROVIDED("fmi3FreeFMUState");
}

fmi3Status fmi3SerializedFMUStateSize(fmi3Instance instance, fmi3FMUState FMUState, size_t *size)
{
    (void)FMUState; (void)size;
    NOT_PROVIDED("fmi3SerializedFMUStateSize");
}

fmi3Status fmi3SerializeFMUState(fmi3Instance instance, fmi3FMUState FMUState, fmi3Byte serializedState[],
                                 size_t size)
{
    (void)FMUState; (void)serializedState; (void)size;
    NOT_PROVIDED("fmi3SerializeFMUState");
}

fmi3Status fmi3DeserializeFMUState(fmi3Instance instance, const fmi3Byte serializedState[], size_t size,
                                   fmi3FMUState *FMUState)
{
    (void)serializedState; (void)size; (void)FMUState;
    NOT_PROVIDED("fmi3DeserializeFMUState");
}

fmi3Status fmi3GetDirectionalDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                        const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                        size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity;
    (void)nSensitivity;
    NOT_PROVIDED("fmi3GetDirectionalDerivative");
}

fmi3Status fmi3GetAdjointDerivative(fmi3Instance instance, const fmi3ValueReference unknowns[], size_t nUnknowns,
                                    const fmi3ValueReference knowns[], size_t nKnowns, const fmi3Float64 seed[],
                                    size_t nSeed, fmi3Float64 sensitivity[], size_t nSensitivity)
{
    (void)unknowns; (void)nUnknowns; (void)knowns; (void)nKnowns; (void)seed; (void)nSeed; (void)sensitivity;
    (void)nSensitivity;
    NOT_PROVIDED("fmi3GetAdjointDerivative");
}

fmi3Status fmi3EnterConfigurationMode(fmi3Instance instance) { NOT_PROVIDED("fmi3EnterConfigurationMode"); }

fmi3Status fmi3ExitConfigurationMode(fmi3Instance instance) { NOT_PROVIDED("fmi3ExitConfigurationMode"); }

fmi3Status fmi3EnterContinuousTimeMode(fmi3Instance instance) { NOT_PROVIDED("fmi3EnterContinuousTimeMode"); }

fmi3Status fmi3CompletedIntegratorStep(fmi3Instance instance, fmi3Boolean noSetFMUStatePriorToCurrentPoint,
                                       fmi3Boolean *enterEventMode, fmi3Boolean *terminateSimulation)
{
    (void)noSetFMUStatePriorToCurrentPoint; (void)enterEventMode; (void)terminateSimulation;
    NOT_PROVIDED("fmi3CompletedIntegratorStep");
}

fmi3Status fmi3SetTime(fmi3Instance instance, fmi3Float64 time)
{
    (void)time;
    NOT_PROVIDED("fmi3SetTime");
}

fmi3Status fmi3SetContinuousStates(fmi3Instance instance, const fmi3Float64 continuousStates[],
                                   size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    NOT_PROVIDED("fmi3SetContinuousStates");
}

fmi3Status fmi3GetContinuousStateDerivatives(fmi3Instance instance, fmi3Float64 derivatives[],
                                             size_t nContinuousStates)
{
    (void)derivatives; (void)nContinuousStates;
    NOT_PROVIDED("fmi3GetContinuousStateDerivatives");
}

fmi3Status fmi3GetEventIndicators(fmi3Instance instance, fmi3Float64 eventIndicators[], size_t nEventIndicators)
{
    (void)eventIndicators; (void)nEventIndicators;
    NOT_PROVIDED("fmi3GetEventIndicators");
}

fmi3Status fmi3GetContinuousStates(fmi3Instance instance, fmi3Float64 continuousStates[], size_t nContinuousStates)
{
    (void)continuousStates; (void)nContinuousStates;
    NOT_PROVIDED("fmi3GetContinuousStates");
}

fmi3Status fmi3GetNominalsOfContinuousStates(fmi3Instance instance, fmi3Float64 nominals[], size_t nContinuousStates)
{
    (void)nominals; (void)nContinuousStates;
    NOT_PROVIDED("fmi3GetNominalsOfContinuousStates");
}

fmi3Status fmi3GetNumberOfEventIndicators(fmi3Instance instance, size_t *nEventIndicators)
{
    (void)nEventIndicators;
    NOT_PROVIDED("fmi3GetNumberOfEventIndicators");
}

fmi3Status fmi3GetNumberOfContinuousStates(fmi3Instance instance, size_t *nContinuousStates)
{
    (void)nContinuousStates;
    NOT_PROVIDED("fmi3GetNumberOfContinuousStates");
}

fmi3Status fmi3GetOutputDerivatives(fmi3Instance instance, const fmi3ValueReference vrs[], size_t n,
                                    const fmi3Int32 orders[], fmi3Float64 values[], size_t nValues)
{
    (void)vrs; (void)n; (void)orders; (void)values; (void)nValues;
    NOT_PROVIDED("fmi3GetOutputDerivatives");
}

fmi3Status fmi3ActivateModelPartition(fmi3Instance instance, fmi3ValueReference clockReference,
                                      fmi3Float64 activationTime)
{
    (void)clockReference; (void)activationTime;
    NOT_PROVIDED("fmi3ActivateModelPartition");
}
