/*
 * cosimulation.c -- the Co-Simulation step: exact propagation (exact.h) or integration
 * (solver.h) between events, event location, FMI 3.0 Event Mode within steps.
 * See instance.h and model.h.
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
/* Co-Simulation: exact propagation or integration between events                      */
/* ==================================================================================== */

static double min_crossed(const CosimInstance *inst, const double *z)
{
    double m = INFINITY;
    int j;

    for (j = 0; j < model_n_indicators; j++) {
        if (inst->crossed[j] && z[j] < m) {
            m = z[j];
        }
    }
    return m;
}

/* Initial step size guess from the scaled state and derivative (Hairer et al.). */
static double initial_step(CosimInstance *inst, double span)
{
    double d0 = 0.0;
    double d1 = 0.0;
    double h;
    int i;

    for (i = 0; i < model_n_states; i++) {
        double scale = inst->atol[i] + inst->rtol * fabs(inst->x[i]);
        d0 += (inst->x[i] / scale) * (inst->x[i] / scale);
        d1 += (inst->rk.k[0][i] / scale) * (inst->rk.k[0][i] / scale);
    }
    if (model_n_states > 0) {
        d0 = sqrt(d0 / model_n_states);
        d1 = sqrt(d1 / model_n_states);
    }
    if (d0 < 1e-5 || d1 < 1e-5) {
        h = 1e-6 * span;
        if (d1 >= 1e-5) {
            h = 0.01 / d1;
        }
    } else {
        h = 0.01 * d0 / d1;
    }
    if (!(h > 0.0) || h > span) {
        h = span;
    }
    return h;
}

/* One trial step of size h from (t, inst->x) into x_trial / x_error: Dormand-Prince, or
 * for stiff models Rosenbrock-W with the Jacobian in jac_fx; k[0] holds f(t, x). */
static int trial_step(CosimInstance *inst, double t, double h)
{
    if (model_stiff) {
        return cosim_ros_step(cosim_rhs, inst, &inst->ros, t, inst->x, inst->rk.k[0], inst->jac_fx,
                              h, inst->x_trial, inst->x_error);
    }
    return cosim_rk_step(cosim_rhs, inst, &inst->rk, t, inst->x, h, inst->x_trial, inst->x_error);
}

static double step_factor(double err, double min_factor, double max_factor)
{
    return model_stiff ? cosim_ros_step_factor(err, min_factor, max_factor)
                       : cosim_rk_step_factor(err, min_factor, max_factor);
}

/* Jacobian df/dx at (t, inst->x) into jac_fx for the stiff integrator. */
static CosimStatus stiff_jacobian(CosimInstance *inst, const char *function, double t)
{
    int rc;

    if (!model_stiff) {
        return COSIM_OK;
    }
    rc = model_jacobian(inst->p, inst->u, inst->mode, t, inst->x, inst->jac_fx, NULL, NULL,
                        NULL);
    if (rc != 0) {
        cosim_log_error(inst, "%s: model_jacobian failed (code %d) at t = %.17g", function, rc,
                        t);
        return cosim_fail(inst);
    }
    return COSIM_OK;
}

/* Locate the first zero of min(z_j, j crossed) in (0, h] after the step from (t, x).
 * Illinois (modified regula falsi) with a bisection safeguard; each trial point is a
 * fresh Dormand-Prince step of the trial size from (t, x), so the located state is
 * fifth-order accurate. On return inst->x_event holds the state at t + *s_event, on
 * the far (crossed) side of the zero. */
