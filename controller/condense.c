/* Per-solve arithmetic of the condensed MPC QP (docs/design.md §4.2a).
 *
 * controller/condensed.py extracts, once, CVXPY's compiled affine map from the parameter
 * vector theta to the QP in w = (x, k) (states x, inputs and slacks k) and stores its
 * constant matrices sparse (CSR, or lists of nonzeros) in a Kernel struct, with
 * preallocated buffers. This file only evaluates that map and condenses it; it does not
 * restate the QP. Per solve:
 *
 *   mwmr_condense: theta -> the affine maps (bounds, right-hand sides, gradient, b_s), the
 *       state system's entries, forward substitution of x = Gamma k_d + g (eq. 15 as
 *       CVXPY compiled it), and the fixed-slack QP for DAQP: Hessian hq, gradient fq,
 *       general rows aq, bounds bu, bl (simple bounds first);
 *   mwmr_accept: the reduced costs of the fixed slacks from DAQP's multipliers; if they
 *       are >= 0, w = J2 (k_d; 1) and the cost;
 *   mwmr_whole, mwmr_whole_back: the whole QP (slacks free) and its solution mapped back.
 *
 * Each returns 0 (mwmr_accept: 1 when accepted).
 *
 * No allocation, no library calls: plain loops over the nonzeros.
 */
#include <math.h>

#define EXPORT __attribute__((visibility("default")))

typedef struct {
    /* sizes: states, inputs, kept variables (inputs then slacks), general rows, upper and
       lower bound slots (each a row of nk) */
    int nx, nd, nk, ngen, nup, nlow;
    /* affine maps of theta (CSR over theta): b = [upper slots, lower slots, general
       right-hand sides, linear cost], g_rhs (nx, the state equalities' offset scaled by
       -1/D), qw (nw, the gradient in w at w = 0) */
    const int *b_ptr, *b_col;
    const double *b_val;
    const int *g_ptr, *g_col;
    const double *g_val;
    const int *q_ptr, *q_col;
    const double *q_val;
    /* state system x = N x + R (k_d; 1), CSR over rows (nx) and columns 0..nx-1 (N, strictly
       lower triangular) and nx..nx+nd-1 (R's input columns): value = base + coef * theta[tix] */
    const int *s_ptr, *s_col, *s_tix;
    const double *s_base, *s_coef;
    /* pattern of J2 ((nw + 1) x (nd + 1), (w; 1) = J2 (k_d; 1)): per row, the span
       [j_lo, j_hi) of its nonzero input columns, and its last column (nd) */
    const int *j_lo, *j_hi;
    /* Hessian in w (nw x nw) and general rows on w (ngen x nw), CSR */
    const int *p_ptr, *p_col;
    const double *p_val;
    const int *c_ptr, *c_col;
    const double *c_val;
    /* cost at w = 0, quadratic in theta: sum cq_v theta[cq_i] theta[cq_j] (nonzeros) */
    int ncq;
    const int *cq_i, *cq_j;
    const double *cq_v;
    double reduced_tol;  /* relative tolerance on the reduced costs */
    /* buffers: theta; b; g_rhs; qw; J2 (row-major);
       fixed-slack QP hq (nd x nd), fq, aq (ngen x nd), bu, bl (nd + ngen); DAQP's k (nd)
       and lam (nd + ngen); whole QP hc (nk x nk), fc, ac (ngen x nk), buw, blw
       (nk + ngen), its k (nk); the slacks' reduced costs (nk - nd); result w (nw) and
       out = [cost, finite, largest slack] */
    double *theta, *b, *g_rhs, *qw, *j2;
    double *hq, *fq, *aq, *bu, *bl, *k, *lam;
    double *hc, *fc, *ac, *buw, *blw, *kw;
    double *reduced, *w, *out;
} Kernel;

static void csr_apply(int rows, const int *ptr, const int *col, const double *val,
                      const double *x, double *y) {
    for (int i = 0; i < rows; i++) {
        double s = 0.0;
        for (int e = ptr[i]; e < ptr[i + 1]; e++) s += val[e] * x[col[e]];
        y[i] = s;
    }
}

/* tightest bound per kept variable over the slots: min of the upper, max of the lower */
static double upper_bound(const Kernel *c, int i) {
    double u = c->b[i];
    for (int s = c->nk; s < c->nup; s += c->nk)
        if (c->b[s + i] < u) u = c->b[s + i];
    return u;
}

