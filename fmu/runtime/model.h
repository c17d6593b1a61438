/*
 * model.h -- the contract between a generated switched model and the FMU runtime.
 *
 * The runtime (instance.c, solver.c, fmi2Functions.c, fmi3Functions.c) is model
 * independent. Everything it knows about a model comes through the symbols declared
 * here, which one generated C file (see cosim.fmu.generate) defines.
 *
 * The model
 * ---------
 * A piecewise-affine switched system with a discrete configuration:
 *
 *     dx/dt = f(p, u, mode, t, x)       continuous states x[n_states]
 *     y     = h(p, u, mode, t, x)       outputs y[n_outputs]
 *
 * p[n_params] are parameters (fixed after initialization), u[n_inputs] inputs and
 * mode[n_switches] the discrete configuration: one integer per switch, 0 <= mode[k] <
 * model_switch_n_modes[k]. f and h are smooth while the modes are constant; the modes
 * change only at events. The states are continuous across events, with one exception:
 * model_update_modes() may set a state to the value a new mode pins it to (a shaft
 * caught by Coulomb friction is set exactly to rest, removing the event location's
 * overshoot of the hysteresis band). No other impulsive re-initialization. The runtime
 * reports FMI valuesOfContinuousStatesChanged after such a reset and after every mode
 * change or latched input change, where f jumps and an importer's integrator must
 * restart.
 *
 * Two kinds of switches:
 *   - time-driven switches (PWM gates): their mode is a function of time, parameters
 *     and *held* inputs only. Their edges are time events, computed (never searched)
 *     by model_next_time_event().
 *   - state-driven switches (diodes, clamps): they commute when a transition guard
 *     changes sign. Transition j leaves mode `source` of switch `switch` for mode
 *     `target` when its guard g_j (a continuous function of p, u, mode, t, x) becomes
 *     negative; while the switch is in another mode the transition is inactive.
 *
 * Held (sampled) inputs. An input with model_input_sampled[i] != 0 is a command
 * register: the runtime copies the value set by the importer into the vector `u` passed
 * to the model functions only at sample instants (model_next_sample_time(), e.g. every
 * PWM period start) and at initialization. Other inputs pass through at once. The `u`
 * argument of every function below is this effective input vector.
 *
 * Event indicators and hysteresis. model_event_indicators() returns the raw guards g_j
 * (the value 1.0 for inactive transitions). The runtime applies a hysteresis h_j =
 * cosim_hysteresis_relative * model_indicator_nominals[j]: it reports z_j = g_j + h_j to the
 * importer (FMI event indicators) and to its own event locator, so that an integrator
 * stops where g_j = -h_j, and it asks model_update_modes() to fire a transition when
 * g_j < -band[j] with band[j] = h_j / 2. Firing therefore happens robustly on either
 * side of a located crossing, and after a switch all active guards satisfy
 * g >= -h/2, i.e. z >= h/2 > 0: no immediate re-triggering.
 *
 * Time. A time event returned by model_next_time_event() or model_next_sample_time()
 * is the first one *strictly later* than t + cosim_time_tolerance(t); time-driven
 * modes are evaluated as right limits (the mode just after t). An event closer than
 * cosim_time_tolerance(t) to the current time is due now.
 *
 * Return values. Functions returning int return 0 on success and a nonzero value on
 * failure (the runtime then reports fmi2Error/fmi3Error). model_update_modes() returns
 * the number of mode changes (>= 0), or -1 when the modes did not settle within
 * `max_passes` passes (chattering), -2 on an invalid mode, -3 if the indicators failed.
 *
 * Arrays. Matrices are row major: dfdx[i * model_n_states + j] = d f_i / d x_j,
 * dfdu[i * model_n_inputs + j], dydx[i * model_n_states + j], dydu[i * model_n_inputs
 * + j]. Every pointer argument of model_jacobian() may be NULL (that block is then
 * skipped). Tables whose natural length is zero have one unused dummy element (C99 has
 * no zero-length arrays); their length constant is what counts.
 *
 * Variables. model_variables[] lists every variable the FMU exposes, ordered by value
 * reference (value reference k is entry k). Its `role` and `index` locate the value:
 * role MODEL_ROLE_PARAMETER, index i -> p[i]; INPUT -> u (as set by the importer);
 * STATE -> x; DERIVATIVE -> dx; OUTPUT -> y; INDICATOR -> z (reported, with hysteresis);
 * MODE -> mode (an Integer/Int32 variable); TIME -> the independent variable.
 *
 * Nothing in this contract holds mutable data: several instances can live in one
 * process, each with its own arrays owned by the runtime.
 *
 * Workspace. A model may ask for model_workspace_doubles (>= 0) doubles of per-instance
 * scratch memory. The runtime allocates them directly after p[n_params] in the same
 * block, so that the model finds them at (double *)(p + model_n_params). The model may
 * keep there only what is a function of p (e.g. cached per-configuration solutions of a
 * circuit, validated against a copy of p); it is never part of the FMU state.
 *
 * Stiffness. A model with model_stiff != 0 is integrated in Co-Simulation by a
 * linearly implicit (Rosenbrock-W) method that uses model_jacobian's dfdx; otherwise by
 * the explicit Dormand-Prince pair.
 *
 * Exact propagation. A model with model_exact != 0 declares that in every configuration
 * (modes and effective inputs fixed) f is affine in x and autonomous, except the ledger
 * states flagged in model_energy_states[], whose derivatives are quadratic forms of the
 * others and which nothing depends on; the event indicators are affine too. Its
 * Co-Simulation step then propagates in closed form between events (exact.h), with
 * model_jacobian's df/dx for A; a configuration found not to be so is integrated.
 *
 * Period means. The held inputs' sample instants (model_next_sample_time) are the PWM
 * period starts. For k < model_n_period_means the runtime records state
 * model_period_mean_state[k] (an integral, e.g. of a torque or a power) at every sample
 * instant and reports output model_period_mean_output[k] as its increment over the last
 * completed period divided by that period's length: a period mean that a communication
 * step equal to the PWM period does not strobe at one phase. Until the first period has
 * completed it is the mean since the start. The model's own value of that output is
 * ignored.
 *
 * Initialization. model_initialize() is called once when initialization mode is left,
 * after the inputs are latched and before the modes are settled; it may compute states
 * whose value follows from the others (e.g. the stored energy at the start, for an
 * energy ledger).
 */
