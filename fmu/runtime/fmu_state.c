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

/* The scalars of the FMU state, in snapshot and serialization order: doubles and counters
 * as offsets in CosimInstance. */
enum { N_SCALARS = 7, N_COUNTERS = 4, N_ARRAYS = 5 };
static const size_t SCALAR_FIELDS[N_SCALARS] = {
    offsetof(CosimInstance, time),        offsetof(CosimInstance, start_time),
    offsetof(CosimInstance, stop_time),   offsetof(CosimInstance, rtol),
    offsetof(CosimInstance, next_sample), offsetof(CosimInstance, next_time_event),
    offsetof(CosimInstance, step_proposal),
};
static const size_t COUNTER_FIELDS[N_COUNTERS] = {
    offsetof(CosimInstance, n_steps),
    offsetof(CosimInstance, n_rejected),
    offsetof(CosimInstance, n_time_events),
    offsetof(CosimInstance, n_state_events),
};

typedef struct {
    unsigned int magic;
    int state;
    int stop_time_defined;
    double scalars[N_SCALARS];
    unsigned long counters[N_COUNTERS];
    double *doubles; /* the arrays of state_arrays, one after the other */
    int *mode;
} CosimSnapshot;

/* The double arrays of the FMU state, in snapshot and serialization order. */
typedef struct {
    double *data;
    size_t n;
} StateArray;

static void state_arrays(const CosimInstance *inst, StateArray arrays[N_ARRAYS])
{
    arrays[0].data = inst->p;
    arrays[0].n = (size_t)model_n_params;
    arrays[1].data = inst->u_set;
    arrays[1].n = (size_t)model_n_inputs;
    arrays[2].data = inst->u;
    arrays[2].n = (size_t)model_n_inputs;
    arrays[3].data = inst->x;
    arrays[3].n = (size_t)model_n_states;
    arrays[4].data = inst->pm;
    arrays[4].n = (size_t)PM_DOUBLES;
}

static size_t n_state_doubles(void)
{
    return (size_t)(model_n_params + 2 * model_n_inputs + model_n_states) + (size_t)PM_DOUBLES;
}

/* ==================================================================================== */
/* FMU state                                                                            */
/* ==================================================================================== */

static size_t snapshot_bytes(void)
{
    return sizeof(CosimSnapshot) + sizeof(double) * n_state_doubles()
           + sizeof(int) * (size_t)(model_n_switches + 1);
}

static CosimSnapshot *new_snapshot(CosimInstance *inst)
{
    unsigned char *block = (unsigned char *)inst->allocate(1, snapshot_bytes());
    CosimSnapshot *s = (CosimSnapshot *)block;

    if (block == NULL) {
        return NULL;
    }
    s->magic = SNAPSHOT_MAGIC;
    s->doubles = (double *)(block + sizeof(CosimSnapshot));
    s->mode = (int *)(s->doubles + n_state_doubles());
    return s;
}

/* Copies n bytes between the snapshot side and the instance side of one field. */
static void transfer(int to_snapshot, void *snapshot_side, void *instance_side, size_t n)
{
    memcpy(to_snapshot ? snapshot_side : instance_side,
           to_snapshot ? instance_side : snapshot_side, n);
}

