/* The roll-rate law and its control period; see include/arc_pid.h.
 *
 * Single precision throughout (the flight computer's FPU is single precision): constants
 * carry the f suffix and -Wdouble-promotion keeps double out. Each expression keeps the
 * Python law's order of operations, (a + b) + c where it writes a + b + c, so the two round
 * the same computation. */
#include "arc_pid.h"

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

static float saturate(float u, float limit)
{
    return u > limit ? limit : u < -limit ? -limit : u;
}

static float clamp(float x, float lo, float hi)
{
    x = x < lo ? lo : x; /* as Python's min(max(x, lo), hi) */
    return x > hi ? hi : x;
}

void arc_pid_step(const arc_pid_gains_t *gains, const arc_pid_limits_t *limits,
                  arc_pid_state_t *state, float reference, float measurement, float dt,
                  arc_pid_info_t *info)
{
    arc_pid_info_t scratch;
    if (info == NULL)
        info = &scratch;
    memset(info, 0, sizeof *info);
    const float error = reference - measurement;
    info->error = error;
    if (!(isfinite(error) && isfinite(dt) && dt > 0.0f))
        return;

    const float p = gains->kp * error;
    float d = 0.0f; /* the first step after a start or a failsafe: no derivative kick */
    if (state->started)
        d = (gains->tf * state->derivative + gains->kd * (error - state->prev_error)) /
            (gains->tf + dt);
    if (!(isfinite(p) && isfinite(d)))
        return; /* a term beyond float range would poison the filter state for good */

    const float lim = limits->output_limit;
    float i_new = state->integrator + gains->ki * error * dt;
    if (limits->anti_windup != ARC_AW_NONE)
        i_new = saturate(i_new, lim);
    if (limits->anti_windup == ARC_AW_CONDITIONAL) {
        const float u_try = p + i_new + d;
        if ((u_try > lim && i_new > state->integrator) ||
            (u_try < -lim && i_new < state->integrator))
            i_new = state->integrator; /* saturated: the integrator may only shrink */
    }
    if (!isfinite(i_new))
        i_new = state->integrator;
    const float u_raw = p + i_new + d;
    const float u = saturate(u_raw, lim);

    state->integrator = i_new;
    state->derivative = d;
    state->prev_error = error;
    state->output = u;
    state->started = 1;
    info->p = p;
    info->i = i_new;
    info->d = d;
    info->output_raw = u_raw;
    info->output = u;
    info->saturated = u != u_raw;
    info->valid = 1;
}

void arc_loop_init(arc_loop_state_t *state)
{
    memset(state, 0, sizeof *state);
    state->last_t_ns = -1;
}

/* periods without a sample, counted on; it stops at INT32_MAX (248 days at 100 Hz) */
static int32_t one_more(int32_t periods)
{
    return periods < INT32_MAX ? periods + 1 : periods;
}

static int32_t failsafe_of(const arc_loop_config_t *cfg, const arc_loop_state_t *state,
                           int32_t has_sample, float measurement)
{
    if (!has_sample)
        return one_more(state->stale_periods) >= cfg->stale_periods ? ARC_FS_STALE
                                                                    : ARC_FS_NONE;
    if (!isfinite(measurement))
        return ARC_FS_NOT_FINITE;
    if (fabsf(measurement) > cfg->max_valid_rate_rad_s)
        return ARC_FS_OVER_RANGE;
    return ARC_FS_NONE;
}

float arc_loop_step(const arc_loop_config_t *cfg, arc_loop_state_t *state, int32_t has_sample,
                    int64_t t_ns, float roll_rate_rad_s, arc_loop_info_t *info)
{
    arc_loop_info_t scratch;
    if (info == NULL)
        info = &scratch;
    memset(info, 0, sizeof *info);
    const float measurement = has_sample ? roll_rate_rad_s : NAN;
    const int32_t why = failsafe_of(cfg, state, has_sample, measurement);
    info->measurement_rad_s = measurement;
    info->pid.error = NAN;
    info->pid.i = state->pid.integrator;
    state->steps += 1;

    if (!has_sample && why == ARC_FS_NONE) {
        /* no new data, not yet a failsafe: hold the last command, leave the law alone */
        state->stale_periods = one_more(state->stale_periods);
        info->fin_rad = state->fin_rad;
        info->failsafe = state->failsafe;
        return state->fin_rad;
    }
    if (why != ARC_FS_NONE) {
        info->status = state->failsafe == ARC_FS_NONE ? ARC_STATUS_FAILSAFE : ARC_STATUS_NONE;
        state->stale_periods = has_sample ? 0 : one_more(state->stale_periods);
        state->failsafe = why;
        state->invalid_samples += has_sample != 0;
        state->fin_rad = 0.0f;
        info->failsafe = why;
        return 0.0f;
    }

    if (state->failsafe != ARC_FS_NONE) { /* good data again: resume without a kick */
        info->status = ARC_STATUS_CLEARED;
        state->pid.started = 0;
        state->last_t_ns = -1;
        state->failsafe = ARC_FS_NONE;
    }
    /* 1e9f is exact in float: dt has the two roundings of the conversion and the division */
    const float nominal = (float)cfg->control_period_ns / 1e9f;
    float dt = nominal;
    if (state->last_t_ns >= 0)
        dt = clamp((float)(t_ns - state->last_t_ns) / 1e9f, 0.5f * nominal, 2.0f * nominal);
    arc_pid_step(&cfg->gains, &cfg->limits, &state->pid, cfg->reference_rad_s, measurement, dt,
                 &info->pid);
    float fin = cfg->sign * info->pid.output * cfg->output_scale_rad;
    if (cfg->output_rate_rad_s != 0.0f) {
        const float step = cfg->output_rate_rad_s * dt;
        fin = clamp(fin, state->fin_rad - step, state->fin_rad + step);
    }
    state->last_t_ns = t_ns;
    state->stale_periods = 0;
    state->fin_rad = fin;
    info->dt_s = dt;
    info->fin_rad = fin;
    return fin;
}

int32_t arc_pid_abi_version(void)
{
    return ARC_PID_ABI_VERSION;
}