static CosimStatus locate_event(CosimInstance *inst, const char *function, double t, double h,
                                double *s_event)
{
    const int n = model_n_states;
    double a = 0.0;
    double b = h;
    double fa = min_crossed(inst, inst->z_start);
    double fb = min_crossed(inst, inst->z_end);
    double tol = fmax(1e-12 * h, 8.0 * DBL_EPSILON * fabs(t + h));
    double width_before = h;
    int side = 0;
    int iter;
    CosimStatus status;

    if (n > 0) {
        memcpy(inst->x_event, inst->x_trial, (size_t)n * sizeof(double));
    }
    for (iter = 0; iter < MAX_LOCATE_ITERATIONS && b - a > tol; iter++) {
        double s;
        double fs;
        int rc;

        if (fb - fa < 0.0) {
            s = b - fb * (b - a) / (fb - fa);
        } else {
            s = 0.5 * (a + b);
        }
        if (iter % 4 == 3) {
            /* Safeguard: if the last four trials did not halve the bracket, bisect. */
            if (b - a > 0.5 * width_before) {
                s = 0.5 * (a + b);
            }
            width_before = b - a;
        }
        if (s < a + 0.5 * tol) {
            s = a + 0.5 * tol;
        }
        if (s > b - 0.5 * tol) {
            s = b - 0.5 * tol;
        }
        rc = trial_step(inst, t, s);
        if (rc != 0) {
            cosim_log_error(inst, "%s: model_derivatives failed while locating an event near "
                            "t = %.17g", function, t + s);
            return cosim_fail(inst);
        }
        status = cosim_indicators_at(inst, function, t + s, inst->x_trial, inst->z_end);
        if (status != COSIM_OK) {
            return status;
        }
        fs = min_crossed(inst, inst->z_end);
        if (fs <= 0.0) {
            b = s;
            fb = fs;
            if (n > 0) {
                memcpy(inst->x_event, inst->x_trial, (size_t)n * sizeof(double));
            }
            if (side == -1) {
                fa *= 0.5;
            }
            side = -1;
        } else {
            a = s;
            fa = fs;
            if (side == 1) {
                fb *= 0.5;
            }
            side = 1;
        }
    }
    *s_event = b;
    return COSIM_OK;
}

static void swap_pointers(double **a, double **b)
{
    double *tmp = *a;
    *a = *b;
    *b = tmp;
}

/* Integrate from inst->time towards t_target; stops early at a located state event
 * (*state_event = 1, inst->time and inst->x at the event). */
static CosimStatus integrate(CosimInstance *inst, const char *function, double t_target,
                             int *state_event)
{
    const int n = model_n_states;
    const int nz = model_n_indicators;
    double t = inst->time;
    double h;
    unsigned long steps = 0;
    CosimStatus status;
    int j;

    *state_event = 0;
    if (!(t_target > t)) {
        return COSIM_OK;
    }
    if (inst->exact != NULL) {
        int rc = cosim_exact_advance(inst, inst->exact, function, t_target, state_event);
        if (rc < 0) {
            return cosim_fail(inst);
        }
        if (rc == 0) {
            return COSIM_OK;
        }
    }
    status = cosim_derivatives_at(inst, function, t, inst->x, inst->rk.k[0]);
    if (status != COSIM_OK) {
        return status;
    }
    status = cosim_indicators_at(inst, function, t, inst->x, inst->z_start);
    if (status != COSIM_OK) {
        return status;
    }
    h = inst->step_proposal;
    if (!(h > 0.0)) {
        h = initial_step(inst, t_target - t);
    }
    status = stiff_jacobian(inst, function, t);
    if (status != COSIM_OK) {
        return status;
    }

    while (t < t_target) {
        double remaining = t_target - t;
        double h_try = h;
        double t_new;
        double err;
        int last = 0;
        int n_crossed = 0;
        int rc;

        if (++steps > MAX_STEPS_PER_CALL) {
            cosim_log_error(inst, "%s: more than %lu integrator steps in one call at t = %.17g",
                            function, MAX_STEPS_PER_CALL, t);
            return cosim_fail(inst);
        }
        if (h_try >= remaining) {
            h_try = remaining;
            last = 1;
        }
        rc = trial_step(inst, t, h_try);
        if (rc != 0) {
            err = INFINITY; /* treat as a rejected step: retry smaller */
        } else {
            err = cosim_rk_error_norm(n, inst->x, inst->x_trial, inst->x_error, inst->rtol,
                                      inst->atol);
        }
        if (!(err <= 1.0)) {
            inst->n_rejected++;
            h = h_try * step_factor(err, 0.2, 1.0);
            if (!(h > 16.0 * DBL_EPSILON * fmax(fabs(t), 1e-300))) {
                cosim_log_error(inst, "%s: step size underflow at t = %.17g (non-finite or "
                                "too stiff derivatives?)", function, t);
                return cosim_fail(inst);
            }
            continue;
        }
        t_new = last ? t_target : t + h_try;
        status = cosim_indicators_at(inst, function, t_new, inst->x_trial, inst->z_end);
        if (status != COSIM_OK) {
            return status;
        }
        for (j = 0; j < nz; j++) {
            inst->crossed[j] = inst->z_start[j] > 0.0 && inst->z_end[j] <= 0.0;
            n_crossed += inst->crossed[j];
        }
        inst->n_steps++;
        if (n_crossed > 0) {
            double s_event = h_try;
            status = locate_event(inst, function, t, h_try, &s_event);
            if (status != COSIM_OK) {
                return status;
            }
            inst->time = (s_event >= h_try) ? t_new : t + s_event;
            if (n > 0) {
                memcpy(inst->x, inst->x_event, (size_t)n * sizeof(double));
            }
            inst->step_proposal = h_try * step_factor(err, 0.2, 5.0);
            *state_event = 1;
            return COSIM_OK;
        }
        t = t_new;
        if (n > 0) {
            memcpy(inst->x, inst->x_trial, (size_t)n * sizeof(double));
        }
        if (model_stiff) {
            /* f(t_new, x_new) from the last stage. The Jacobian of the start of this
             * call is kept: the modes are fixed here, a W-method keeps its order with
             * any matrix, and the stiff (electrical) part is affine. */
            if (n > 0) {
                memcpy(inst->rk.k[0], inst->ros.f2, (size_t)n * sizeof(double));
            }
        } else {
            swap_pointers(&inst->rk.k[0], &inst->rk.k[6]); /* first same as last */
        }
        if (nz > 0) {
            memcpy(inst->z_start, inst->z_end, (size_t)nz * sizeof(double));
        }
        {
            double h_next = h_try * step_factor(err, 0.2, 5.0);
            if (last && h_next < h) {
                h_next = h; /* a step clipped to the target does not shrink the proposal */
            }
            h = h_next;
        }
    }
    inst->time = t_target;
    inst->step_proposal = h;
    return COSIM_OK;
}

