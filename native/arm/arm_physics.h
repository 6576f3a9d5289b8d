/*
 * The flexible-joint arm's physics, written once in C: the C twin of the laws of
 * plant_fmu/model.py (docs/model.md section 1), shared by the native models that need them,
 * ArmPlantC (armplant/model.c: the equations of motion) and TSPDCControllerC (tspdc/model.c:
 * the premises' stiffness and friction secant).
 *
 * What is here: the parameter set ArmParams (model.py::ArmParams), its start values from the
 * START_ macros of model_vars.h, its table and check (model.py::PARAMETER_INFO, _POSITIVE,
 * check_parameters, in their order and words), and the laws of model.py::bind (gearbox
 * stiffness and torque, Stribeck level, friction torque and secant). Every law does the same
 * floating-point operations in the same order as its Python twin, so a model built on it stays
 * bit-identical to its Python FMU (with -ffp-contract=off, no -ffast-math, the same libm exp and
 * tanh; tests/test_c_plant.py and tests/test_c_controller.py hold both to it).
 *
 * A model file includes it as "arm/arm_physics.h" after "fmi2/fmi2_model.h" (the sources/ root
 * is on the include path, as for the layer). It needs the 13 parameters J_motor … v_eps in
 * model_vars.h (VR_, START_ and UNIT_ macros), which a twin with these variables gives.
 * Everything is static: each model file gets its own copy, nothing is exported.
 */
#ifndef ARM_PHYSICS_H
#define ARM_PHYSICS_H

#include <math.h>
#include <stddef.h>
#include <stdio.h>

#include "fmi2/fmi2_model.h"

/* ------------------------------------------------------------------ parameters */

/* model.py::ArmParams (SI units: kg.m2, N.m/rad, N.m.s/rad, N.m/rad3, N.m, rad/s). */
typedef struct {
    double J_motor, J_gear, J_arm, K_arm, d_gb, d_arm, k_gb1, k_gb3, F_c, F_s, v_s, F_v, v_eps;
} ArmParams;

/* The start values of the twin's parameters (model_vars.h). */
static inline void arm_params_start(ArmParams *p)
{
    p->J_motor = START_J_motor;
    p->J_gear = START_J_gear;
    p->J_arm = START_J_arm;
    p->K_arm = START_K_arm;
    p->d_gb = START_d_gb;
    p->d_arm = START_d_arm;
    p->k_gb1 = START_k_gb1;
    p->k_gb3 = START_k_gb3;
    p->F_c = START_F_c;
    p->F_s = START_F_s;
    p->v_s = START_v_s;
    p->F_v = START_F_v;
    p->v_eps = START_v_eps;
}

/* The storage of the parameter with value reference vr in p, or NULL if vr names none. */
static inline double *arm_param_slot(ArmParams *p, fmi2ValueReference vr)
{
    switch (vr) {
    case VR_J_motor: return &p->J_motor;
    case VR_J_gear: return &p->J_gear;
    case VR_J_arm: return &p->J_arm;
    case VR_K_arm: return &p->K_arm;
    case VR_d_gb: return &p->d_gb;
    case VR_d_arm: return &p->d_arm;
    case VR_k_gb1: return &p->k_gb1;
    case VR_k_gb3: return &p->k_gb3;
    case VR_F_c: return &p->F_c;
    case VR_F_s: return &p->F_s;
    case VR_v_s: return &p->v_s;
    case VR_F_v: return &p->F_v;
    case VR_v_eps: return &p->v_eps;
    default: return NULL;
    }
}

typedef struct {
    const char *name;
    const char *unit;
    size_t offset;
    int positive;
} ArmParamInfo;

#define ARM_PARAM(n, pos) {#n, UNIT_##n, offsetof(ArmParams, n), pos}
/* The order and the strictly positive ones are those of model.py (PARAMETER_INFO, _POSITIVE). */
static const ArmParamInfo ARM_PARAMS[] = {
    ARM_PARAM(J_motor, 1), ARM_PARAM(J_gear, 1), ARM_PARAM(J_arm, 1), ARM_PARAM(K_arm, 0),
    ARM_PARAM(d_gb, 0),    ARM_PARAM(d_arm, 0),  ARM_PARAM(k_gb1, 0), ARM_PARAM(k_gb3, 0),
    ARM_PARAM(F_c, 0),     ARM_PARAM(F_s, 0),    ARM_PARAM(v_s, 1),   ARM_PARAM(F_v, 0),
    ARM_PARAM(v_eps, 1),
};
#undef ARM_PARAM
#define ARM_N_PARAMS (sizeof ARM_PARAMS / sizeof ARM_PARAMS[0])

/* model.py::check_parameters: the first non-physical parameter in its words into msg (n bytes)
 * and 1, or 0 if none. */
static inline int arm_check_parameters(const ArmParams *p, char *msg, size_t n)
{
    char r[40];
    size_t i;
    for (i = 0; i < ARM_N_PARAMS; ++i) {
        const double v = *(const double *)((const char *)p + ARM_PARAMS[i].offset);
        fmi2_py_repr(v, r, sizeof r);
        if (!isfinite(v)) {
            snprintf(msg, n, "parameter %s must be finite, got %s", ARM_PARAMS[i].name, r);
            return 1;
        }
        if (ARM_PARAMS[i].positive && v <= 0.0) {
            snprintf(msg, n, "parameter %s must be > 0 %s, got %s", ARM_PARAMS[i].name, ARM_PARAMS[i].unit, r);
            return 1;
        }
        if (!ARM_PARAMS[i].positive && v < 0.0) {
            snprintf(msg, n, "parameter %s must be >= 0 %s, got %s", ARM_PARAMS[i].name, ARM_PARAMS[i].unit, r);
            return 1;
        }
    }
    return 0;
}

/* ------------------------------------------------------------------ laws (model.py::bind) */

/* gearbox_stiffness: the secant stiffness K_gb(delta) = k_gb1 + k_gb3 delta^2 (N.m/rad), delta in rad. */
static inline double arm_gearbox_stiffness(const ArmParams *p, double delta)
{
    return p->k_gb1 + p->k_gb3 * delta * delta;
}

/* gearbox_torque: the spring torque K_gb(delta) delta (N.m). */
static inline double arm_gearbox_torque(const ArmParams *p, double delta)
{
    return arm_gearbox_stiffness(p, delta) * delta;
}

/* stribeck_level: F_c + (F_s - F_c) exp(-(omega/v_s)^2) (N.m), omega in rad/s. */
static inline double arm_stribeck_level(const ArmParams *p, double omega)
{
    const double r = omega / p->v_s;
    return p->F_c + (p->F_s - p->F_c) * exp(-r * r);
}

/* friction_torque: tau_f(omega) = level tanh(omega/v_eps) + F_v omega (N.m). */
static inline double arm_friction_torque(const ArmParams *p, double omega)
{
    return arm_stribeck_level(p, omega) * tanh(omega / p->v_eps) + p->F_v * omega;
}

/* friction_secant: K_f(omega) = tau_f(omega)/omega (N.m.s/rad), with model.py's series of
 * tanh(s)/s near s = omega/v_eps = 0 (so F_s/v_eps + F_v at omega = 0). */
static inline double arm_friction_secant(const ArmParams *p, double omega)
{
    const double s = omega / p->v_eps;
    const double tanh_over_s = fabs(s) > 1e-4 ? tanh(s) / s : 1.0 - s * s / 3.0;
    return arm_stribeck_level(p, omega) * tanh_over_s / p->v_eps + p->F_v;
}

#endif /* ARM_PHYSICS_H */
