/*
 * exact.c -- exact propagation between events for the Co-Simulation step (see exact.h).
 */
#include "exact.h"

#include <math.h>
#include <stdint.h>
#include <string.h>

#include "linalg.h"
#include "modal.h"
#include "event.h"
#include "segment.h"
#include "model.h"

#define EXACT_CACHE 64
#define REL_CHECK 1e-7 /* affine / quadratic check of the model functions, relative */

typedef struct {
    int used;
    int exact; /* 0: no exact form (integrate instead) */
    int *mode;
    double *u;
    int m;        /* modal size: nr states + 1 */
    int nr, ni, nf, ne;
    int *r, *integ, *frozen, *energy;
    double *frozen_x;
    double *gY;     /* ng x m: indicator rows (hysteresis included) on Y */
    double *minteg; /* ni x m */
    la_cplx *lam, *V, *Vinv, *gV, *T; /* T: ne x m x m */
    la_cplx *inv_lam, *inv_pair;      /* 1 / lam_a, 1 / (lam_a + lam_b); 0 where 0 */
    double *lam_zero, *pair_zero;     /* where lam_a, lam_a + lam_b are 0 */
    double *Q2;                       /* ne x m x m: the ledger forms' Q + Q^T */
    int *live, nlive;                 /* guards that depend on a modal state */
    double *abs_gV;                   /* |gV_ja| (the reach bound of event.h) */
} Entry;

struct CosimExact {
    double *p_copy;
    int p_valid;
    int next;
    Entry entry[EXACT_CACHE];
    /* scratch */
    double *J, *Jp, *f0, *fp, *xp, *g0, *gp, *G, *H, *M;
    la_cplx *work, *w, *cv;
    double *Qy;                            /* ne x m x m: the ledger forms on Y */
    double psi[PA_PSI_ORDER * PA_PSI_ORDER]; /* the psi series (segment.h) */
    int *iwork;
    double *zk;   /* the open guards' start values (their coefficients: cv) */
    char *blocks; /* every array above and of the entries, carved from one allocation */
};

static int n_energy(void)
{
    int i;
    int ne = 0;

    for (i = 0; i < model_n_states; i++) {
        ne += model_energy_states[i] != 0;
    }
    return ne;
}

/* The next n items of `size` bytes at offset *off of base (16-byte aligned); with base
 * NULL only *off advances: a first pass sizes the block that a second one carves. */
static void *carve(char *base, size_t *off, int n, size_t size)
{
    void *at = base != NULL ? (void *)(base + *off) : NULL;

    *off += ((size_t)n * size + 15u) & ~(size_t)15u;
    return at;
}

