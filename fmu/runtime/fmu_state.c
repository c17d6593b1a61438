/*
 * fmu_state.c -- FMU state: snapshots and serialization. See instance.h and model.h.
 */
#include <float.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include "exact.h"
#include "solver.h"
#include "instance_internal.h"

/* ---- serialized FMU state ------------------------------------------------------------ */

static const unsigned int SNAPSHOT_MAGIC = 0x53464d43u; /* "CMFS" */
static const char SERIAL_MAGIC[4] = {'C', 'S', 'F', 'S'};
static const uint32_t SERIAL_FORMAT = 2u;

typedef struct {
    unsigned int magic;
    int state;
    int stop_time_defined;
    double time;
    double start_time;
    double stop_time;
    double rtol;
    double next_sample;
    double next_time_event;
    double step_proposal;
    unsigned long counters[4];
    double *p;
    double *u_set;
    double *u;
    double *x;
    double *pm;
    int *mode;
} CosimSnapshot;

/* ==================================================================================== */
/* FMU state                                                                            */
/* ==================================================================================== */

static size_t snapshot_bytes(void)
{
    return sizeof(CosimSnapshot)
           + sizeof(double)
                 * (size_t)(model_n_params + 2 * model_n_inputs + model_n_states + PM_DOUBLES + 4)
           + sizeof(int) * (size_t)(model_n_switches + 1);
}

static CosimSnapshot *new_snapshot(CosimInstance *inst)
{
    unsigned char *block = (unsigned char *)inst->allocate(1, snapshot_bytes());
    CosimSnapshot *s = (CosimSnapshot *)block;
    double *d;

    if (block == NULL) {
        return NULL;
    }
    d = (double *)(block + sizeof(CosimSnapshot));
    s->magic = SNAPSHOT_MAGIC;
    s->p = d;
    s->u_set = s->p + model_n_params;
    s->u = s->u_set + model_n_inputs;
    s->x = s->u + model_n_inputs;
    s->pm = s->x + model_n_states + 1;
    s->mode = (int *)(s->pm + PM_DOUBLES);
    return s;
}

static void copy_arrays(int to_snapshot, CosimSnapshot *s, CosimInstance *inst)
{
    const size_t np = sizeof(double) * (size_t)model_n_params;
    const size_t nu = sizeof(double) * (size_t)model_n_inputs;
    const size_t nx = sizeof(double) * (size_t)model_n_states;
    const size_t nm = sizeof(int) * (size_t)model_n_switches;
    const size_t npm = sizeof(double) * (size_t)PM_DOUBLES;

    if (to_snapshot) {
        memcpy(s->p, inst->p, np);
        memcpy(s->u_set, inst->u_set, nu);
        memcpy(s->u, inst->u, nu);
        memcpy(s->x, inst->x, nx);
        memcpy(s->pm, inst->pm, npm);
        memcpy(s->mode, inst->mode, nm);
    } else {
        memcpy(inst->p, s->p, np);
        memcpy(inst->u_set, s->u_set, nu);
        memcpy(inst->u, s->u, nu);
        memcpy(inst->x, s->x, nx);
        memcpy(inst->pm, s->pm, npm);
        memcpy(inst->mode, s->mode, nm);
    }
}

static void take_snapshot(CosimInstance *inst, CosimSnapshot *s)
{
    s->state = (int)inst->state;
    s->stop_time_defined = inst->stop_time_defined;
    s->time = inst->time;
    s->start_time = inst->start_time;
    s->stop_time = inst->stop_time;
    s->rtol = inst->rtol;
    s->next_sample = inst->next_sample;
    s->next_time_event = inst->next_time_event;
    s->step_proposal = inst->step_proposal;
    s->counters[0] = inst->n_steps;
    s->counters[1] = inst->n_rejected;
    s->counters[2] = inst->n_time_events;
    s->counters[3] = inst->n_state_events;
    copy_arrays(1, s, inst);
}

static int valid_snapshot(CosimInstance *inst, const char *function, const void *state)
{
    const CosimSnapshot *s = (const CosimSnapshot *)state;

    if (s == NULL) {
        cosim_log_error(inst, "%s: the FMU state is NULL", function);
        return 0;
    }
    if (s->magic != SNAPSHOT_MAGIC) {
        cosim_log_error(inst, "%s: the FMU state was not created by this FMU", function);
        return 0;
    }
    return 1;
}

CosimStatus cosim_get_fmu_state(CosimInstance *inst, const char *function, void **state)
{
    CosimSnapshot *s;

    if (!cosim_allowed(inst, function, ANY_STATE)) {
        return COSIM_ERROR;
    }
    if (state == NULL) {
        return cosim_log_error(inst, "%s: FMUState pointer is NULL", function);
    }
    s = (CosimSnapshot *)*state;
    if (s != NULL && !valid_snapshot(inst, function, s)) {
        return COSIM_ERROR;
    }
    if (s == NULL) {
        s = new_snapshot(inst);
        if (s == NULL) {
            return cosim_log_error(inst, "%s: out of memory", function);
        }
    }
    take_snapshot(inst, s);
    *state = s;
    return COSIM_OK;
}

