/*
 * MWMR plant physics and variable table (docs/design.md §2; paper eq. 3, 10, 11, 23-24).
 *
 * States x = [x, y, phi, vx, vy, vphi, theta1..theta4]:
 *   pose p = [x, y, phi] (world frame), wheel-driven world velocity v = [vx, vy, vphi],
 *   wheel angles theta_i with theta_i' = w_i, w = F(phi) v / r (eq. 11),
 *   F(phi) = F0 blockdiag(R(phi)^T, 1), F0 = [[1,-1,-a],[1,1,a],[1,1,-a],[1,-1,a]], a = L + l.
 *
 *   p'  = v + Rot(phi) f                       body-frame disturbance f (eq. 23-24)
 *   v'  = Mq^-1 (1/r) F^T (tau - D w - Fc(w)) - c vphi [vy, -vx, 0]
 *   Mq  = diag(m + 4Jw/r^2, m + 4Jw/r^2, Jz + 4 a^2 Jw/r^2)
 *   Fc_i = (fc_i + fs exp(-(w_i / w_s)^2)) tanh(w_i / w_eps)   (Stribeck term off for fs = 0)
 *   c   = (4Jw/r^2) / (m + 4Jw/r^2)  (model_variant 0, Newton-Euler)
 *       = 1                          (model_variant 1, the paper's eq. 10)
 *
 * Nothing here knows about FMI; the generic plumbing is in fmi2_layer.c.
 */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "model.h"

/* rel_tol below ~100 machine epsilons cannot be met; above 1e-2 the error control means
   nothing (docs/design.md §3.3) */
#define REL_TOL_MIN 1e-13
#define REL_TOL_MAX 1e-2

const VarInfo model_real_vars[N_REAL] = {
    [VR_x] = {"x", KIND_STATE_CALC, 0.0},
    [VR_y] = {"y", KIND_STATE_CALC, 0.0},
    [VR_phi] = {"phi", KIND_STATE_CALC, 0.0},
    [VR_vx] = {"vx", KIND_STATE_CALC, 0.0},
    [VR_vy] = {"vy", KIND_STATE_CALC, 0.0},
    [VR_vphi] = {"vphi", KIND_STATE_CALC, 0.0},
    [VR_theta1] = {"theta1", KIND_STATE_EXACT, 0.0},
    [VR_theta2] = {"theta2", KIND_STATE_EXACT, 0.0},
    [VR_theta3] = {"theta3", KIND_STATE_EXACT, 0.0},
    [VR_theta4] = {"theta4", KIND_STATE_EXACT, 0.0},
    [VR_der_x] = {"der(x)", KIND_CALCULATED, 0.0},
    [VR_der_y] = {"der(y)", KIND_CALCULATED, 0.0},
    [VR_der_phi] = {"der(phi)", KIND_CALCULATED, 0.0},
    [VR_der_vx] = {"der(vx)", KIND_CALCULATED, 0.0},
    [VR_der_vy] = {"der(vy)", KIND_CALCULATED, 0.0},
    [VR_der_vphi] = {"der(vphi)", KIND_CALCULATED, 0.0},
    [VR_der_theta1] = {"der(theta1)", KIND_CALCULATED, 0.0},
    [VR_der_theta2] = {"der(theta2)", KIND_CALCULATED, 0.0},
    [VR_der_theta3] = {"der(theta3)", KIND_CALCULATED, 0.0},
    [VR_der_theta4] = {"der(theta4)", KIND_CALCULATED, 0.0},
    [VR_w1] = {"w1", KIND_CALCULATED, 0.0},
    [VR_w2] = {"w2", KIND_CALCULATED, 0.0},
    [VR_w3] = {"w3", KIND_CALCULATED, 0.0},
    [VR_w4] = {"w4", KIND_CALCULATED, 0.0},
    [VR_tau1] = {"tau1", KIND_INPUT, 0.0},
    [VR_tau2] = {"tau2", KIND_INPUT, 0.0},
    [VR_tau3] = {"tau3", KIND_INPUT, 0.0},
    [VR_tau4] = {"tau4", KIND_INPUT, 0.0},
    [VR_fx] = {"fx", KIND_INPUT, 0.0},
    [VR_fy] = {"fy", KIND_INPUT, 0.0},
    [VR_fw] = {"fw", KIND_INPUT, 0.0},
    [VR_m] = {"m", KIND_PARAMETER, 20.0},
    [VR_Jz] = {"Jz", KIND_PARAMETER, 1.6},
    [VR_Jw] = {"Jw", KIND_PARAMETER, 0.005},
    [VR_D_theta] = {"D_theta", KIND_PARAMETER, 0.02},
    [VR_fc1] = {"fc1", KIND_PARAMETER, 0.10},
    [VR_fc2] = {"fc2", KIND_PARAMETER, 0.12},
    [VR_fc3] = {"fc3", KIND_PARAMETER, 0.09},
    [VR_fc4] = {"fc4", KIND_PARAMETER, 0.11},
    [VR_fs] = {"fs", KIND_PARAMETER, 0.0},
    [VR_w_s] = {"w_s", KIND_PARAMETER, 0.5},
    [VR_r] = {"r", KIND_PARAMETER, 0.05},
    [VR_L] = {"L", KIND_PARAMETER, 0.35},
    [VR_l] = {"l", KIND_PARAMETER, 0.25},
    [VR_w_eps] = {"w_eps", KIND_PARAMETER, 0.01},
    [VR_h_max] = {"h_max", KIND_PARAMETER, 0.01},
    [VR_rel_tol] = {"rel_tol", KIND_PARAMETER, 1e-11},
    [VR_x0] = {"x0", KIND_PARAMETER, 0.0},
    [VR_y0] = {"y0", KIND_PARAMETER, 0.0},
    [VR_phi0] = {"phi0", KIND_PARAMETER, 0.0},
    [VR_vx0] = {"vx0", KIND_PARAMETER, 0.0},
    [VR_vy0] = {"vy0", KIND_PARAMETER, 0.0},
    [VR_vphi0] = {"vphi0", KIND_PARAMETER, 0.0},
};