#ifndef COSIM_MODEL_H
#define COSIM_MODEL_H

#include <stddef.h>

/* ---- metadata enums used in the variable table ------------------------------------ */

typedef enum {
    MODEL_ROLE_TIME,
    MODEL_ROLE_PARAMETER,
    MODEL_ROLE_INPUT,
    MODEL_ROLE_OUTPUT,
    MODEL_ROLE_STATE,
    MODEL_ROLE_DERIVATIVE,
    MODEL_ROLE_INDICATOR,
    MODEL_ROLE_MODE
} ModelRole;

typedef enum {
    MODEL_CAUSALITY_INDEPENDENT,
    MODEL_CAUSALITY_PARAMETER,
    MODEL_CAUSALITY_INPUT,
    MODEL_CAUSALITY_OUTPUT,
    MODEL_CAUSALITY_LOCAL
} ModelCausality;

typedef enum {
    MODEL_VARIABILITY_CONSTANT,
    MODEL_VARIABILITY_FIXED,
    MODEL_VARIABILITY_TUNABLE,
    MODEL_VARIABILITY_DISCRETE,
    MODEL_VARIABILITY_CONTINUOUS
} ModelVariability;

typedef enum {
    MODEL_TYPE_REAL,    /* fmi2Real / fmi3Float64 */
    MODEL_TYPE_INTEGER  /* fmi2Integer / fmi3Int32 */
} ModelType;

typedef struct {
    const char *name;             /* variable name as in modelDescription.xml */
    unsigned int value_reference; /* equals the position in model_variables[] */
    ModelRole role;
    int index;                    /* position in the array of its role */
    ModelCausality causality;
    ModelVariability variability;
    ModelType type;
    const char *unit;             /* "" when dimensionless/unspecified */
    const char *description;
    double start;                 /* start value; ignored for calculated variables */
} ModelVariable;

/* ---- sizes and tables (defined by the generated model file) ------------------------ */

extern const char model_identifier[];          /* FMI modelIdentifier */
extern const char model_instantiation_token[]; /* FMI 2.0 guid / FMI 3.0 instantiationToken */
extern const int model_provides_model_exchange; /* nonzero if the FMU declares ME */
extern const int model_provides_co_simulation;  /* nonzero if the FMU declares CS */

extern const int model_n_states;
extern const int model_n_outputs;
extern const int model_n_inputs;
extern const int model_n_params;
extern const int model_n_switches;
extern const int model_n_indicators; /* number of transitions = FMI event indicators */
extern const int model_n_variables;
extern const int model_workspace_doubles; /* per-instance scratch after p (see above) */
extern const int model_stiff;             /* nonzero: implicit Co-Simulation integrator */
extern const int model_exact;             /* nonzero: exact Co-Simulation propagation */