CosimStatus cosim_set_fmu_state(CosimInstance *inst, const char *function, const void *state)
{
    const CosimSnapshot *s = (const CosimSnapshot *)state;

    if (!cosim_allowed(inst, function, ANY_STATE) || !valid_snapshot(inst, function, state)) {
        return COSIM_ERROR;
    }
    if (s->state == COSIM_STATE_EVENT && cosim_is_fmi3_cs(inst) && !inst->event_mode_used) {
        return cosim_log_error(inst, "%s: the FMU state was taken in Event Mode but this "
                               "instance was instantiated with eventModeUsed = false",
                               function);
    }
    inst->state = (CosimState)s->state;
    inst->stop_time_defined = s->stop_time_defined;
    inst->time = s->time;
    inst->start_time = s->start_time;
    inst->stop_time = s->stop_time;
    inst->rtol = s->rtol;
    inst->next_sample = s->next_sample;
    inst->next_time_event = s->next_time_event;
    inst->step_proposal = s->step_proposal;
    inst->n_steps = s->counters[0];
    inst->n_rejected = s->counters[1];
    inst->n_time_events = s->counters[2];
    inst->n_state_events = s->counters[3];
    copy_arrays(0, (CosimSnapshot *)s, inst);
    {
        int i;
        for (i = 0; i < model_n_states; i++) {
            inst->atol[i] = inst->rtol * fabs(model_state_nominals[i]);
            if (!(inst->atol[i] > 0.0)) {
                inst->atol[i] = inst->rtol;
            }
        }
    }
    return COSIM_OK;
}

CosimStatus cosim_free_fmu_state(CosimInstance *inst, const char *function, void **state)
{
    if (!cosim_allowed(inst, function, ANY_STATE)) {
        return COSIM_ERROR;
    }
    if (state == NULL) {
        return cosim_log_error(inst, "%s: FMUState pointer is NULL", function);
    }
    if (*state == NULL) {
        return COSIM_OK;
    }
    if (!valid_snapshot(inst, function, *state)) {
        return COSIM_ERROR;
    }
    ((CosimSnapshot *)*state)->magic = 0u;
    inst->release(*state);
    *state = NULL;
    return COSIM_OK;
}

/* FNV-1a hash of the instantiation token: ties a serialized state to its model. */
static uint64_t token_hash(void)
{
    uint64_t h = 1469598103934665603ULL;
    const unsigned char *c = (const unsigned char *)model_instantiation_token;

    while (*c) {
        h ^= (uint64_t)*c++;
        h *= 1099511628211ULL;
    }
    return h;
}

static size_t serial_bytes(void)
{
    return 4 + sizeof(uint32_t) + sizeof(uint64_t) + 6 * sizeof(int32_t) + 7 * sizeof(double)
           + 4 * sizeof(uint64_t)
           + sizeof(double) * (size_t)(model_n_params + 2 * model_n_inputs + model_n_states)
           + sizeof(double) * (size_t)PM_DOUBLES + sizeof(int32_t) * (size_t)model_n_switches;
}

typedef struct {
    unsigned char *out;
    const unsigned char *in;
    size_t pos;
} Cursor;

static void put(Cursor *c, const void *data, size_t n)
{
    memcpy(c->out + c->pos, data, n);
    c->pos += n;
}

static void get(Cursor *c, void *data, size_t n)
{
    memcpy(data, c->in + c->pos, n);
    c->pos += n;
}

static void put_i32(Cursor *c, int value)
{
    int32_t v = (int32_t)value;
    put(c, &v, sizeof v);
}

static int get_i32(Cursor *c)
{
    int32_t v;
    get(c, &v, sizeof v);
    return (int)v;
}

static void put_u64(Cursor *c, uint64_t value)
{
    put(c, &value, sizeof value);
}

static uint64_t get_u64(Cursor *c)
{
    uint64_t v;
    get(c, &v, sizeof v);
    return v;
}

CosimStatus cosim_serialized_size(CosimInstance *inst, const char *function, const void *state,
                                  size_t *size)
{
    if (!cosim_allowed(inst, function, ANY_STATE) || !valid_snapshot(inst, function, state)) {
        return COSIM_ERROR;
    }
    if (size == NULL) {
        return cosim_log_error(inst, "%s: size pointer is NULL", function);
    }
    *size = serial_bytes();
    return COSIM_OK;
}