/* The arrays of the cache and its entries in one block from base (NULL: its size). */
static size_t layout(CosimExact *c, char *base)
{
    const int n = model_n_states;
    const int m = n + 1;
    const int ng = model_n_indicators > 0 ? model_n_indicators : 1;
    const int ne = n_energy() > 0 ? n_energy() : 1;
    size_t off = 0;
    int k;

    c->p_copy = carve(base, &off, model_n_params + 1, sizeof(double));
    c->J = carve(base, &off, n * n + 1, sizeof(double));
    c->Jp = carve(base, &off, n * n + 1, sizeof(double));
    c->f0 = carve(base, &off, m, sizeof(double));
    c->fp = carve(base, &off, m > ng ? m : ng, sizeof(double));
    c->xp = carve(base, &off, m, sizeof(double));
    c->g0 = carve(base, &off, ng, sizeof(double));
    c->gp = carve(base, &off, ng, sizeof(double));
    c->G = carve(base, &off, ng * m, sizeof(double));
    c->H = carve(base, &off, ne * m * m, sizeof(double));
    c->M = carve(base, &off, m * m, sizeof(double));
    c->work = carve(base, &off, 4 * m * m + 5 * m, sizeof(la_cplx));
    c->w = carve(base, &off, m, sizeof(la_cplx));
    c->Qy = carve(base, &off, ne * m * m, sizeof(double));
    c->cv = carve(base, &off, ng * m, sizeof(la_cplx));
    c->iwork = carve(base, &off, m > ng ? m : ng, sizeof(int));
    c->zk = carve(base, &off, ng, sizeof(double));
    for (k = 0; k < EXACT_CACHE; k++) {
        Entry *en = &c->entry[k];
        en->mode = carve(base, &off, model_n_switches > 0 ? model_n_switches : 1, sizeof(int));
        en->u = carve(base, &off, model_n_inputs > 0 ? model_n_inputs : 1, sizeof(double));
        en->r = carve(base, &off, 4 * m, sizeof(int));
        en->integ = en->r + m;
        en->frozen = en->integ + m;
        en->energy = en->frozen + m;
        en->frozen_x = carve(base, &off, m, sizeof(double));
        en->gY = carve(base, &off, ng * m, sizeof(double));
        en->minteg = carve(base, &off, m * m, sizeof(double));
        en->lam = carve(base, &off, m, sizeof(la_cplx));
        en->V = carve(base, &off, m * m, sizeof(la_cplx));
        en->Vinv = carve(base, &off, m * m, sizeof(la_cplx));
        en->gV = carve(base, &off, ng * m, sizeof(la_cplx));
        en->T = carve(base, &off, ne * m * m, sizeof(la_cplx));
        en->inv_lam = carve(base, &off, m, sizeof(la_cplx));
        en->inv_pair = carve(base, &off, m * m, sizeof(la_cplx));
        en->live = carve(base, &off, ng, sizeof(int));
        en->abs_gV = carve(base, &off, ng * m, sizeof(double));
        en->Q2 = carve(base, &off, ne * m * m, sizeof(double));
        en->lam_zero = carve(base, &off, m, sizeof(double));
        en->pair_zero = carve(base, &off, m * m, sizeof(double));
        en->used = 0;
    }
    return off;
}

CosimExact *cosim_exact_new(CosimAllocate allocate)
{
    CosimExact *c = (CosimExact *)allocate(1, sizeof(CosimExact));

    if (c == NULL) {
        return NULL;
    }
    c->blocks = (char *)allocate(layout(c, NULL), 1);
    if (c->blocks == NULL) {
        return NULL;
    }
    layout(c, c->blocks);
    c->p_valid = 0;
    c->next = 0;
    pa_psi_series(c->psi, PA_PSI_ORDER);
    return c;
}

void cosim_exact_free(CosimExact *c, CosimRelease release)
{
    if (c != NULL) {
        release(c->blocks);
        release(c);
    }
}

/* Perturbation of state j for the affinity checks and difference columns. */
static double probe_step(const double *x, int j)
{
    return fmax(fmax(fabs(x[j]), fabs(model_state_nominals[j])), 1e-3);
}

static int indicators(CosimInstance *inst, double t, const double *x, double *z)
{
    int j;

    if (model_event_indicators(inst->p, inst->u, inst->mode, t, x, z) != 0) {
        return 1;
    }
    for (j = 0; j < model_n_indicators; j++) {
        z[j] += inst->hysteresis[j];
    }
    return 0;
}

/* Split the states into modal (r), integrator, frozen and energy sets from df/dx. */
static int classify(Entry *en, const double *J, const double *f0)
{
    const int n = model_n_states;
    int i;
    int j;

    en->nr = en->ni = en->nf = en->ne = 0;
    for (i = 0; i < n; i++) {
        int row = 0;
        int col = 0;
        if (model_energy_states[i]) {
            en->energy[en->ne++] = i;
            continue;
        }
        for (j = 0; j < n; j++) {
            if (model_energy_states[j] && J[i * n + j] != 0.0) {
                return 1; /* nothing may depend on a ledger state */
            }
            row |= J[i * n + j] != 0.0;
            col |= !model_energy_states[j] && J[j * n + i] != 0.0;
        }
        if (!row && f0[i] == 0.0) {
            en->frozen[en->nf++] = i; /* constant: e.g. a held shaft's speed and angle */
        } else if (!col) {
            en->integ[en->ni++] = i; /* nothing depends on it: quadrature */
        } else {
            en->r[en->nr++] = i;
        }
    }
    en->m = en->nr + 1;
    return 0;
}