const VarInfo model_integer_vars[N_INTEGER] = {
    [VR_model_variant] = {"model_variant", KIND_PARAMETER, 0.0},
};

void model_set_start_values(ModelData *d) {
    memset(d, 0, sizeof(*d));
    for (int i = 0; i < N_REAL; i++) d->real[i] = model_real_vars[i].start;
    for (int i = 0; i < N_INTEGER; i++) d->integer[i] = (int)model_integer_vars[i].start;
    model_initial_states(d);
}

void model_initial_states(ModelData *d) {
    double *v = d->real;
    v[VR_x] = v[VR_x0];
    v[VR_y] = v[VR_y0];
    v[VR_phi] = v[VR_phi0];
    v[VR_vx] = v[VR_vx0];
    v[VR_vy] = v[VR_vy0];
    v[VR_vphi] = v[VR_vphi0];
}

int model_check_parameters(const ModelData *d, char *msg, size_t len) {
    const double *v = d->real;
    const int variant = d->integer[VR_model_variant];
    if (!(v[VR_m] > 0.0)) {
        snprintf(msg, len, "mass m = %g kg must be positive", v[VR_m]);
    } else if (!(v[VR_Jz] > 0.0)) {
        snprintf(msg, len, "yaw inertia Jz = %g kg.m2 must be positive", v[VR_Jz]);
    } else if (!(v[VR_Jw] >= 0.0)) {
        snprintf(msg, len, "wheel inertia Jw = %g kg.m2 must not be negative", v[VR_Jw]);
    } else if (!(v[VR_r] > 0.0)) {
        snprintf(msg, len, "wheel radius r = %g m must be positive", v[VR_r]);
    } else if (!(v[VR_L] >= 0.0) || !(v[VR_l] >= 0.0) || !(v[VR_L] + v[VR_l] > 0.0)) {
        snprintf(msg, len, "L = %g m and l = %g m must not be negative and not both zero",
                 v[VR_L], v[VR_l]);
    } else if (!(v[VR_D_theta] >= 0.0)) {
        snprintf(msg, len, "viscous friction D_theta = %g N.m.s/rad must not be negative",
                 v[VR_D_theta]);
    } else if (!(v[VR_w_eps] > 0.0)) {
        snprintf(msg, len, "w_eps = %g rad/s must be positive", v[VR_w_eps]);
    } else if (!(v[VR_fs] >= 0.0)) {
        snprintf(msg, len, "Stribeck torque fs = %g N.m must not be negative", v[VR_fs]);
    } else if (!(v[VR_w_s] > 0.0)) {
        snprintf(msg, len, "Stribeck speed w_s = %g rad/s must be positive", v[VR_w_s]);
    } else if (!(v[VR_h_max] > 0.0)) {
        snprintf(msg, len, "h_max = %g s must be positive", v[VR_h_max]);
    } else if (!(v[VR_rel_tol] == 0.0 ||
                 (v[VR_rel_tol] >= REL_TOL_MIN && v[VR_rel_tol] <= REL_TOL_MAX))) {
        snprintf(msg, len, "rel_tol = %g must be 0 (fixed-step RK4) or in [%g, %g]",
                 v[VR_rel_tol], REL_TOL_MIN, REL_TOL_MAX);
    } else if (variant != 0 && variant != 1) {
        snprintf(msg, len, "model_variant = %d must be 0 (Newton-Euler) or 1 (eq. 10)", variant);
    } else {
        for (int i = 0; i < 4; i++) {
            if (!(v[VR_fc1 + i] >= 0.0)) {
                snprintf(msg, len, "Coulomb friction fc%d = %g N.m must not be negative", i + 1,
                         v[VR_fc1 + i]);
                return 1;
            }
        }
        return 0;
    }
    return 1;
}

