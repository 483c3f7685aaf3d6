/* The FMI 3.0 co-simulation frame the test FMUs share (fmu_core.c): instantiation, the
 * mode rules the tests rely on, scalar variables from a table, logging. Each FMU (node.c,
 * bus.c) supplies its variables and the model_* hooks below.
 *
 * Written for the tests of fmu-setm from the FMI 3.0 and FMI-LS-BUS 1.0 texts; no code of
 * another project. */
#ifndef LSBUS_TEST_FMU_CORE_H
#define LSBUS_TEST_FMU_CORE_H

#include <stddef.h>

#include "fmi3Functions.h"

typedef enum { MODE_INSTANTIATED, MODE_INIT, MODE_EVENT, MODE_STEP, MODE_TERMINATED } Mode;

typedef struct Core {
    char *name;
    fmi3InstanceEnvironment env;
    fmi3LogMessageCallback log_message;
    Mode mode;
    double time_s;
    /* the worst status logged since the API call began: the call returns it */
    fmi3Status logged;
    void *model;
} Core;

typedef enum { VT_FLOAT64, VT_INT32, VT_BOOLEAN, VT_STRING } VarType;
/* who may set a scalar: nobody (outputs), or parameters before initialisation ends */
typedef enum { SET_NEVER, SET_PARAMETER } Settable;

typedef struct {
    fmi3ValueReference vr;
    VarType type;
    size_t offset;      /* into the model's struct: double, int, int (Boolean) or char * */
    Settable settable;
} ScalarVar;

/* what each FMU defines */
extern const char MODEL_TOKEN[];
/* the scalar of that value reference and type (NULL: none); scalar_in() searches a table */
const ScalarVar *model_scalar(fmi3ValueReference vr, VarType type);
void *model_new(Core *c);                       /* start values; NULL: out of memory */
void model_free(Core *c);
fmi3Status model_exit_init(Core *c);            /* the FMU is in Event Mode after it */
fmi3Status model_do_step(Core *c, double t_s, double h_s, fmi3Boolean *event_needed);
fmi3Status model_update_discrete(Core *c);
fmi3Status model_enter_step(Core *c);
fmi3Status model_get_binary(Core *c, fmi3ValueReference vr, const fmi3Byte **value, size_t *size);
fmi3Status model_set_binary(Core *c, fmi3ValueReference vr, const fmi3Byte *value, size_t size);
fmi3Status model_get_clock(Core *c, fmi3ValueReference vr, fmi3Clock *value);
fmi3Status model_set_clock(Core *c, fmi3ValueReference vr, fmi3Clock value);
fmi3Status model_get_interval(Core *c, fmi3ValueReference vr, double *interval_s, fmi3IntervalQualifier *q);
void model_terminate(Core *c);

/* a message through the importer's callback; a status above the call's so far raises it */
void core_log(Core *c, fmi3Status status, const char *category, const char *fmt, ...)
    __attribute__((format(printf, 4, 5)));
/* fmi3Error with a message naming the call */
fmi3Status core_error(Core *c, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
const char *core_mode_name(Mode mode);
const ScalarVar *scalar_in(const ScalarVar *table, size_t n, fmi3ValueReference vr, VarType type);

#endif
