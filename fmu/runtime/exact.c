/*
 * exact.c -- exact propagation between events for the Co-Simulation step (see exact.h).
 */
#include "exact.h"

#include <math.h>
#include <stdint.h>
#include <string.h>

#include "linalg.h"
#include "modal.h"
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
    double *abs_lam, *abs_gV;         /* |lam_a|, |gV_ja| */
    int *live, nlive;                 /* guards that depend on a modal state */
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
    /* event search of one segment: guard samples e^{lam s_i} - 1 at the grid points
     * s_0 = 0, s_i = fraction i-1 of the span (row i valid when seen[i] == stamp), the
     * open guards' start values, and the guards whose first negative sample is the
     * earliest */
    la_cplx *grid_e;
    unsigned long *seen;
    unsigned long stamp;
    double span, *zk, *roots;
    int *tied;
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

CosimExact *cosim_exact_new(CosimAllocate allocate)
{
    const int n = model_n_states;
    const int m = n + 1;
    const int ng = model_n_indicators > 0 ? model_n_indicators : 1;
    const int ne = n_energy() > 0 ? n_energy() : 1;
    const int ns = model_n_switches > 0 ? model_n_switches : 1;
    const int nu = model_n_inputs > 0 ? model_n_inputs : 1;
    const int ngrid = model_n_exact_fractions + 1;
    CosimExact *c = (CosimExact *)allocate(1, sizeof(CosimExact));
    int k;

    if (c == NULL) {
        return NULL;
    }
    c->p_copy = (double *)allocate((size_t)(model_n_params + 1), sizeof(double));
    c->J = (double *)allocate((size_t)(n * n + 1), sizeof(double));
    c->Jp = (double *)allocate((size_t)(n * n + 1), sizeof(double));
    c->f0 = (double *)allocate((size_t)m, sizeof(double));
    c->fp = (double *)allocate((size_t)(m > ng ? m : ng), sizeof(double));
    c->xp = (double *)allocate((size_t)m, sizeof(double));
    c->g0 = (double *)allocate((size_t)ng, sizeof(double));
    c->gp = (double *)allocate((size_t)ng, sizeof(double));
    c->G = (double *)allocate((size_t)(ng * m), sizeof(double));
    c->H = (double *)allocate((size_t)(ne * m * m), sizeof(double));
    c->M = (double *)allocate((size_t)(m * m), sizeof(double));
    c->work = (la_cplx *)allocate((size_t)(4 * m * m + 5 * m), sizeof(la_cplx));
    c->w = (la_cplx *)allocate((size_t)m, sizeof(la_cplx));
    c->Qy = (double *)allocate((size_t)(ne * m * m), sizeof(double));
    c->cv = (la_cplx *)allocate((size_t)(ng * m), sizeof(la_cplx));
    c->iwork = (int *)allocate((size_t)(m > ng ? m : ng), sizeof(int));
    c->grid_e = (la_cplx *)allocate((size_t)(ngrid * m), sizeof(la_cplx));
    c->seen = (unsigned long *)allocate((size_t)ngrid, sizeof(unsigned long));
    c->zk = (double *)allocate((size_t)ng, sizeof(double));
    c->roots = (double *)allocate((size_t)ng, sizeof(double));
    c->tied = (int *)allocate((size_t)ng, sizeof(int));
    if (!c->p_copy || !c->J || !c->Jp || !c->f0 || !c->fp || !c->xp || !c->g0 || !c->gp
        || !c->G || !c->H || !c->M || !c->work || !c->w || !c->Qy || !c->cv
        || !c->iwork || !c->grid_e || !c->seen || !c->zk || !c->roots || !c->tied) {
        return NULL; /* the caller frees through cosim_exact_free */
    }
    for (k = 0; k < EXACT_CACHE; k++) {
        Entry *en = &c->entry[k];
        en->mode = (int *)allocate((size_t)ns, sizeof(int));
        en->u = (double *)allocate((size_t)nu, sizeof(double));
        en->r = (int *)allocate((size_t)(4 * m), sizeof(int));
        en->frozen_x = (double *)allocate((size_t)m, sizeof(double));
        en->gY = (double *)allocate((size_t)(ng * m), sizeof(double));
        en->minteg = (double *)allocate((size_t)(m * m), sizeof(double));
        en->lam = (la_cplx *)allocate((size_t)m, sizeof(la_cplx));
        en->V = (la_cplx *)allocate((size_t)(m * m), sizeof(la_cplx));
        en->Vinv = (la_cplx *)allocate((size_t)(m * m), sizeof(la_cplx));
        en->gV = (la_cplx *)allocate((size_t)(ng * m), sizeof(la_cplx));
        en->T = (la_cplx *)allocate((size_t)(ne * m * m), sizeof(la_cplx));
        en->inv_lam = (la_cplx *)allocate((size_t)m, sizeof(la_cplx));
        en->inv_pair = (la_cplx *)allocate((size_t)(m * m), sizeof(la_cplx));
        en->live = (int *)allocate((size_t)ng, sizeof(int));
        en->abs_lam = (double *)allocate((size_t)m, sizeof(double));
        en->abs_gV = (double *)allocate((size_t)(ng * m), sizeof(double));
        en->Q2 = (double *)allocate((size_t)(ne * m * m), sizeof(double));
        en->lam_zero = (double *)allocate((size_t)m, sizeof(double));
        en->pair_zero = (double *)allocate((size_t)(m * m), sizeof(double));
        if (!en->mode || !en->u || !en->r || !en->frozen_x || !en->gY || !en->minteg
            || !en->lam || !en->V || !en->Vinv || !en->gV || !en->T || !en->inv_lam
            || !en->inv_pair || !en->live || !en->abs_lam || !en->abs_gV
            || !en->Q2 || !en->lam_zero || !en->pair_zero) {
            return NULL;
        }
        en->integ = en->r + m;
        en->frozen = en->integ + m;
        en->energy = en->frozen + m;
        en->used = 0;
    }
    c->p_valid = 0;
    c->next = 0;
    c->stamp = 0;
    pa_psi_series(c->psi, PA_PSI_ORDER);
    memset(c->seen, 0, sizeof(unsigned long) * (size_t)ngrid); /* no grid row valid yet */
    return c;
}