CosimStatus cosim_serialize(CosimInstance *inst, const char *function, const void *state,
                            unsigned char buffer[], size_t size)
{
    const CosimSnapshot *s = (const CosimSnapshot *)state;
    const uint32_t format = SERIAL_FORMAT;
    Cursor c;
    int i;

    if (!cosim_allowed(inst, function, ANY_STATE) || !valid_snapshot(inst, function, state)) {
        return COSIM_ERROR;
    }
    if (buffer == NULL) {
        return cosim_log_error(inst, "%s: serializedState buffer is NULL", function);
    }
    if (size != serial_bytes()) {
        return cosim_log_error(inst, "%s: size = %zu but the serialized state takes %zu bytes",
                               function, size, serial_bytes());
    }
    c.out = buffer;
    c.in = NULL;
    c.pos = 0;
    put(&c, SERIAL_MAGIC, 4);
    put(&c, &format, sizeof format);
    put_u64(&c, token_hash());
    put_i32(&c, model_n_params);
    put_i32(&c, model_n_inputs);
    put_i32(&c, model_n_states);
    put_i32(&c, model_n_switches);
    put_i32(&c, s->state);
    put_i32(&c, s->stop_time_defined);
    put(&c, &s->time, sizeof(double));
    put(&c, &s->start_time, sizeof(double));
    put(&c, &s->stop_time, sizeof(double));
    put(&c, &s->rtol, sizeof(double));
    put(&c, &s->next_sample, sizeof(double));
    put(&c, &s->next_time_event, sizeof(double));
    put(&c, &s->step_proposal, sizeof(double));
    for (i = 0; i < 4; i++) {
        put_u64(&c, (uint64_t)s->counters[i]);
    }
    put(&c, s->p, sizeof(double) * (size_t)model_n_params);
    put(&c, s->u_set, sizeof(double) * (size_t)model_n_inputs);
    put(&c, s->u, sizeof(double) * (size_t)model_n_inputs);
    put(&c, s->x, sizeof(double) * (size_t)model_n_states);
    put(&c, s->pm, sizeof(double) * (size_t)PM_DOUBLES);
    for (i = 0; i < model_n_switches; i++) {
        put_i32(&c, s->mode[i]);
    }
    return COSIM_OK;
}

CosimStatus cosim_deserialize(CosimInstance *inst, const char *function,
                              const unsigned char buffer[], size_t size, void **state)
{
    CosimSnapshot *s;
    char magic[4];
    uint32_t format;
    Cursor c;
    int i;
    int allocated = 0;
    int st;

    if (!cosim_allowed(inst, function, ANY_STATE)) {
        return COSIM_ERROR;
    }
    if (buffer == NULL || state == NULL) {
        return cosim_log_error(inst, "%s: serializedState or FMUState pointer is NULL",
                               function);
    }
    if (size != serial_bytes()) {
        return cosim_log_error(inst, "%s: size = %zu but a serialized state of this model "
                               "takes %zu bytes", function, size, serial_bytes());
    }
    c.out = NULL;
    c.in = buffer;
    c.pos = 0;
    get(&c, magic, 4);
    get(&c, &format, sizeof format);
    if (memcmp(magic, SERIAL_MAGIC, 4) != 0 || format != SERIAL_FORMAT) {
        return cosim_log_error(inst, "%s: not a serialized state of this runtime (format %u)",
                               function, (unsigned int)format);
    }
    if (get_u64(&c) != token_hash()) {
        return cosim_log_error(inst, "%s: the serialized state belongs to another model",
                               function);
    }
    if (get_i32(&c) != model_n_params || get_i32(&c) != model_n_inputs
        || get_i32(&c) != model_n_states || get_i32(&c) != model_n_switches) {
        return cosim_log_error(inst, "%s: the serialized state has other dimensions",
                               function);
    }
    st = get_i32(&c);
    if (!(st & ANY_STATE) || (st & (st - 1)) != 0) {
        return cosim_log_error(inst, "%s: corrupt serialized state (state %d)", function, st);
    }
    s = (CosimSnapshot *)*state;
    if (s != NULL && !valid_snapshot(inst, function, s)) {
        return COSIM_ERROR;
    }
    if (s == NULL) {
        s = new_snapshot(inst);
        if (s == NULL) {
            return cosim_log_error(inst, "%s: out of memory", function);
        }
        allocated = 1;
    }
    s->state = st;
    s->stop_time_defined = get_i32(&c);
    get(&c, &s->time, sizeof(double));
    get(&c, &s->start_time, sizeof(double));
    get(&c, &s->stop_time, sizeof(double));
    get(&c, &s->rtol, sizeof(double));
    get(&c, &s->next_sample, sizeof(double));
    get(&c, &s->next_time_event, sizeof(double));
    get(&c, &s->step_proposal, sizeof(double));
    for (i = 0; i < 4; i++) {
        s->counters[i] = (unsigned long)get_u64(&c);
    }
    get(&c, s->p, sizeof(double) * (size_t)model_n_params);
    get(&c, s->u_set, sizeof(double) * (size_t)model_n_inputs);
    get(&c, s->u, sizeof(double) * (size_t)model_n_inputs);
    get(&c, s->x, sizeof(double) * (size_t)model_n_states);
    get(&c, s->pm, sizeof(double) * (size_t)PM_DOUBLES);
    for (i = 0; i < model_n_switches; i++) {
        s->mode[i] = get_i32(&c);
        if (s->mode[i] < 0 || s->mode[i] >= model_switch_n_modes[i]) {
            if (allocated) {
                inst->release(s);
            }
            return cosim_log_error(inst, "%s: corrupt serialized state (mode of %s = %d)",
                                   function, model_switch_names[i], s->mode[i]);
        }
    }
    *state = s;
    return COSIM_OK;
}

