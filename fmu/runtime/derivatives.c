/*
 * derivatives.c -- directional derivatives. See instance.h and model.h.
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

/* ==================================================================================== */
/* directional derivatives                                                              */
/* ==================================================================================== */

CosimStatus cosim_directional_derivative(CosimInstance *inst, const char *function,
                                         const unsigned int unknowns[], size_t n_unknowns,
                                         const unsigned int knowns[], size_t n_knowns,
                                         const double seed[], double sensitivity[])
{
    const int nx = model_n_states;
    const int nu = model_n_inputs;
    size_t i;
    size_t j;
    int rc;

    if (!cosim_allowed(inst, function, AFTER_INSTANTIATION)) {
        return COSIM_ERROR;
    }
    if (cosim_null_array(inst, function, "unknowns[]", unknowns, n_unknowns)
        || cosim_null_array(inst, function, "knowns[]", knowns, n_knowns)
        || cosim_null_array(inst, function, "seed[]", seed, n_knowns)
        || cosim_null_array(inst, function, "sensitivity[]", sensitivity, n_unknowns)) {
        return COSIM_ERROR;
    }
    for (i = 0; i < n_unknowns; i++) {
        const ModelVariable *v = cosim_lookup(inst, function, unknowns[i], MODEL_TYPE_REAL);
        if (v == NULL) {
            return COSIM_ERROR;
        }
        if (v->role != MODEL_ROLE_DERIVATIVE && v->role != MODEL_ROLE_OUTPUT
            && v->role != MODEL_ROLE_STATE) {
            return cosim_log_error(inst, "%s: unknown '%s' is a %s; directional derivatives "
                                   "are provided for outputs, state derivatives and states",
                                   function, v->name, cosim_role_name(v->role));
        }
    }
    for (j = 0; j < n_knowns; j++) {
        const ModelVariable *v = cosim_lookup(inst, function, knowns[j], MODEL_TYPE_REAL);
        if (v == NULL) {
            return COSIM_ERROR;
        }
        if (v->role != MODEL_ROLE_STATE && v->role != MODEL_ROLE_INPUT) {
            return cosim_log_error(inst, "%s: known '%s' is a %s; directional derivatives are "
                                   "provided with respect to states and inputs", function,
                                   v->name, cosim_role_name(v->role));
        }
    }
    cosim_prepare_initial_values(inst);
    rc = model_jacobian(inst->p, inst->u, inst->mode, inst->time, inst->x, inst->jac_fx,
                        inst->jac_fu, inst->jac_yx, inst->jac_yu);
    if (rc != 0) {
        cosim_log_error(inst, "%s: model_jacobian failed (code %d) at t = %.17g", function, rc,
                        inst->time);
        return cosim_fail(inst);
    }
    for (i = 0; i < n_unknowns; i++) {
        const ModelVariable *v = cosim_find_variable(unknowns[i]);
        double sum = 0.0;
        for (j = 0; j < n_knowns; j++) {
            const ModelVariable *k = cosim_find_variable(knowns[j]);
            double d = 0.0;
            if (v->role == MODEL_ROLE_STATE) {
                d = (k->role == MODEL_ROLE_STATE && k->index == v->index) ? 1.0 : 0.0;
            } else if (v->role == MODEL_ROLE_DERIVATIVE) {
                d = k->role == MODEL_ROLE_STATE ? inst->jac_fx[v->index * nx + k->index]
                                                : inst->jac_fu[v->index * nu + k->index];
            } else {
                d = k->role == MODEL_ROLE_STATE ? inst->jac_yx[v->index * nx + k->index]
                                                : inst->jac_yu[v->index * nu + k->index];
            }
            sum += d * seed[j];
        }
        sensitivity[i] = sum;
    }
    return COSIM_OK;
}

