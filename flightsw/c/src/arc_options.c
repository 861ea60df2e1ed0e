/* The host program's command line; see include/arc_options.h. */
#include "arc_options.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define DEG_TO_RAD (3.14159265358979323846 / 180.0) /* as Python's math.radians */

static const char USAGE[] =
    "usage: arc-fsw-c LINK [options]\n"
    "\n"
    "The C roll-rate loop as a HIL flight computer: HIL_SENSOR in, fin commands out.\n"
    "LINK: udpout:HOST:PORT | udpin:HOST:PORT | tcp:HOST:PORT\n"
    "\n"
    "  --kp X, --ki X, --kd X   gains, controller units per rad/s, rad, rad/s^2\n"
    "                           (default 2.89, 1.877, 0)\n"
    "  --tf S                   derivative filter time constant (default 0)\n"
    "  --limit-deg DEG          fin deflection limit (default 10)\n"
    "  --anti-windup MODE       none | clamp | conditional (default conditional)\n"
    "  --sign S                 sign correction, 1 or -1 (default -1)\n"
    "  --unit-deg DEG           fin deflection of one controller unit (default 57.2958: 1 rad)\n"
    "  --reference RAD_S        roll-rate set point (default 0)\n"
    "  --rate-hz HZ             control rate (default 100)\n"
    "  --imu-rate-hz HZ         rate of the HIL_SENSOR samples (default 100)\n"
    "  --stale-periods N        failsafe after N periods without a gyro sample (default 3)\n"
    "  --max-rate RAD_S         failsafe on a gyro reading beyond this (default 34)\n"
    "  --slew-deg-s DEG_S       fin command slew limit, 0: none (default 0)\n"
    "  --fins N                 fins commanded, 1 to 32 (default 2)\n"
    "  --data-timeout S         error when no sample has come for S (default 2)\n"
    "  --startup-timeout S      error when no sample has come S after the start (default 30)\n";

typedef struct {
    const char *name;
    double *value;
    double lo, hi; /* the valid range, inclusive */
} real_flag_t;

typedef struct {
    const char *name;
    int *value;
    int lo, hi;
} int_flag_t;

static int parse_real(const char *name, const char *text, double lo, double hi, double *out,
                      char *msg, size_t msg_len)
{
    char *end;
    errno = 0;
    const double v = strtod(text, &end);
    if (end == text || *end != '\0' || errno == ERANGE || !isfinite(v) || v < lo || v > hi) {
        snprintf(msg, msg_len, "arc-fsw-c: %s: expected a number from %g to %g, got '%s'",
                 name, lo, hi, text);
        return -1;
    }
    *out = v;
    return 0;
}

static void defaults(arc_options_t *opt)
{
    memset(opt, 0, sizeof *opt);
    opt->kp = 2.89;
    opt->ki = 1.877;
    opt->limit_deg = 10.0;
    opt->max_rate = 34.0;
    opt->data_timeout_s = 2.0;
    opt->startup_timeout_s = 30.0;
    opt->anti_windup = ARC_AW_CONDITIONAL;
    opt->sign = -1;
    opt->rate_hz = 100;
    opt->imu_rate_hz = 100;
    opt->stale_periods = 3;
    opt->fins = 2;
}