/* f, the indicators and the ledger rates are affine / quadratic along a probe. */
static int check_forms(CosimInstance *inst, CosimExact *c, Entry *en, double t)
{
    int i;
    int j;
    int k;
    const double *x = inst->x;
    const int n = model_n_states;
    const int ng = model_n_indicators;

    memcpy(c->xp, x, sizeof(double) * (size_t)n);
    for (k = 0; k < en->nr + en->ni; k++) {
        j = k < en->nr ? en->r[k] : en->integ[k - en->nr];
        c->xp[j] += (0.3 + 0.1 * k) * probe_step(x, j);
    }
    if (model_derivatives(inst->p, inst->u, inst->mode, t, c->xp, c->fp) != 0
        || indicators(inst, t, c->xp, c->gp) != 0) {
        return -1;
    }
    for (i = 0; i < n; i++) {
        double lin = c->f0[i];
        double mag = fabs(c->f0[i]) + fabs(c->fp[i]);
        double quad = 0.0;
        for (j = 0; j < n; j++) {
            const double d = c->xp[j] - x[j];
            lin += c->J[i * n + j] * d;
            mag += fabs(c->J[i * n + j] * d);
        }
        if (model_energy_states[i]) {
            int e;
            for (e = 0; e < en->ne && en->energy[e] != i; e++) {
            }
            for (j = 0; j < en->nr + en->ni; j++) {
                const int a = j < en->nr ? en->r[j] : en->integ[j - en->nr];
                for (k = 0; k < en->nr + en->ni; k++) {
                    const int b = k < en->nr ? en->r[k] : en->integ[k - en->nr];
                    quad += 0.5 * c->H[(e * n + a) * n + b] * (c->xp[a] - x[a])
                            * (c->xp[b] - x[b]);
                }
            }
            mag += fabs(quad);
        }
        if (fabs(c->fp[i] - lin - quad) > REL_CHECK * mag + 1e-300) {
            return 1;
        }
    }
    for (i = 0; i < ng; i++) {
        double lin = c->g0[i];
        double mag = fabs(c->g0[i]) + fabs(c->gp[i]);
        for (k = 0; k < en->nr + en->ni; k++) {
            j = k < en->nr ? en->r[k] : en->integ[k - en->nr];
            lin += c->G[i * n + j] * (c->xp[j] - x[j]);
            mag += fabs(c->G[i * n + j] * (c->xp[j] - x[j]));
        }
        if (fabs(c->gp[i] - lin) > REL_CHECK * mag + 1e-300) {
            return 1;
        }
    }
    return 0;
}

/* Difference columns of the indicators and Hessians of the ledger rates: the model
 * functions at x + step e_j for every non-constant state j. */
static int difference_columns(CosimInstance *inst, CosimExact *c, Entry *en, double t)
{
    const int n = model_n_states;
    const int ng = model_n_indicators;
    int i;
    int k;

    memset(c->G, 0, sizeof(double) * (size_t)(ng * n));
    memset(c->H, 0, sizeof(double) * (size_t)(en->ne * n * n));
    for (k = 0; k < en->nr + en->ni; k++) {
        const int j = k < en->nr ? en->r[k] : en->integ[k - en->nr];
        double h;
        int e;
        memcpy(c->xp, inst->x, sizeof(double) * (size_t)n);
        c->xp[j] += probe_step(inst->x, j);
        h = c->xp[j] - inst->x[j]; /* the step as represented */
        if (indicators(inst, t, c->xp, c->gp) != 0
            || model_jacobian(inst->p, inst->u, inst->mode, t, c->xp, c->Jp, NULL, NULL, NULL)
                   != 0) {
            return -1;
        }
        for (i = 0; i < ng; i++) {
            c->G[i * n + j] = (c->gp[i] - c->g0[i]) / h;
        }
        for (e = 0; e < en->ne; e++) {
            const int row = en->energy[e];
            for (i = 0; i < n; i++) { /* d grad P / d x_j: column j of the Hessian */
                c->H[(e * n + i) * n + j] = (c->Jp[row * n + i] - c->J[row * n + i]) / h;
            }
        }
    }
    return 0;
}