static double lower_bound(const Kernel *c, int i) {
    const double *lo = c->b + c->nup;
    double l = lo[i];
    for (int s = c->nk; s < c->nlow; s += c->nk)
        if (lo[s + i] > l) l = lo[s + i];
    return l;
}

EXPORT int mwmr_condense(const Kernel *c) {
    const int nx = c->nx, nd = c->nd, nk = c->nk, nw = nx + nk, m = nd + 1;
    const int nb = c->nup + c->nlow + c->ngen + 1;
    double *j2 = c->j2;
    csr_apply(nb, c->b_ptr, c->b_col, c->b_val, c->theta, c->b);
    csr_apply(nx, c->g_ptr, c->g_col, c->g_val, c->theta, c->g_rhs);
    csr_apply(nw, c->q_ptr, c->q_col, c->q_val, c->theta, c->qw);
    /* the slacks at their lower bounds: J2's column nd on their rows */
    for (int i = nd; i < nk; i++) j2[(nx + i) * m + nd] = lower_bound(c, i);
    /* forward substitution, row by row: x_i = sum_{j<i} N_ij x_j + R_i (k_d; 1) */
    for (int i = 0; i < nx; i++) {
        double *xi = j2 + i * m;
        for (int a = 0; a < m; a++) xi[a] = 0.0;
        xi[nd] = c->g_rhs[i];
        for (int e = c->s_ptr[i]; e < c->s_ptr[i + 1]; e++) {
            const double val = c->s_base[e] + c->s_coef[e] * c->theta[c->s_tix[e]];
            const int j = c->s_col[e];
            if (j >= nx) {
                xi[j - nx] += val;
            } else {
                const double *xj = j2 + j * m;
                for (int a = c->j_lo[j]; a < c->j_hi[j]; a++) xi[a] += val * xj[a];
                xi[nd] += val * xj[nd];
            }
        }
    }
    /* [hq, fq] = J2[:, :nd]' V with V = Pw J2[:nw] + qw e_nd', one row of V at a time: the
       upper triangle of hq, then mirrored */
    for (int a = 0; a < nd * nd; a++) c->hq[a] = 0.0;
    for (int a = 0; a < nd; a++) c->fq[a] = 0.0;
    double vr[m];
    for (int r = 0; r < nw; r++) {
        if (c->p_ptr[r] == c->p_ptr[r + 1] && c->qw[r] == 0.0) continue;
        int high = 0; /* vr[high..nd) is zero */
        for (int a = 0; a < m; a++) vr[a] = 0.0;
        for (int e = c->p_ptr[r]; e < c->p_ptr[r + 1]; e++) {
            const int s = c->p_col[e];
            const double pv = c->p_val[e], *js = j2 + s * m;
            for (int a = c->j_lo[s]; a < c->j_hi[s]; a++) vr[a] += pv * js[a];
            vr[nd] += pv * js[nd];
            if (c->j_hi[s] > high) high = c->j_hi[s];
        }
        vr[nd] += c->qw[r];
        const double *jr = j2 + r * m;
        for (int a = c->j_lo[r]; a < c->j_hi[r]; a++) {
            const double ja = jr[a];
            double *ha = c->hq + a * nd;
            for (int b = a; b < high; b++) ha[b] += ja * vr[b];
            c->fq[a] += ja * vr[nd];
        }
    }
    for (int a = 0; a < nd; a++)
        for (int b = 0; b < a; b++) c->hq[a * nd + b] = c->hq[b * nd + a];
    /* general rows: aq = Cg J2[:nw, :nd], bu_gen = rhs - Cg J2[:nw, nd] */
    const double *rhs = c->b + c->nup + c->nlow;
    for (int g = 0; g < c->ngen; g++) {
        double *ag = c->aq + g * nd, offset = 0.0;
        for (int a = 0; a < nd; a++) ag[a] = 0.0;
        for (int e = c->c_ptr[g]; e < c->c_ptr[g + 1]; e++) {
            const int r = c->c_col[e];
            const double cv = c->c_val[e], *jr = j2 + r * m;
            for (int a = c->j_lo[r]; a < c->j_hi[r]; a++) ag[a] += cv * jr[a];
            offset += cv * jr[nd];
        }
        c->bu[nd + g] = rhs[g] - offset;
    }
    for (int i = 0; i < nd; i++) {
        c->bu[i] = upper_bound(c, i);
        c->bl[i] = lower_bound(c, i);
    }
    return 0;
}

/* out = [the cost at w: 1/2 w' Pw w + qw' w + (quadratic and linear terms in theta), all
   of w and the cost finite, the largest slack (0 if none is positive)] */