extern const ModelVariable model_variables[];
extern const double model_state_nominals[];     /* [n_states] */
extern const double model_indicator_nominals[]; /* [n_indicators], scale of each guard */
extern const int model_input_sampled[];         /* [n_inputs], nonzero: held input */
extern const int model_switch_n_modes[];        /* [n_switches], >= 2 */
extern const int model_switch_start[];          /* [n_switches], mode before initialization */
extern const char *const model_switch_names[];  /* [n_switches] */
extern const int model_switch_mode_offset[];     /* [n_switches], first entry in model_mode_names */
extern const char *const model_mode_names[];    /* mode m of switch k: [offset[k] + m] */
extern const char *const model_indicator_names[]; /* [n_indicators] */
/* Exact propagation (see "Exact propagation" above; unused when model_exact == 0). */
extern const int model_energy_states[];       /* [n_states], nonzero: a ledger state */
extern const int model_n_exact_fractions;
extern const double model_exact_fractions[];  /* guard sample points, fractions of a span */
extern const double model_exact_max_condition; /* largest cond(V) accepted */
/* Period means (see "Period means" above): output model_period_mean_output[k] is the
 * mean rate of state model_period_mean_state[k] over the last completed period. */
extern const int model_n_period_means;
extern const int model_period_mean_state[];
extern const int model_period_mean_output[];

/* ---- functions (defined by the generated model file) -------------------------------- */

/* dx[n_states] = f(p, u, mode, t, x). */
int model_derivatives(const double *p, const double *u, const int *mode, double t,
                      const double *x, double *dx);

/* y[n_outputs] = h(p, u, mode, t, x). */
int model_outputs(const double *p, const double *u, const int *mode, double t,
                  const double *x, double *y);

/* g[n_indicators]: raw transition guards (1.0 for transitions whose source mode is not
 * the current mode of their switch). Hysteresis is added by the runtime. */
int model_event_indicators(const double *p, const double *u, const int *mode, double t,
                           const double *x, double *g);

/* After an event at time t: set the time-driven modes to their right limits at t, then
 * fire every active transition with g_j < -band[j] (all guards of one pass are
 * evaluated before any mode changes), and repeat until a pass changes nothing. Returns
 * the total number of mode changes, -1 if `max_passes` passes did not settle
 * (chattering), -2 if a mode is out of range. It may change x only as described at the
 * top (a state pinned by the new mode). */
int model_update_modes(const double *p, const double *u, int *mode, double t,
                       double *x, const double *band, int max_passes);

/* Next PWM edge strictly later than t + cosim_time_tolerance(t), computed from the
 * parameters and held inputs; INFINITY (math.h) if there is none. */
double model_next_time_event(const double *p, const double *u, double t);

/* Next sample instant of the held inputs strictly later than t + tolerance; INFINITY
 * if the model has no held inputs. */
double model_next_sample_time(const double *p, double t);

/* Jacobians of f and h with respect to x and the effective inputs u at the current
 * modes (row major; any pointer may be NULL). Modes are held fixed: the derivatives are
 * those of the current configuration. */
int model_jacobian(const double *p, const double *u, const int *mode, double t,
                   const double *x, double *dfdx, double *dfdu, double *dydx,
                   double *dydu);

/* Computes states that follow from the others at the end of initialization (see above);
 * may change x, never p. */
int model_initialize(const double *p, const double *u, const int *mode, double t, double *x);

/* Ranges of the settable variables the runtime checks a value against before setting
 * it: model_n_ranges entries, each a value reference, its bounds, which of them are open
 * (bit 0 the lower, bit 1 the upper) and the accepted values as text. A variable without
 * an entry takes any finite value. */
extern const int model_n_ranges;
extern const int model_range_vr[];
extern const double model_range_lower[];
extern const double model_range_upper[];
extern const int model_range_open[];
extern const char *const model_range_text[];

/* ---- services the runtime provides to generated code (timing.c) -------------------- */

/* Relative hysteresis of the event indicators (see above). */
extern const double cosim_hysteresis_relative;

/* Time tolerance used for all time-event comparisons near time t [s]. */
double cosim_time_tolerance(double t);

/* Gate of a periodic pulse train: on while (t - phase) mod period lies in [on, off).
 * `on` and `off` are offsets within the period, clipped to [0, period] and off >= on.
 * Returns the right limit at t (0 or 1). */
int cosim_pwm_gate(double t, double period, double phase, double on, double off);

/* Next edge (switch-on or switch-off) of that pulse train strictly later than
 * t + cosim_time_tolerance(t); INFINITY if the gate never changes (never on, or always
 * on). */
double cosim_pwm_next_edge(double t, double period, double phase, double on, double off);

/* Next tick phase + k * period strictly later than t + cosim_time_tolerance(t). */
double cosim_clock_next(double t, double period, double phase);

#endif /* COSIM_MODEL_H */