void cosim_configure_event_mode(CosimInstance *inst, int event_mode_used,
                                int early_return_allowed)
{
    if (inst == NULL) {
        return;
    }
    inst->event_mode_used = event_mode_used ? 1 : 0;
    inst->early_return_allowed = early_return_allowed ? 1 : 0;
}

CosimStatus cosim_enter_step_mode(CosimInstance *inst, const char *function)
{
    if (!cosim_is_fmi3_cs(inst)) {
        return cosim_log_error(inst, "%s is a Co-Simulation function but this instance is "
                               "Model Exchange", function);
    }
    if (!cosim_cs_event_mode(inst, function) || !cosim_allowed(inst, function, COSIM_STATE_EVENT)) {
        return COSIM_ERROR;
    }
    inst->state = COSIM_STATE_STEP;
    return COSIM_OK;
}

CosimStatus cosim_do_step(CosimInstance *inst, const char *function,
                          double current_communication_point, double communication_step_size)
{
    return cosim_do_step_events(inst, function, current_communication_point,
                                communication_step_size, NULL, NULL);
}

/*
 * Event handling with FMI 3.0 Event Mode (inst->event_mode_used), following FMI 3.0
 * section 4.2 (Co-Simulation state machine: fmi3DoStep with eventHandlingNeeded,
 * earlyReturn and lastSuccessfulTime in Step Mode; Event Mode entered with
 * fmi3EnterEventMode, left with fmi3EnterStepMode) and the FMI Implementers' Guide,
 * section "Event-Handling in Co-Simulation":
 *   - early return allowed: stop at the first event (located exactly as without Event
 *     Mode), leave it unhandled, report eventHandlingNeeded and earlyReturn with
 *     lastSuccessfulTime = event time;
 *   - early return not allowed: the FMU must still reach the end of the communication
 *     step, so events strictly inside it are handled internally (the importer cannot
 *     act at their instant anyway) and reported through eventHandlingNeeded; an event
 *     at the step end is left for the Event Mode that follows.
 * Without Event Mode every event is handled here, as in FMI 2.0.
 */
