/*
 * MWMR plant model: the interface between the physics (model.c) and the generic
 * FMI 2.0 layer (fmi2_layer.c).  See docs/design.md §2 (physics) and 3 (FMU contract).
 *
 * Every Real variable lives in ModelData.real[] at the index equal to its value
 * reference; every Integer variable in ModelData.integer[].  The continuous states
 * occupy a contiguous block starting at VR_STATE0, their derivatives the block starting
 * at VR_DER0, in the same order.  modelDescription.xml must use these value references
 * (the tests check that every variable there reads back its declared start value).
 */
#ifndef MWMR_MODEL_H
#define MWMR_MODEL_H

#include <stddef.h>

#define MODEL_IDENTIFIER "MWMR"
/* must equal the guid attribute in modelDescription.xml (build.py checks this) */
#define MODEL_GUID "{6d9157db-4380-4ed7-9d56-179535b5b70a}"

/* Real value references */
enum {
    /* continuous states (outputs) */
    VR_x, VR_y, VR_phi, VR_vx, VR_vy, VR_vphi,
    VR_theta1, VR_theta2, VR_theta3, VR_theta4,
    /* their derivatives (locals), same order */
    VR_der_x, VR_der_y, VR_der_phi, VR_der_vx, VR_der_vy, VR_der_vphi,
    VR_der_theta1, VR_der_theta2, VR_der_theta3, VR_der_theta4,
    /* wheel speeds (outputs) */
    VR_w1, VR_w2, VR_w3, VR_w4,
    /* inputs: wheel torques and body-frame velocity disturbance (eq. 23-24) */
    VR_tau1, VR_tau2, VR_tau3, VR_tau4, VR_fx, VR_fy, VR_fw,
    /* parameters */
    VR_m, VR_Jz, VR_Jw, VR_D_theta, VR_fc1, VR_fc2, VR_fc3, VR_fc4,
    VR_r, VR_L, VR_l, VR_w_eps, VR_h_max,
    VR_x0, VR_y0, VR_phi0, VR_vx0, VR_vy0, VR_vphi0,
    /* appended, so the value references above stay those of earlier FMUs */
    VR_rel_tol, VR_fs, VR_w_s,
    N_REAL
};

/* Integer value references */
enum { VR_model_variant, N_INTEGER };

#define VR_STATE0 VR_x
#define VR_DER0 VR_der_x
#define N_STATES 10
/* The states the derivatives depend on: phi, vx, vy, vphi (x, y and the wheel angles are
   integrals of them and feed nothing back).  The Jacobian has these N_DENSE columns only. */
#define DENSE0 2
#define N_DENSE 4

/* Longest integration sub-step the Co-Simulation doStep may take (parameter h_max). */
#define MODEL_MAX_STEP(d) ((d)->real[VR_h_max])
/* Relative tolerance of the Co-Simulation step-size control; 0: fixed-step RK4 (rel_tol). */
#define MODEL_REL_TOL(d) ((d)->real[VR_rel_tol])

/* How a variable may be set (FMI 2.0 spec, section 2.2.7 / table of fmi2SetXXX). */
typedef enum {
    KIND_PARAMETER,     /* causality=parameter, variability=fixed, initial=exact */
    KIND_INPUT,         /* causality=input, continuous */
    KIND_STATE_EXACT,   /* output state with initial=exact (settable before init) */
    KIND_STATE_CALC,    /* output state, initial=calculated from a start parameter */
    KIND_CALCULATED     /* output / local, initial=calculated (never settable) */
} VarKind;

typedef struct {
    const char *name;
    VarKind kind;
    double start;       /* ignored for calculated variables */
} VarInfo;

extern const VarInfo model_real_vars[N_REAL];
extern const VarInfo model_integer_vars[N_INTEGER];

typedef struct {
    double real[N_REAL];
    int integer[N_INTEGER];
} ModelData;

/* Fill all variables with their start values. */
void model_set_start_values(ModelData *d);

/* Initial states from the start parameters x0..vphi0 (called before/at initialization). */
void model_initial_states(ModelData *d);

/* Check the parameters; 0 if valid, else writes a message naming the problem. */
int model_check_parameters(const ModelData *d, char *msg, size_t len);

/* dx = f(x, inputs, parameters) for the 10 states (docs/design.md §2). */
void model_derivatives(const ModelData *d, const double *x, double *dx);

/* dx = f(x) as model_derivatives, and jac = df/dx restricted to the N_DENSE columns of the
   states DENSE0..DENSE0 + N_DENSE - 1, row-major: jac[i * N_DENSE + j] = d dx[i] / d x[DENSE0 + j]
   (every other column of df/dx is zero).  For the linearly implicit step of doStep (§3.3). */
void model_jacobian(const ModelData *d, const double *x, double *dx, double *jac);

/* Update the calculated variables (wheel speeds, derivatives) from the current states. */
void model_calculate_values(ModelData *d);

#endif /* MWMR_MODEL_H */
