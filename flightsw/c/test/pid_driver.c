/* The law and its control period driven by text on stdin, for tests that run them outside
 * Python (under the sanitizers). One request a line, one answer a line, numbers in C's hex
 * float notation (Python's float.hex) so nothing is lost either way:
 *
 *   pid KP KI KD TF LIMIT MODE  I D EP OUT STARTED  REF MEAS DT
 *     -> I D EP OUT STARTED  ERROR P I D RAW OUT SATURATED VALID
 *   cfg KP KI KD TF LIMIT MODE  REF SIGN SCALE SLEW MAX_RATE STALE_PERIODS PERIOD_NS
 *     -> ok                         (and the loop state starts afresh)
 *   step HAS_SAMPLE T_NS RATE
 *     -> FIN FAILSAFE STATUS DT  I D EP OUT STARTED  ERROR P I D RAW OUT SATURATED VALID
 *
 * A line it cannot read is answered "error LINE_NUMBER: ..." on stdout, and the driver goes on.
 */
#define _POSIX_C_SOURCE 200809L

#include <inttypes.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "arc_pid.h"

#define MAX_FIELDS 16

static int split(char *line, char **fields)
{
    int n = 0;
    for (char *tok = strtok(line, " \t\r\n"); tok != NULL && n < MAX_FIELDS;
         tok = strtok(NULL, " \t\r\n"))
        fields[n++] = tok;
    return n;
}

static int number(const char *text, double *out)
{
    char *end;
    *out = strtod(text, &end);
    return end != text && *end == '\0';
}

static int numbers(char **fields, int n, double *out)
{
    for (int i = 0; i < n; i++)
        if (!number(fields[i], &out[i]))
            return 0;
    return 1;
}

static void gains_limits(const double *v, arc_pid_gains_t *g, arc_pid_limits_t *lim)
{
    g->kp = (float)v[0];
    g->ki = (float)v[1];
    g->kd = (float)v[2];
    g->tf = (float)v[3];
    lim->output_limit = (float)v[4];
    lim->anti_windup = (int32_t)v[5];
}

static void print_pid(const arc_pid_state_t *s, const arc_pid_info_t *info)
{
    printf("%a %a %a %a %d  %a %a %a %a %a %a %d %d", (double)s->integrator,
           (double)s->derivative, (double)s->prev_error, (double)s->output, (int)s->started,
           (double)info->error, (double)info->p, (double)info->i, (double)info->d,
           (double)info->output_raw, (double)info->output, (int)info->saturated,
           (int)info->valid);
}

int main(void)
{
    char line[1024];
    char *f[MAX_FIELDS];
    double v[MAX_FIELDS];
    arc_loop_config_t cfg;
    arc_loop_state_t state;
    int have_cfg = 0;
    long line_no = 0;
    memset(&cfg, 0, sizeof cfg);
    arc_loop_init(&state);
    while (fgets(line, sizeof line, stdin) != NULL) {
        line_no++;
        const int n = split(line, f);
        if (n == 15 && strcmp(f[0], "pid") == 0 && numbers(f + 1, 14, v)) {
            arc_pid_gains_t g;
            arc_pid_limits_t lim;
            gains_limits(v, &g, &lim);
            arc_pid_state_t s = {(float)v[6], (float)v[7], (float)v[8], (float)v[9],
                                 (int32_t)v[10]};
            arc_pid_info_t info;
            arc_pid_step(&g, &lim, &s, (float)v[11], (float)v[12], (float)v[13], &info);
            print_pid(&s, &info);
            printf("\n");
        } else if (n == 14 && strcmp(f[0], "cfg") == 0 && numbers(f + 1, 13, v)) {
            gains_limits(v, &cfg.gains, &cfg.limits);
            cfg.reference_rad_s = (float)v[6];
            cfg.sign = (float)v[7];
            cfg.output_scale_rad = (float)v[8];
            cfg.output_rate_rad_s = (float)v[9];
            cfg.max_valid_rate_rad_s = (float)v[10];
            cfg.stale_periods = (int32_t)v[11];
            cfg.control_period_ns = (int64_t)strtoll(f[13], NULL, 10);
            arc_loop_init(&state);
            have_cfg = 1;
            printf("ok\n");
        } else if (n == 4 && strcmp(f[0], "step") == 0 && have_cfg && numbers(f + 1, 3, v)) {
            arc_loop_info_t info;
            const float fin = arc_loop_step(&cfg, &state, (int32_t)v[0],
                                            (int64_t)strtoll(f[2], NULL, 10), (float)v[2],
                                            &info);
            printf("%a %d %d %a  ", (double)fin, (int)info.failsafe, (int)info.status,
                   (double)info.dt_s);
            print_pid(&state.pid, &info.pid);
            printf("\n");
        } else {
            printf("error %ld: cannot read this request\n", line_no);
        }
        fflush(stdout);
    }
    return 0;
}