CosimStatus cosim_do_step_events(CosimInstance *inst, const char *function,
                                 double current_communication_point,
                                 double communication_step_size, int *event_handling_needed,
                                 int *early_return)
{
    const int event_mode = inst != NULL && inst->event_mode_used;
    const int stop_at_events = event_mode && inst->early_return_allowed;
    int met_event = 0;
    double t_end;
    unsigned long events = 0;
    CosimStatus status;

    if (event_handling_needed != NULL) {
        *event_handling_needed = 0;
    }
    if (early_return != NULL) {
        *early_return = 0;
    }

    if (!cosim_allowed(inst, function, COSIM_STATE_STEP)
        || !cosim_require_interface(inst, function, COSIM_CO_SIMULATION)) {
        return COSIM_ERROR;
    }
    if (!isfinite(current_communication_point) || !isfinite(communication_step_size)
        || communication_step_size < 0.0) {
        return cosim_log_error(inst, "%s: currentCommunicationPoint = %g and "
                               "communicationStepSize = %g must be finite, the step size >= 0",
                               function, current_communication_point, communication_step_size);
    }
    if (fabs(current_communication_point - inst->time)
        > 1e3 * cosim_time_tolerance(inst->time)) {
        return cosim_log_error(inst, "%s: currentCommunicationPoint = %.17g but the FMU is at "
                               "t = %.17g (use fmi*SetFMUState to go back)", function,
                               current_communication_point, inst->time);
    }
    t_end = current_communication_point + communication_step_size;
    if (inst->stop_time_defined
        && t_end > inst->stop_time + cosim_time_tolerance(inst->stop_time)) {
        return cosim_log_error(inst, "%s: step to t = %.17g goes beyond the stop time %.17g",
                               function, t_end, inst->stop_time);
    }

    /* Inputs set since the last step may have moved guards across zero (e.g. a shaft
     * speed input changing sign): settle the modes before integrating. */
    status = cosim_settle_modes(inst, function, 0);
    if (status != COSIM_OK) {
        return status;
    }
    if (inst->parameters_changed) {
        cosim_refresh_event_times(inst); /* a tunable parameter (e.g. the PWM period) changed */
        inst->parameters_changed = 0;
    }
    while (inst->time < t_end) {
        double t_event = cosim_next_event_time(inst);
        double target = t_event < t_end ? t_event : t_end;
        int state_event = 0;

        if (++events > MAX_EVENTS_PER_CALL) {
            cosim_log_error(inst, "%s: more than %lu events in one step at t = %.17g", function,
                            MAX_EVENTS_PER_CALL, inst->time);
            return cosim_fail(inst);
        }
        if (t_event <= inst->time + cosim_time_tolerance(inst->time)) {
            /* Due at the start of the step (an event left pending without a following
             * Event Mode is handled here, so nothing is lost), or after another event. */
            inst->n_time_events++;
            status = cosim_handle_event(inst, function);
            if (status != COSIM_OK) {
                return status;
            }
            met_event |= event_mode;
            continue;
        }
        status = integrate(inst, function, target, &state_event);
        if (status != COSIM_OK) {
            return status;
        }
        if (state_event || target == t_event) {
            int at_end = inst->time >= t_end;
            if (state_event) {
                inst->n_state_events++;
                cosim_log_event(inst, "t = %.17g: state event", inst->time);
            } else {
                inst->n_time_events++;
            }
            if (event_mode && (stop_at_events || at_end)) {
                /* Left for Event Mode: fmi3UpdateDiscreteStates handles it. */
                if (event_handling_needed != NULL) {
                    *event_handling_needed = 1;
                }
                if (early_return != NULL) {
                    *early_return = !at_end;
                }
                if (at_end) {
                    inst->time = t_end;
                }
                cosim_log_event(inst, "t = %.17g: %s event, Event Mode needed", inst->time,
                                state_event ? "state" : "time");
                return COSIM_OK;
            }
            status = cosim_handle_event(inst, function);
            if (status != COSIM_OK) {
                return status;
            }
            met_event |= event_mode;
        }
    }
    inst->time = t_end;
    if (event_mode && cosim_next_event_time(inst) <= t_end + cosim_time_tolerance(t_end)) {
        met_event = 1; /* due at the step end (e.g. just after a clipped target) */
    }
    if (event_handling_needed != NULL) {
        *event_handling_needed = met_event;
    }
    return COSIM_OK;
}