/* A guard is not allowed to depend on an integrator state, nor a ledger rate. */
static int integrators_free(const CosimExact *c, const Entry *en, const double *x)
{
    const int n = model_n_states;
    int i;
    int k;

    for (k = 0; k < en->ni; k++) {
        const int j = en->integ[k];
        const double h = probe_step(x, j);
        int e;
        for (i = 0; i < model_n_indicators; i++) {
            if (fabs(c->G[i * n + j]) * h > REL_CHECK * (fabs(c->g0[i]) + 1e-300)) {
                return 0;
            }
        }
        for (e = 0; e < en->ne; e++) {
            const int row = en->energy[e];
            if (c->J[row * n + j] != 0.0) {
                return 0;
            }
            for (i = 0; i < n; i++) {
                if (c->H[(e * n + i) * n + j] != 0.0 || c->H[(e * n + j) * n + i] != 0.0) {
                    return 0;
                }
            }
        }
    }
    return 1;
}

/* Ledger rates as quadratic forms Q_e on Y = [x_r, 1], into c->Qy. */
static void ledger_forms(CosimExact *c, Entry *en, const double *x)
{
    const int n = model_n_states;
    const int m = en->m;
    int a;
    int b;
    int e;

    for (e = 0; e < en->ne; e++) {
        const int row = en->energy[e];
        const double *He = c->H + e * n * n;
        double cst = c->f0[row];
        double *Qy = c->Qy + e * m * m;
        /* P = x_r' Qs x_r + q' x_r + cst about nothing: Qs from the Hessian, q and
         * cst from the value and gradient at x. */
        for (a = 0; a < en->nr; a++) {
            double q = c->J[row * n + en->r[a]];
            for (b = 0; b < en->nr; b++) {
                const double qs = 0.25 * (He[en->r[a] * n + en->r[b]]
                                          + He[en->r[b] * n + en->r[a]]);
                Qy[a * m + b] = qs;
                q -= 2.0 * qs * x[en->r[b]];
            }
            Qy[a * m + m - 1] = 0.5 * q;
            Qy[(m - 1) * m + a] = 0.5 * q;
        }
        for (a = 0; a < en->nr; a++) {
            cst -= 2.0 * Qy[a * m + m - 1] * x[en->r[a]];
            for (b = 0; b < en->nr; b++) {
                cst -= Qy[a * m + b] * x[en->r[a]] * x[en->r[b]];
            }
        }
        Qy[(m - 1) * m + m - 1] = cst;
    }
}

/* The guards a modal state moves (any other is constant in this configuration and never
 * crosses), and |gV| for the reach bound. */
static void live_guards(Entry *en)
{
    int a;
    int b;

    en->nlive = 0;
    for (a = 0; a < model_n_indicators; a++) {
        int moves = 0;
        for (b = 0; b < en->nr; b++) {
            moves |= en->gY[a * en->m + b] != 0.0;
        }
        if (moves) {
            en->live[en->nlive++] = a;
        }
        for (b = 0; b < en->m; b++) {
            en->abs_gV[a * en->m + b] = pa_mag(en->gV[a * en->m + b]);
        }
    }
}

/* Modal form of the configuration met at (t, inst->x): 0 (en->exact says whether it has
 * one) or -1 if a model function failed. */