void cosim_exact_free(CosimExact *c, CosimRelease release)
{
    int k;

    if (c == NULL) {
        return;
    }
    for (k = 0; k < EXACT_CACHE; k++) {
        Entry *en = &c->entry[k];
        release(en->mode);
        release(en->u);
        release(en->r);
        release(en->frozen_x);
        release(en->gY);
        release(en->minteg);
        release(en->lam);
        release(en->V);
        release(en->Vinv);
        release(en->gV);
        release(en->T);
        release(en->inv_lam);
        release(en->inv_pair);
        release(en->live);
        release(en->abs_lam);
        release(en->abs_gV);
        release(en->Q2);
        release(en->lam_zero);
        release(en->pair_zero);
    }
    release(c->p_copy);
    release(c->J);
    release(c->Jp);
    release(c->f0);
    release(c->fp);
    release(c->xp);
    release(c->g0);
    release(c->gp);
    release(c->G);
    release(c->H);
    release(c->M);
    release(c->work);
    release(c->w);
    release(c->Qy);
    release(c->cv);
    release(c->iwork);
    release(c->grid_e);
    release(c->seen);
    release(c->zk);
    release(c->roots);
    release(c->tied);
    release(c);
}

/* e^{lam s} - 1 for the guard samples: a mode decayed below rounding is exactly -1. */
static la_cplx decayed_expm1(la_cplx z)
{
    return creal(z) < -40.0 ? -1.0 : pa_cexpm1(z);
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
    const int n = model_n_states;
    const int ng = model_n_indicators;
    const double *x = inst->x;
    int i;
    int j;
    int k;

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

/* Tables of the event search, from the modal form: |lam| and |gV| for the guard bounds,
 * and the guards a modal state moves (any other is constant in this configuration and
 * never crosses). */
static void fast_tables(Entry *en)
{
    const int m = en->m;
    int a;
    int b;

    for (a = 0; a < m; a++) {
        en->abs_lam[a] = cabs(en->lam[a]);
    }
    en->nlive = 0;
    for (a = 0; a < model_n_indicators; a++) {
        int moves = 0;
        for (b = 0; b < en->nr; b++) {
            moves |= en->gY[a * m + b] != 0.0;
        }
        if (moves) {
            en->live[en->nlive++] = a;
        }
        for (b = 0; b < m; b++) {
            en->abs_gV[a * m + b] = cabs(en->gV[a * m + b]);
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
        fast_tables(en);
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

/* ---- event search ----------------------------------------------------------------------
 * The rule is the in-process engine's: a guard positive at the segment's start fires at
 * its first grid sample (model_exact_fractions of the span) that is negative, refined in the
 * grid interval before it. Instead of evaluating every guard at every grid point, a
 * window of grid points is skipped as a whole when a lower bound of the guard over it is
 * positive: a mode with a real eigenvalue is monotone in s, so its term's minimum over a
 * window is at one of its ends; a complex one is bounded from both ends by its largest
 * rate. A segment without an event then costs the samples at its end only. At an event
 * the guard's root is found from the whole segment and the grid point at or after it
 * confirmed as the first negative sample (the window before it cleared); only when that
 * fails do the windows halve the grid. The event found is the one the full grid would
 * find: a window is skipped only when no sample in it is negative. */

/* Offset of grid point i in this segment [s]. */
static double grid_at(const CosimExact *c, int i)
{
    return i == 0 ? 0.0 : model_exact_fractions[i - 1] * c->span;
}

/* e^{lam s_i} - 1 at grid point i of this segment, computed at its first use. */
static const la_cplx *grid_sample(CosimExact *c, const Entry *en, int i)
{
    la_cplx *e = c->grid_e + i * en->m;
    int a;

    if (c->seen[i] != c->stamp) {
        const double s = grid_at(c, i);
        for (a = 0; a < en->m; a++) {
            e[a] = decayed_expm1(en->lam[a] * s);
        }
        c->seen[i] = c->stamp;
    }
    return e;
}

/* Open guard k (start value c->zk[k], modal coefficients cv) at grid point i. */
static double guard_sample(CosimExact *c, const Entry *en, int k, int i)
{
    const la_cplx *cv = c->cv + k * en->m;
    const la_cplx *e = grid_sample(c, en, i);
    double g = c->zk[k];
    int a;

    for (a = 0; a < en->m; a++) {
        g += pa_re_mul(cv[a], e[a]);
    }
    return g;
}

/* Whether open guard k stays positive between grid points lo and hi (a lower bound of it
 * there exceeds its rounding). */
static int window_positive(CosimExact *c, const Entry *en, int k, int lo, int hi)
{
    const la_cplx *cv = c->cv + k * en->m;
    const la_cplx *e1 = grid_sample(c, en, lo);
    const la_cplx *e2 = grid_sample(c, en, hi);
    const double s1 = grid_at(c, lo);
    const double s2 = grid_at(c, hi);
    double low = c->zk[k];
    double size = fabs(low);
    int a;

    for (a = 0; a < en->m; a++) {
        const double t1 = pa_re_mul(cv[a], e1[a]);
        const double t2 = pa_re_mul(cv[a], e2[a]);
        size += fabs(t1) + fabs(t2);
        if (cimag(en->lam[a]) == 0.0) {
            low += t1 < t2 ? t1 : t2; /* monotone */
        } else {
            /* |d/ds Re(cv e^{lam s})| <= |cv lam| e^{Re lam s}: down from both ends */
            const double re = creal(en->lam[a]);
            const double rate = cabs(cv[a]) * en->abs_lam[a] * exp(fmax(re * s1, re * s2));
            low += fmin(fmin(t1, t2), 0.5 * (t1 + t2 - rate * (s2 - s1)));
        }
    }
    return low > 1e-12 * size;
}

/* First grid point in (lo, hi] where open guard k is negative, or -1. */
static int first_negative(CosimExact *c, const Entry *en, int k, int lo, int hi)
{
    int mid;
    int r;

    if (window_positive(c, en, k, lo, hi)) {
        return -1;
    }
    if (hi == lo + 1) {
        return guard_sample(c, en, k, hi) < 0.0 ? hi : -1;
    }
    mid = lo + (hi - lo) / 2;
    r = first_negative(c, en, k, lo, mid);
    return r >= 0 ? r : first_negative(c, en, k, mid, hi);
}

/* first_negative over (0, hi] with a shortcut for the usual case, one zero of the guard
 * in the window: its root r found from the whole bracket [0, s_hi], the grid point i at
 * or after r is the first negative one if the guard is negative there and provably positive
 * on [0, s_{i-1}]; then *root = r, else the halving search runs (*root < 0). */
static int first_negative_root(CosimExact *c, const Entry *en, int k, int hi, double *root)
{
    const la_cplx *cv = c->cv + k * en->m;
    double g_hi;
    double r;
    int lo;
    int i;

    *root = -1.0;
    if (window_positive(c, en, k, 0, hi)) {
        return -1;
    }
    g_hi = guard_sample(c, en, k, hi);
    if (g_hi < 0.0) {
        r = pa_refine(cv, c->zk[k], en->lam, en->m, 0.0, grid_at(c, hi), c->zk[k], g_hi);
        lo = 0; /* grid_at(lo) < r <= grid_at(i) */
        i = hi;
        while (i - lo > 1) {
            const int mid = lo + (i - lo) / 2;
            if (grid_at(c, mid) < r) {
                lo = mid;
            } else {
                i = mid;
            }
        }
        if (guard_sample(c, en, k, i) < 0.0 && (lo == 0 || window_positive(c, en, k, 0, lo))) {
            *root = r;
            return i;
        }
    }
    return first_negative(c, en, k, 0, hi);
}

/* Offset of the first event among the nc open guards over the span (the grid rule
 * above), or a negative value if none fires. */
static double first_event(CosimExact *c, const Entry *en, int nc, double span)
{
    const int last = model_n_exact_fractions;
    int best = last + 1;
    int n_tied = 0;
    double s_event = -1.0;
    int i;
    int k;

    c->stamp++;
    c->span = span;
    for (i = 0; i < en->m; i++) {
        c->grid_e[i] = 0.0;
    }
    c->seen[0] = c->stamp;
    for (k = 0; k < nc; k++) {
        const int r = first_negative_root(c, en, k, best <= last ? best : last, c->roots + k);
        if (r < 0) {
            continue;
        }
        if (r < best) {
            best = r;
            n_tied = 0;
        }
        c->tied[n_tied++] = k;
    }
    for (i = 0; i < n_tied; i++) {
        const int k2 = c->tied[i];
        double root = c->roots[k2];
        if (root < 0.0) {
            root = pa_refine(c->cv + k2 * en->m, c->zk[k2], en->lam, en->m, grid_at(c, best - 1),
                          grid_at(c, best), guard_sample(c, en, k2, best - 1),
                          guard_sample(c, en, k2, best));
        }
        if (s_event < 0.0 || root < s_event) {
            s_event = root;
        }
    }
    return s_event;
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
    /* Largest |w_a (e^{lam s} - 1)| over the span, per mode: a guard further from 0 than
     * its modal terms can move it cannot cross, and is not searched. */
    for (a = 0; a < m; a++) {
        const double re = creal(en->lam[a]) * span;
        reach[a] = re > 0.0 ? 1.0 + exp(re) : 2.0;
        if (en->abs_lam[a] * span < 1.0) {
            /* |e^z - 1| <= (e - 1)|z| for |z| <= 1 */
            reach[a] = fmin(reach[a], 2.0 * en->abs_lam[a] * span);
        }
        reach[a] *= fabs(creal(c->w[a])) + fabs(cimag(c->w[a])); /* >= |w_a| */
    }
    for (i = 0; i < en->nlive; i++) {
        const int j = en->live[i];
        const double *row = en->gY + j * m;
        const double *size = en->abs_gV + j * m;
        double s = 0.0;
        double bound = 0.0;
        for (a = 0; a < m; a++) {
            s += row[a] * y[a];
        }
        if (!(s > 0.0)) {
            continue; /* only a guard positive at the start can cross */
        }
        for (a = 0; a < m; a++) {
            bound += size[a] * reach[a]; /* >= |gV_ja w_a (e^{lam_a s} - 1)| */
        }
        if (bound * (1.0 + 1e-12) >= s) {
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
    if (nc > 0) {
        const double s_event = first_event(c, en, nc, span);
        if (s_event >= 0.0) {
            s_end = s_event;
            *state_event = 1;
        }
    }
    apply(inst, c, en, s_end);
    inst->time = *state_event ? t + s_end : t_target;
    inst->n_steps++;
    return 0;
}