/* Wheel speeds w = F(phi) v / r (eq. 11) for cos/sin of phi. */
static void wheel_speeds(const double *p, double c, double s, const double *x, double *w) {
    const double a = p[VR_L] + p[VR_l];
    const double ub = c * x[3] + s * x[4];   /* body-frame velocity R^T [vx, vy] */
    const double vb = -s * x[3] + c * x[4];
    const double aw = a * x[5];
    const double ir = 1.0 / p[VR_r];
    w[0] = (ub - vb - aw) * ir;
    w[1] = (ub + vb + aw) * ir;
    w[2] = (ub + vb - aw) * ir;
    w[3] = (ub - vb + aw) * ir;
}

/* dx = f(x); with jac != NULL also df/dx over the dense states phi, vx, vy, vphi (model.h).
   One body for both, so the Jacobian is that of these very expressions. */
static inline void evaluate(const ModelData *d, const double *x, double *dx, double *jac) {
    const double *p = d->real;
    const double c = cos(x[2]), s = sin(x[2]);
    const double r = p[VR_r], a = p[VR_L] + p[VR_l];
    const double ir_eps = 1.0 / p[VR_w_eps];
    double w[4], g[4], gw[4];

    wheel_speeds(p, c, s, x, w);
    const double fs = p[VR_fs], ir_s = 1.0 / p[VR_w_s];
    for (int i = 0; i < 4; i++) {
        /* wheel torque left after viscous, smooth Coulomb and Stribeck friction (the
           exponential only when the Stribeck term is on: the default costs nothing) */
        double fc = p[VR_fc1 + i], dfc = 0.0;
        if (fs != 0.0) {
            const double q = w[i] * ir_s;
            const double st = fs * exp(-q * q);
            fc += st;
            dfc = -2.0 * q * ir_s * st;
        }
        const double th = tanh(w[i] * ir_eps);
        g[i] = p[VR_tau1 + i] - p[VR_D_theta] * w[i] - fc * th;
        /* dg_i / dw_i: the slope fc / w_eps at w = 0 is the stiffness of §3.3 */
        if (jac) gw[i] = -p[VR_D_theta] - fc * (1.0 - th * th) * ir_eps - dfc * th;
    }
    /* (1/r) F0^T g: generalized force in the body frame, then rotated to the world frame */
    const double fxb = (g[0] + g[1] + g[2] + g[3]) / r;
    const double fyb = (-g[0] + g[1] + g[2] - g[3]) / r;
    const double mz = a * (-g[0] + g[1] - g[2] + g[3]) / r;
    const double k = 4.0 * p[VR_Jw] / (r * r);          /* (Jw/r^2) F^T F = k diag(1,1,a^2) */
    const double mt = p[VR_m] + k;
    const double jt = p[VR_Jz] + k * a * a;
    const double cg = d->integer[VR_model_variant] == 1 ? 1.0 : k / mt;

    /* pose: p' = v + Rot(phi) f */
    dx[0] = x[3] + c * p[VR_fx] - s * p[VR_fy];
    dx[1] = x[4] + s * p[VR_fx] + c * p[VR_fy];
    dx[2] = x[5] + p[VR_fw];
    /* velocity: Mq^-1 (1/r) F^T g - c vphi [vy, -vx, 0] */
    dx[3] = (c * fxb - s * fyb) / mt - cg * x[5] * x[4];
    dx[4] = (s * fxb + c * fyb) / mt + cg * x[5] * x[3];
    dx[5] = mz / jt;
    /* wheel angles */
    dx[6] = w[0];
    dx[7] = w[1];
    dx[8] = w[2];
    dx[9] = w[3];
    if (!jac) return;

    /* dw_i / d(phi, vx, vy, vphi) from eq. (11): w_i = (ub + sg_i vb + rh_i a vphi) / r with
       the body velocity ub = c vx + s vy, vb = -s vx + c vy (dub/dphi = vb, dvb/dphi = -ub) */
    static const double sg[4] = {-1.0, 1.0, 1.0, -1.0}, rh[4] = {-1.0, 1.0, -1.0, 1.0};
    const double ub = c * x[3] + s * x[4], vb = -s * x[3] + c * x[4];
    double dw[4][N_DENSE], dfx[N_DENSE] = {0}, dfy[N_DENSE] = {0}, dmz[N_DENSE] = {0};
    for (int i = 0; i < 4; i++) {
        dw[i][0] = (vb - sg[i] * ub) / r;
        dw[i][1] = (c - sg[i] * s) / r;
        dw[i][2] = (s + sg[i] * c) / r;
        dw[i][3] = rh[i] * a / r;
        for (int j = 0; j < N_DENSE; j++) {
            const double dg = gw[i] * dw[i][j] / r;   /* d g_i / dz_j, divided by r */
            dfx[j] += dg;
            dfy[j] += sg[i] * dg;
            dmz[j] += rh[i] * a * dg;
        }
    }
    double *J = jac;
    memset(J, 0, N_STATES * N_DENSE * sizeof(double));
    /* rows x, y, phi */
    J[0 * N_DENSE + 0] = -s * p[VR_fx] - c * p[VR_fy];
    J[0 * N_DENSE + 1] = 1.0;
    J[1 * N_DENSE + 0] = c * p[VR_fx] - s * p[VR_fy];
    J[1 * N_DENSE + 2] = 1.0;
    J[2 * N_DENSE + 3] = 1.0;
    /* rows vx, vy, vphi: the rotation's own phi term, then the forces' */
    J[3 * N_DENSE + 0] = -(s * fxb + c * fyb) / mt;
    J[4 * N_DENSE + 0] = (c * fxb - s * fyb) / mt;
    for (int j = 0; j < N_DENSE; j++) {
        J[3 * N_DENSE + j] += (c * dfx[j] - s * dfy[j]) / mt;
        J[4 * N_DENSE + j] += (s * dfx[j] + c * dfy[j]) / mt;
        J[5 * N_DENSE + j] = dmz[j] / jt;
        for (int i = 0; i < 4; i++) J[(6 + i) * N_DENSE + j] = dw[i][j];
    }
    /* the gyroscopic terms -cg vphi vy and +cg vphi vx */
    J[3 * N_DENSE + 2] -= cg * x[5];
    J[3 * N_DENSE + 3] -= cg * x[4];
    J[4 * N_DENSE + 1] += cg * x[5];
    J[4 * N_DENSE + 3] += cg * x[3];
}

void model_derivatives(const ModelData *d, const double *x, double *dx) {
    evaluate(d, x, dx, NULL);
}

void model_jacobian(const ModelData *d, const double *x, double *dx, double *jac) {
    evaluate(d, x, dx, jac);
}

void model_calculate_values(ModelData *d) {
    const double *x = &d->real[VR_STATE0];
    model_derivatives(d, x, &d->real[VR_DER0]);
    wheel_speeds(d->real, cos(x[2]), sin(x[2]), x, &d->real[VR_w1]);
}