static int build(CosimInstance *inst, CosimExact *c, Entry *en, double t)
{
    const int n = model_n_states;
    const int ng = model_n_indicators;
    const double *x = inst->x;
    int a;
    int b;
    int i;
    int rc;

    memcpy(en->mode, inst->mode, sizeof(int) * (size_t)model_n_switches);
    memcpy(en->u, inst->u, sizeof(double) * (size_t)model_n_inputs);
    en->used = 1;
    en->exact = 0;
    if (model_derivatives(inst->p, inst->u, inst->mode, t, x, c->f0) != 0
        || model_jacobian(inst->p, inst->u, inst->mode, t, x, c->J, NULL, NULL, NULL) != 0
        || indicators(inst, t, x, c->g0) != 0) {
        return -1;
    }
    if (classify(en, c->J, c->f0) != 0) {
        en->nf = 0;
        return 0;
    }
    for (i = 0; i < en->nf; i++) {
        en->frozen_x[i] = x[en->frozen[i]];
    }
    if (difference_columns(inst, c, en, t) != 0) {
        return -1;
    }
    rc = check_forms(inst, c, en, t);
    if (rc < 0) {
        return -1;
    }
    if (rc > 0 || !integrators_free(c, en, x)) {
        return 0;
    }
    {
        const int m = en->m;
        double *M = c->M;
        memset(M, 0, sizeof(double) * (size_t)(m * m));
        for (a = 0; a < en->nr; a++) {
            double bias = c->f0[en->r[a]];
            for (b = 0; b < en->nr; b++) {
                M[a * m + b] = c->J[en->r[a] * n + en->r[b]];
                bias -= M[a * m + b] * x[en->r[b]];
            }
            M[a * m + m - 1] = bias;
        }
        if (!(la_eig(m, M, en->lam, en->V, en->Vinv, c->work, c->iwork)
              <= model_exact_max_condition)) {
            return 0; /* (nearly) defective: integrate this configuration */
        }
        for (i = 0; i < ng; i++) {
            double *row = en->gY + i * m;
            row[m - 1] = c->g0[i];
            for (a = 0; a < en->nr; a++) {
                row[a] = c->G[i * n + en->r[a]];
                row[m - 1] -= row[a] * x[en->r[a]];
            }
        }
        for (i = 0; i < en->ni; i++) {
            double *row = en->minteg + i * m;
            row[m - 1] = c->f0[en->integ[i]];
            for (a = 0; a < en->nr; a++) {
                row[a] = c->J[en->integ[i] * n + en->r[a]];
                row[m - 1] -= row[a] * x[en->r[a]];
            }
        }
        ledger_forms(c, en, x);
        pa_modal_tables(m, en->lam, en->V, ng, en->gY, en->ne, c->Qy, NULL, en->inv_lam,
                        en->inv_pair, en->lam_zero, en->pair_zero, en->gV, en->T, en->Q2,
                        c->work);
        live_guards(en);
    }
    en->exact = 1;
    return 0;
}

static Entry *lookup(CosimExact *c, const CosimInstance *inst)
{
    int k;
    int i;

    for (k = 0; k < EXACT_CACHE; k++) {
        Entry *en = &c->entry[k];
        if (!en->used || memcmp(en->mode, inst->mode, sizeof(int) * (size_t)model_n_switches)
            || memcmp(en->u, inst->u, sizeof(double) * (size_t)model_n_inputs)) {
            continue;
        }
        for (i = 0; i < en->nf && inst->x[en->frozen[i]] == en->frozen_x[i]; i++) {
        }
        if (i == en->nf) {
            return en;
        }
    }
    return NULL;
}

/* Closed-form state, quadratures and ledger over [0, s] (segment.h), from the modal
 * coordinates c->w of inst->x. */
static void apply(CosimInstance *inst, const CosimExact *c, const Entry *en, double s)
{
    const int m = en->m;
    const PaForms forms = {m, en->lam, en->V, en->inv_lam, en->inv_pair, en->pair_zero,
                           en->ne, en->T, en->Q2};
    const PaPsi psi = {c->psi, PA_PSI_ORDER, PA_SERIES_LIMIT};
    double y[m];
    double yh[m];
    double iy[m];
    double de[en->ne > 0 ? en->ne : 1];
    double *x = inst->x;
    int a;
    int k;

    for (a = 0; a < en->nr; a++) {
        y[a] = x[en->r[a]];
    }
    y[m - 1] = 1.0;
    for (k = 0; k < en->ne; k++) {
        de[k] = 0.0;
    }
    pa_advance(&forms, &psi, c->w, y, s, yh, iy, NULL, de);
    for (k = 0; k < en->ni; k++) {
        double add = 0.0;
        for (a = 0; a < m; a++) {
            add += en->minteg[k * m + a] * iy[a];
        }
        x[en->integ[k]] += add;
    }
    for (k = 0; k < en->ne; k++) {
        x[en->energy[k]] += de[k];
    }
    for (a = 0; a < en->nr; a++) {
        x[en->r[a]] = yh[a];
    }
}