static void finish(const Kernel *c) {
    const int nw = c->nx + c->nk;
    double cost = c->b[c->nup + c->nlow + c->ngen], slack = 0.0;
    int finite = 1;
    for (int r = c->nx + c->nd; r < nw; r++)
        if (c->w[r] > slack) slack = c->w[r];
    for (int r = 0; r < nw; r++) {
        double pw = 0.0;
        for (int e = c->p_ptr[r]; e < c->p_ptr[r + 1]; e++) pw += c->p_val[e] * c->w[c->p_col[e]];
        cost += c->w[r] * (0.5 * pw + c->qw[r]);
        finite &= isfinite(c->w[r]) != 0;
    }
    for (int e = 0; e < c->ncq; e++) cost += c->cq_v[e] * c->theta[c->cq_i[e]] * c->theta[c->cq_j[e]];
    c->out[0] = cost;
    c->out[1] = finite && isfinite(cost);
    c->out[2] = slack;
}

EXPORT int mwmr_accept(const Kernel *c) {
    const int nx = c->nx, nd = c->nd, nk = c->nk, m = nd + 1, lin = nx + nd;
    /* reduced costs of the fixed slacks: qw_lin + Cg[:, lin]' lam_gen (their Hessian rows
       are zero); the slacks are the last columns of Cg's rows */
    double scale = 1.0, worst = 0.0;
    for (int i = nd; i < nk; i++) {
        const double q = fabs(c->qw[nx + i]);
        if (q > scale) scale = q;
    }
    for (int i = 0; i < nk - nd; i++) c->reduced[i] = c->qw[lin + i];
    for (int g = 0; g < c->ngen; g++)
        for (int e = c->c_ptr[g]; e < c->c_ptr[g + 1]; e++)
            if (c->c_col[e] >= lin)
                c->reduced[c->c_col[e] - lin] += c->c_val[e] * c->lam[nd + g];
    for (int i = 0; i < nk - nd; i++)
        if (c->reduced[i] < worst) worst = c->reduced[i];
    if (!(worst >= -c->reduced_tol * scale)) return 0;
    /* w = J2 (k_d; 1) */
    for (int r = 0; r < nx + nk; r++) {
        const double *jr = c->j2 + r * m;
        double s = jr[nd];
        for (int a = c->j_lo[r]; a < c->j_hi[r]; a++) s += jr[a] * c->k[a];
        c->w[r] = s;
    }
    finish(c);
    return 1;
}

EXPORT int mwmr_whole(const Kernel *c) {
    const int nx = c->nx, nd = c->nd, nk = c->nk, m = nd + 1;
    for (int a = 0; a < nk; a++) {
        for (int b = 0; b < nk; b++) c->hc[a * nk + b] = a < nd && b < nd ? c->hq[a * nd + b] : 0.0;
        c->fc[a] = a < nd ? c->fq[a] : c->qw[nx + a];
    }
    for (int i = 0; i < nk; i++) {
        c->buw[i] = upper_bound(c, i);
        c->blw[i] = lower_bound(c, i);
    }
    /* general rows on k: [aq | Cg on the slacks]; right-hand side rhs - Cg[:, :nx] g */
    const double *rhs = c->b + c->nup + c->nlow;
    for (int g = 0; g < c->ngen; g++) {
        double *ag = c->ac + g * nk, offset = 0.0;
        for (int a = 0; a < nk; a++) ag[a] = a < nd ? c->aq[g * nd + a] : 0.0;
        for (int e = c->c_ptr[g]; e < c->c_ptr[g + 1]; e++) {
            const int r = c->c_col[e];
            if (r < nx) offset += c->c_val[e] * c->j2[r * m + nd];
            else if (r >= nx + nd) ag[r - nx] += c->c_val[e];
        }
        c->buw[nk + g] = rhs[g] - offset;
    }
    return 0;
}

EXPORT int mwmr_whole_back(const Kernel *c) {
    const int nx = c->nx, nd = c->nd, nk = c->nk, m = nd + 1;
    for (int r = 0; r < nx; r++) {
        const double *jr = c->j2 + r * m;
        double s = jr[nd];
        for (int a = c->j_lo[r]; a < c->j_hi[r]; a++) s += jr[a] * c->kw[a];
        c->w[r] = s;
    }
    for (int i = 0; i < nk; i++) c->w[nx + i] = c->kw[i];
    finish(c);
    return 0;
}