/* The one copy between an instance and a snapshot, in either direction. */
static void copy_state(int to_snapshot, CosimSnapshot *s, CosimInstance *inst)
{
    unsigned char *base = (unsigned char *)inst;
    StateArray arrays[N_ARRAYS];
    double *d = s->doubles;
    int k;

    for (k = 0; k < N_SCALARS; k++) {
        transfer(to_snapshot, &s->scalars[k], base + SCALAR_FIELDS[k], sizeof(double));
    }
    for (k = 0; k < N_COUNTERS; k++) {
        transfer(to_snapshot, &s->counters[k], base + COUNTER_FIELDS[k], sizeof(unsigned long));
    }
    state_arrays(inst, arrays);
    for (k = 0; k < N_ARRAYS; d += arrays[k].n, k++) {
        transfer(to_snapshot, d, arrays[k].data, sizeof(double) * arrays[k].n);
    }
    transfer(to_snapshot, s->mode, inst->mode, sizeof(int) * (size_t)model_n_switches);
    transfer(to_snapshot, &s->stop_time_defined, &inst->stop_time_defined, sizeof(int));
    if (to_snapshot) {
        s->state = (int)inst->state;
    } else {
        inst->state = (CosimState)s->state;
    }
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
    copy_state(1, s, inst);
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
    copy_state(0, (CosimSnapshot *)s, inst);
    cosim_set_absolute_tolerances(inst);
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

/* A position in a serialized state; it writes (out) or reads (in), so that one routine
 * serves both directions. */
typedef struct {
    unsigned char *out;
    const unsigned char *in;
    size_t pos;
} Cursor;

static void move_bytes(Cursor *c, void *data, size_t n)
{
    if (c->out != NULL) {
        memcpy(c->out + c->pos, data, n);
    } else {
        memcpy(data, c->in + c->pos, n);
    }
    c->pos += n;
}

static void move_i32(Cursor *c, int *value)
{
    int32_t v = (int32_t)*value;
    move_bytes(c, &v, sizeof v);
    *value = (int)v;
}

static void move_u64(Cursor *c, unsigned long *value)
{
    uint64_t v = (uint64_t)*value;
    move_bytes(c, &v, sizeof v);
    *value = (unsigned long)v;
}

/* The sizes of this model, which a serialized state must have. */
static void model_dims(int dims[4])
{
    dims[0] = model_n_params;
    dims[1] = model_n_inputs;
    dims[2] = model_n_states;
    dims[3] = model_n_switches;
}

/* The header: format, model (token hash) and dimensions. */
static void write_header(Cursor *c)
{
    char magic[4];
    uint32_t format = SERIAL_FORMAT;
    uint64_t hash = token_hash();
    int dims[4];
    int k;

    model_dims(dims);
    memcpy(magic, SERIAL_MAGIC, 4);
    move_bytes(c, magic, 4);
    move_bytes(c, &format, sizeof format);
    move_bytes(c, &hash, sizeof hash);
    for (k = 0; k < 4; k++) {
        move_i32(c, &dims[k]);
    }
}

/* The snapshot after the header, in either direction. */
static void move_snapshot(Cursor *c, CosimSnapshot *s)
{
    int k;

    move_i32(c, &s->state);
    move_i32(c, &s->stop_time_defined);
    move_bytes(c, s->scalars, sizeof s->scalars);
    for (k = 0; k < N_COUNTERS; k++) {
        move_u64(c, &s->counters[k]);
    }
    move_bytes(c, s->doubles, sizeof(double) * n_state_doubles());
    for (k = 0; k < model_n_switches; k++) {
        move_i32(c, &s->mode[k]);
    }
}

static size_t serial_bytes(void)
{
    return 4 + sizeof(uint32_t) + sizeof(uint64_t) + 6 * sizeof(int32_t)
           + sizeof(double) * (N_SCALARS + n_state_doubles()) + N_COUNTERS * sizeof(uint64_t)
           + sizeof(int32_t) * (size_t)model_n_switches;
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
    Cursor c = {NULL, NULL, 0};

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
    write_header(&c);
    /* writing, move_snapshot only reads the snapshot */
    move_snapshot(&c, (CosimSnapshot *)state);
    return COSIM_OK;
}

/* Checks the header of `buffer` against this model (0 and logged if it does not match);
 * *body is then the first byte after it. */
static int check_header(CosimInstance *inst, const char *function, const unsigned char *buffer,
                        size_t *body)
{
    Cursor c = {NULL, NULL, 0};
    char magic[4];
    uint32_t format;
    uint64_t hash;
    int dims[4];
    int k;

    c.in = buffer;
    move_bytes(&c, magic, 4);
    move_bytes(&c, &format, sizeof format);
    if (memcmp(magic, SERIAL_MAGIC, 4) != 0 || format != SERIAL_FORMAT) {
        cosim_log_error(inst, "%s: not a serialized state of this runtime (format %u)",
                        function, (unsigned int)format);
        return 0;
    }
    move_bytes(&c, &hash, sizeof hash);
    if (hash != token_hash()) {
        cosim_log_error(inst, "%s: the serialized state belongs to another model", function);
        return 0;
    }
    model_dims(dims);
    for (k = 0; k < 4; k++) {
        int n = 0;
        move_i32(&c, &n);
        if (n != dims[k]) {
            cosim_log_error(inst, "%s: the serialized state has other dimensions", function);
            return 0;
        }
    }
    *body = c.pos;
    return 1;
}

/* Checks a read snapshot: one state of the state machine, every mode in range. */
static int check_snapshot(CosimInstance *inst, const char *function, const CosimSnapshot *s)
{
    int i;

    if (!(s->state & ANY_STATE) || (s->state & (s->state - 1)) != 0) {
        cosim_log_error(inst, "%s: corrupt serialized state (state %d)", function, s->state);
        return 0;
    }
    for (i = 0; i < model_n_switches; i++) {
        if (s->mode[i] < 0 || s->mode[i] >= model_switch_n_modes[i]) {
            cosim_log_error(inst, "%s: corrupt serialized state (mode of %s = %d)", function,
                            model_switch_names[i], s->mode[i]);
            return 0;
        }
    }
    return 1;
}

CosimStatus cosim_deserialize(CosimInstance *inst, const char *function,
                              const unsigned char buffer[], size_t size, void **state)
{
    Cursor c = {NULL, NULL, 0};
    size_t body = 0;
    CosimSnapshot *read;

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
    if (!check_header(inst, function, buffer, &body)
        || (*state != NULL && !valid_snapshot(inst, function, *state))) {
        return COSIM_ERROR;
    }
    /* Read into a fresh snapshot first: an existing one is overwritten only by a valid state. */
    read = new_snapshot(inst);
    if (read == NULL) {
        return cosim_log_error(inst, "%s: out of memory", function);
    }
    c.in = buffer;
    c.pos = body;
    move_snapshot(&c, read);
    if (!check_snapshot(inst, function, read)) {
        inst->release(read);
        return COSIM_ERROR;
    }
    if (*state == NULL) {
        *state = read;
        return COSIM_OK;
    }
    c.pos = body;
    move_snapshot(&c, (CosimSnapshot *)*state);
    inst->release(read);
    return COSIM_OK;
}
