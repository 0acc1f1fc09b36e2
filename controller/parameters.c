/* The MPC's parameter values from its inputs, written into the condensed QP's parameter
 * vector theta (docs/design.md §4.2a), for controller/mpc.py's DAQP path.
 *
 * Copies of equations whose reference is Python (tests/test_condensed.py compares them to
 * 1e-12): the models of controller/model.py's DiscreteModel, its closed-form zero-order
 * hold ("zoh-closed", eq. 15 of the frozen model) and forward Euler ("euler", eq. 16), the
 * disturbance offset
 * d = [T R(phi) f_hat, 0, 0, 0] (controller.model.disturbance_offset) and the velocity
 * reference shift v_ref - d[0:3] / T (MPC.tracked_reference). Parameters in theta are
 * column-major, at the offsets CVXPY gave them.
 */
#include <complex.h>
#include <math.h>

#define EXPORT __attribute__((visibility("default")))
#define NX 6
#define NU 4

typedef struct {
    int horizon;
    int model;       /* G, H: 0 given (DiscreteModel), 1 "zoh-closed", 2 "euler" here */
    int shift;       /* shift_velocity_reference */
    int has_f;       /* f_hat given (else zero) */
    double T;
    /* the models' constants (DiscreteModel): V_xx, the gyroscopic coefficient c, the
       constant parts of G (6 x 6) and H (6 x 4), row-major ("zoh-closed": the yaw channel;
       "euler": G and H at phi = vphi = 0), and B0's planar rows as complex numbers
       B0_x + i B0_y (4, as pairs) */
    double v_xy, gyro;
    const double *g0, *h0, *z0;
    /* inputs: x0 (6), reference (horizon x 6, row-major), u_prev (4), f_hat (3) */
    const double *x0, *reference, *u_prev, *f_hat;
    /* G (6 x 6) and H (6 x 4), row-major (outputs of the model here, else inputs), d (6) */
    double *G, *H, *d;
    /* theta and each parameter's offset in it */
    double *theta;
    int off_g, off_h, off_x0, off_ref, off_u, off_d;
} Parameters;

static int all_finite(const double *x, int n) {
    for (int i = 0; i < n; i++)
        if (!isfinite(x[i])) return 0;
    return 1;
}

/* (exp(z), T phi1(z), T^2 phi2(z)), phi1(z) = (e^z - 1)/z, phi2(z) = (e^z - 1 - z)/z^2,
   by their Taylor series to z^8 near 0 (controller/model.py: _phi_functions) */
static void phi_functions(double complex z, double T, double complex *e, double complex *p1,
                          double complex *p2) {
    *e = cexp(z);
    if (cabs(z) < 0.1) {
        double complex term = 1.0, s1 = 0.0, s2 = 0.0;
        for (int k = 0; k < 9; k++) {
            s1 += term / (k + 1);
            s2 += term / ((k + 1) * (k + 2));
            term *= z / (k + 1);
        }
        *p1 = T * s1;
        *p2 = T * T * s2;
    } else {
        *p1 = T * (*e - 1.0) / z;
        *p2 = T * T * (*e - 1.0 - z) / (z * z);
    }
}

static void closed_form(const Parameters *p, double phi, double vphi) {
    double complex e, p1, p2;
    phi_functions(CMPLX(-p->v_xy * p->T, p->gyro * vphi * p->T), p->T, &e, &p1, &p2);
    const double complex turn = cexp(CMPLX(0.0, phi)); /* R(phi) on vx + i vy */
    double *G = p->G, *H = p->H;
    for (int i = 0; i < NX * NX; i++) G[i] = p->g0[i];
    for (int i = 0; i < NX * NU; i++) H[i] = p->h0[i];
    G[0 * NX + 3] = creal(p1), G[0 * NX + 4] = -cimag(p1);
    G[1 * NX + 3] = cimag(p1), G[1 * NX + 4] = creal(p1);
    G[3 * NX + 3] = creal(e), G[3 * NX + 4] = -cimag(e);
    G[4 * NX + 3] = cimag(e), G[4 * NX + 4] = creal(e);
    const double complex a2 = p2 * turn, a1 = p1 * turn;
    for (int w = 0; w < NU; w++) {
        const double complex z0 = CMPLX(p->z0[2 * w], p->z0[2 * w + 1]);
        const double complex h2 = a2 * z0, h1 = a1 * z0;
        H[0 * NU + w] = creal(h2), H[1 * NU + w] = cimag(h2);
        H[3 * NU + w] = creal(h1), H[4 * NU + w] = cimag(h1);
    }
}

/* eq. (16): G = E + T A, H = T B; of the entries that depend on phi0 and vphi0, the
   gyroscopic ones T (-/+ c vphi0) and the planar rows of T B = T R(phi0) B0 */
static void euler(const Parameters *p, double phi, double vphi) {
    double *G = p->G, *H = p->H;
    for (int i = 0; i < NX * NX; i++) G[i] = p->g0[i];
    for (int i = 0; i < NX * NU; i++) H[i] = p->h0[i];
    const double gyro = p->gyro * vphi;
    G[3 * NX + 4] = p->T * -gyro, G[4 * NX + 3] = p->T * gyro;
    const double complex turn = cexp(CMPLX(0.0, phi));
    for (int w = 0; w < NU; w++) {
        const double complex h = p->T * (turn * CMPLX(p->z0[2 * w], p->z0[2 * w + 1]));
        H[3 * NU + w] = creal(h), H[4 * NU + w] = cimag(h);
    }
}

/* 0, or -1 (nothing written) when an input is not finite */
EXPORT int mwmr_parameters(const Parameters *p) {
    const int n = p->horizon;
    if (!all_finite(p->x0, NX) || !all_finite(p->reference, n * NX)
        || !all_finite(p->u_prev, NU) || (p->has_f && !all_finite(p->f_hat, 3)))
        return -1;
    const double phi = p->x0[2];
    if (p->model == 1) closed_form(p, phi, p->x0[5]);
    if (p->model == 2) euler(p, phi, p->x0[5]);
    double *d = p->d, *th = p->theta;
    for (int i = 0; i < NX; i++) d[i] = 0.0;
    if (p->has_f) {
        const double c = cos(phi), s = sin(phi), *f = p->f_hat;
        d[0] = p->T * (c * f[0] - s * f[1]);
        d[1] = p->T * (s * f[0] + c * f[1]);
        d[2] = p->T * f[2];
    }
    for (int i = 0; i < NX; i++) {
        for (int j = 0; j < NX; j++) th[p->off_g + i + NX * j] = p->G[i * NX + j];
        for (int j = 0; j < NU; j++) th[p->off_h + i + NX * j] = p->H[i * NU + j];
        th[p->off_x0 + i] = p->x0[i];
    }
    for (int j = 0; j < n; j++)
        for (int i = 0; i < NX; i++) {
            const double shift = p->shift && i >= 3 ? d[i - 3] / p->T : 0.0;
            th[p->off_ref + i + NX * j] = p->reference[j * NX + i] - shift;
            th[p->off_d + i + NX * j] = d[i];
        }
    for (int i = 0; i < NU; i++) th[p->off_u + i] = p->u_prev[i];
    return 0;
}