int arc_options_parse(arc_options_t *opt, int argc, char **argv, char *msg, size_t msg_len)
{
    defaults(opt);
    const real_flag_t reals[] = {
        {"--kp", &opt->kp, -1e6, 1e6},          {"--ki", &opt->ki, -1e6, 1e6},
        {"--kd", &opt->kd, -1e6, 1e6},          {"--tf", &opt->tf, 0.0, 1e3},
        {"--limit-deg", &opt->limit_deg, 1e-3, 90.0},
        {"--unit-deg", &opt->unit_deg, 1e-6, 1e6},
        {"--reference", &opt->reference, -1e3, 1e3},
        {"--max-rate", &opt->max_rate, 1e-3, 1e6},
        {"--slew-deg-s", &opt->slew_deg_s, 0.0, 1e6},
        {"--data-timeout", &opt->data_timeout_s, 0.01, 1e6},
        {"--startup-timeout", &opt->startup_timeout_s, 0.01, 1e6},
    };
    const int_flag_t ints[] = {
        {"--sign", &opt->sign, -1, 1},          {"--rate-hz", &opt->rate_hz, 1, 10000},
        {"--imu-rate-hz", &opt->imu_rate_hz, 1, 100000},
        {"--stale-periods", &opt->stale_periods, 1, 1000}, {"--fins", &opt->fins, 1, 32},
    };
    for (int a = 1; a < argc; a++) {
        const char *arg = argv[a];
        if (strcmp(arg, "-h") == 0 || strcmp(arg, "--help") == 0) {
            snprintf(msg, msg_len, "%s", USAGE);
            return 1;
        }
        if (strncmp(arg, "--", 2) != 0) {
            if (opt->link != NULL) {
                snprintf(msg, msg_len, "arc-fsw-c: one link only, got '%s' and '%s'\n%s",
                         opt->link, arg, USAGE);
                return -1;
            }
            opt->link = arg;
            continue;
        }
        if (a + 1 >= argc) {
            snprintf(msg, msg_len, "arc-fsw-c: %s needs a value\n%s", arg, USAGE);
            return -1;
        }
        const char *value = argv[++a];
        int known = 0;
        for (size_t i = 0; i < sizeof reals / sizeof reals[0] && !known; i++) {
            if (strcmp(arg, reals[i].name) != 0)
                continue;
            known = 1;
            if (parse_real(arg, value, reals[i].lo, reals[i].hi, reals[i].value, msg,
                           msg_len) != 0)
                return -1;
        }
        for (size_t i = 0; i < sizeof ints / sizeof ints[0] && !known; i++) {
            if (strcmp(arg, ints[i].name) != 0)
                continue;
            known = 1;
            double v;
            if (parse_real(arg, value, ints[i].lo, ints[i].hi, &v, msg, msg_len) != 0)
                return -1;
            if (v != floor(v) || (ints[i].value == &opt->sign && v == 0.0)) {
                snprintf(msg, msg_len, "arc-fsw-c: %s: expected %s, got '%s'", arg,
                         ints[i].value == &opt->sign ? "1 or -1" : "a whole number", value);
                return -1;
            }
            *ints[i].value = (int)v;
        }
        if (!known && strcmp(arg, "--anti-windup") == 0) {
            known = 1;
            static const char *const modes[] = {"none", "clamp", "conditional"};
            opt->anti_windup = -1;
            for (int m = 0; m < 3; m++)
                if (strcmp(value, modes[m]) == 0)
                    opt->anti_windup = m; /* ARC_AW_NONE, ARC_AW_CLAMP, ARC_AW_CONDITIONAL */
            if (opt->anti_windup < 0) {
                snprintf(msg, msg_len, "arc-fsw-c: --anti-windup: expected none, clamp or "
                         "conditional, got '%s'", value);
                return -1;
            }
        }
        if (!known) {
            snprintf(msg, msg_len, "arc-fsw-c: unknown option %s\n%s", arg, USAGE);
            return -1;
        }
    }
    if (opt->link == NULL) {
        snprintf(msg, msg_len, "arc-fsw-c: no link given\n%s", USAGE);
        return -1;
    }
    if (opt->imu_rate_hz < opt->rate_hz) {
        snprintf(msg, msg_len, "arc-fsw-c: --imu-rate-hz %d is below the control rate %d",
                 opt->imu_rate_hz, opt->rate_hz);
        return -1;
    }
    opt->limit_rad = opt->limit_deg * DEG_TO_RAD;
    opt->imu_period_ns = 1000000000 / opt->imu_rate_hz;
    return 0;
}

void arc_options_config(const arc_options_t *opt, arc_loop_config_t *cfg)
{
    const double scale_rad = opt->unit_deg > 0.0 ? opt->unit_deg * DEG_TO_RAD : 1.0;
    memset(cfg, 0, sizeof *cfg);
    cfg->gains.kp = (float)opt->kp;
    cfg->gains.ki = (float)opt->ki;
    cfg->gains.kd = (float)opt->kd;
    cfg->gains.tf = (float)opt->tf;
    /* the limit in controller units, as flightsw.core.make_config computes it */
    cfg->limits.output_limit = (float)(opt->limit_rad / scale_rad);
    cfg->limits.anti_windup = opt->anti_windup;
    cfg->reference_rad_s = (float)opt->reference;
    cfg->sign = (float)opt->sign;
    cfg->output_scale_rad = (float)scale_rad;
    cfg->output_rate_rad_s = (float)(opt->slew_deg_s * DEG_TO_RAD);
    cfg->max_valid_rate_rad_s = (float)opt->max_rate;
    cfg->stale_periods = opt->stale_periods;
    cfg->control_period_ns = 1000000000 / opt->rate_hz;
}
