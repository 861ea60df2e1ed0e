/* The roll-rate controller of the flight computer, in C99 and single precision.
 *
 * The same law as flightsw/controller.py (pid_step) and the same control period as
 * flightsw/core.py (control_step), rewritten from the thesis's C++ port with its defects
 * fixed: no globals and no clock reads (time comes in with the sample), output saturation,
 * anti-windup, the derivative filter of the transfer function
 *
 *     C(s) = Kp + Ki / s + Kd s / (Tf s + 1)
 *
 * discretised by backward Euler,
 *
 *     I_k = I_{k-1} + Ki e_k dt
 *     D_k = (Tf D_{k-1} + Kd (e_k - e_{k-1})) / (Tf + dt)
 *
 * and the failsafe on a stale, non-finite or out-of-range gyro. Every operation is in float,
 * in the order the Python law computes it, so the two agree to float32 rounding (see
 * tests/float32_bound.py for the bound).
 *
 * ABI: plain structs of float, int32_t and int64_t fields in this order (flightsw/c_law.py
 * mirrors them with ctypes); flags are int32_t 0 or 1. ARC_PID_ABI_VERSION changes whenever a
 * struct or a signature does.
 */
#ifndef ARC_PID_H
#define ARC_PID_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define ARC_PID_ABI_VERSION 1

/* limits.anti_windup */
enum {
    ARC_AW_NONE = 0,        /* integrate always (the thesis's loop; winds up) */
    ARC_AW_CLAMP = 1,       /* the integral term is held within the output limit */
    ARC_AW_CONDITIONAL = 2  /* and while saturated it may only move back towards the range */
};

/* loop state.failsafe, info.failsafe: why the fins are held neutral */
enum {
    ARC_FS_NONE = 0,
    ARC_FS_STALE = 1,      /* stale_periods control periods without a gyro sample */
    ARC_FS_NOT_FINITE = 2, /* the gyro read NaN or infinity */
    ARC_FS_OVER_RANGE = 3  /* |rate| > max_valid_rate_rad_s: a gyro at its rail */
};

/* loop info.status: what changed in this period, for a STATUSTEXT */
enum {
    ARC_STATUS_NONE = 0,
    ARC_STATUS_FAILSAFE = 1, /* the failsafe was entered */
    ARC_STATUS_CLEARED = 2   /* good data again: control resumed */
};

typedef struct {
    float kp; /* controller units per rad/s */
    float ki; /* controller units per rad */
    float kd; /* controller units per rad/s^2 */
    float tf; /* derivative filter time constant [s]; 0: the plain backward difference */
} arc_pid_gains_t;

typedef struct {
    float output_limit;  /* |u| <= output_limit [controller units], > 0 */
    int32_t anti_windup; /* ARC_AW_* */
} arc_pid_limits_t;

/* In the spirit of the thesis's st_servo_pid_data_t: everything the law keeps between steps,
 * held by the caller. */
typedef struct {
    float integrator; /* the integral term I, already multiplied by Ki [controller units] */
    float derivative; /* the filtered derivative term D [controller units] */
    float prev_error; /* e of the last valid step [rad/s] */
    float output;     /* last saturated output [controller units] */
    int32_t started;  /* 0 until the first valid step: no derivative kick */
} arc_pid_state_t;

/* What one step computed, as flightsw.controller.PidInfo. */
typedef struct {
    float error;      /* reference - measurement [rad/s] */
    float p, i, d;    /* the three terms [controller units] */
    float output_raw; /* p + i + d before saturation */
    float output;     /* saturated output */
    int32_t saturated;
    int32_t valid; /* 0: a non-finite input (or term), dt <= 0; state unchanged, output 0 */
} arc_pid_info_t;

/* One step of the law: the new state replaces *state, the terms go to *info (which may be
 * NULL). Reads nothing but its arguments. A non-finite reference, measurement or dt, a
 * dt <= 0, or a proportional or derivative term beyond float range leaves *state unchanged
 * and gives output 0 with valid = 0; a non-finite integrator update is discarded. */
void arc_pid_step(const arc_pid_gains_t *gains, const arc_pid_limits_t *limits,
                  arc_pid_state_t *state, float reference, float measurement, float dt,
                  arc_pid_info_t *info);

/* The control period around the law: flightsw.core.control_step without gain schedules
 * and open-loop fins. The gyro's axis and unit conversion is the caller's: the measurement
 * is the body roll rate in rad/s. */
typedef struct {
    arc_pid_gains_t gains;
    arc_pid_limits_t limits;
    float reference_rad_s;
    float sign;                 /* sign correction: fin = sign * u * output_scale_rad, +-1 */
    float output_scale_rad;     /* fin deflection of one controller output unit [rad] */
    float output_rate_rad_s;    /* fin command slew limit [rad/s]; 0: none */
    float max_valid_rate_rad_s; /* failsafe on a reading beyond this [rad/s] */
    int32_t stale_periods;      /* failsafe after this many periods without a sample, >= 1 */
    int64_t control_period_ns;  /* nominal period; dt is clamped to [0.5, 2] of it */
} arc_loop_config_t;

typedef struct {
    arc_pid_state_t pid;
    int64_t last_t_ns;        /* time of the last sample used; -1 before the first and after
                                 a failsafe (dt restarts from the nominal period) */
    uint32_t steps;           /* periods run */
    uint32_t invalid_samples; /* samples that put or kept the fins in the failsafe */
    int32_t stale_periods;    /* periods in a row without a sample */
    int32_t failsafe;         /* ARC_FS_*: why the fins are neutral; ARC_FS_NONE in control */
    float fin_rad;            /* last command [rad] */
} arc_loop_state_t;

typedef struct {
    arc_pid_info_t pid;      /* what the law computed; pid.valid = 0 when it did not run */
    float measurement_rad_s; /* the sample's roll rate, NaN without one */
    float dt_s;              /* the clamped dt the law ran with (0 when it did not) */
    float fin_rad;           /* the command of this period [rad] */
    int32_t failsafe;        /* ARC_FS_* in force after this period */
    int32_t status;          /* ARC_STATUS_*: what changed */
} arc_loop_info_t;

/* The state before the first period. */
void arc_loop_init(arc_loop_state_t *state);

/* Run one control period at t_ns: with a sample (has_sample != 0) of roll rate
 * roll_rate_rad_s, or without one when none came this period. Returns the fin command [rad].
 * A non-finite or out-of-range reading, or stale_periods periods without a sample, put the
 * fins to neutral in that same period and freeze the controller; the first good sample after
 * resumes without a kick (integrator kept, dt from the nominal period, derivative from 0). */
float arc_loop_step(const arc_loop_config_t *cfg, arc_loop_state_t *state, int32_t has_sample,
                    int64_t t_ns, float roll_rate_rad_s, arc_loop_info_t *info);

/* ARC_PID_ABI_VERSION of the compiled library, for a binding to check. */
int32_t arc_pid_abi_version(void);

#ifdef __cplusplus
}
#endif

#endif /* ARC_PID_H */