/* The cached configuration at (inst->time, inst->x), built at its first use; NULL if a
 * model function failed (logged). */
static Entry *current_entry(CosimInstance *inst, CosimExact *c, const char *function)
{
    Entry *en;
    int i;

    if (!c->p_valid || memcmp(c->p_copy, inst->p, sizeof(double) * (size_t)model_n_params)) {
        memcpy(c->p_copy, inst->p, sizeof(double) * (size_t)model_n_params);
        for (i = 0; i < EXACT_CACHE; i++) {
            c->entry[i].used = 0;
        }
        c->p_valid = 1;
    }
    en = lookup(c, inst);
    if (en == NULL) {
        en = &c->entry[c->next];
        c->next = (c->next + 1) % EXACT_CACHE;
        if (build(inst, c, en, inst->time) != 0) {
            en->used = 0;
            cosim_log_error(inst, "%s: a model function failed while building the exact form "
                            "of the configuration at t = %.17g", function, inst->time);
            return NULL;
        }
    }
    return en;
}

/* Modal coordinates c->w of inst->x, and the guards that may cross within the span: their
 * start values c->zk and modal coefficients c->cv (gV o w); returns their number. */
static int open_guards(const CosimInstance *inst, CosimExact *c, const Entry *en, double span)
{
    const int m = en->m;
    double *reach = c->fp; /* m values */
    double *y = c->xp;     /* Y = [x_r, 1] */
    int nc = 0;
    int a;
    int i;

    for (a = 0; a < en->nr; a++) {
        y[a] = inst->x[en->r[a]];
    }
    y[m - 1] = 1.0;
    for (a = 0; a < m; a++) {
        la_cplx s = 0.0;
        for (i = 0; i < m; i++) {
            s += en->Vinv[a * m + i] * y[i]; /* real factor */
        }
        c->w[a] = s;
    }
    /* A guard further from 0 than its modal terms can move it within the span cannot
     * cross, and is not searched (event.h; |gV_ja w_a| = |gV_ja| |w_a|). */
    pa_mode_reach(m, en->lam, span, reach);
    for (a = 0; a < m; a++) {
        reach[a] *= pa_mag(c->w[a]);
    }
    for (i = 0; i < en->nlive; i++) {
        const int j = en->live[i];
        const double *row = en->gY + j * m;
        double s = 0.0;
        for (a = 0; a < m; a++) {
            s += row[a] * y[a];
        }
        /* only a guard positive at the start can cross */
        if (s > 0.0 && pa_may_fire_abs(m, en->abs_gV + j * m, s, reach)) {
            la_cplx *cv = c->cv + nc * m;
            for (a = 0; a < m; a++) {
                cv[a] = pa_mul(en->gV[j * m + a], c->w[a]);
            }
            c->zk[nc++] = s;
        }
    }
    return nc;
}

int cosim_exact_advance(CosimInstance *inst, CosimExact *c, const char *function,
                        double t_target, int *state_event)
{
    const double t = inst->time;
    const double span = t_target - t;
    double s_end = span;
    Entry *en;
    int nc;

    *state_event = 0;
    if (!(span > 0.0)) {
        return 0;
    }
    en = current_entry(inst, c, function);
    if (en == NULL) {
        return -1;
    }
    if (!en->exact) {
        return 1;
    }
    nc = open_guards(inst, c, en, span);
    if (nc > 0 && pa_first_event(en->m, en->lam, model_n_exact_fractions, model_exact_fractions,
                                 span, nc, c->cv, c->zk, &s_end) >= 0) {
        *state_event = 1;
    }
    apply(inst, c, en, s_end);
    inst->time = *state_event ? t + s_end : t_target;
    inst->n_steps++;
    return 0;
}
