/* The host program's command line: the link, then the controller's gains and limits and the
 * loop's settings as flags. The defaults are the Vanguard scenario's default controller
 * (preset pi-vanguard: Kp 2.89, Ki 1.877, one controller unit = 1 rad of fin, sign -1, fins
 * limited to 10 deg, 100 Hz, failsafe after 3 periods without a gyro sample or beyond 34 rad/s).
 */
#ifndef ARC_OPTIONS_H
#define ARC_OPTIONS_H

#include <stddef.h>
#include <stdint.h>

#include "arc_pid.h"

typedef struct {
    const char *link;
    double kp, ki, kd, tf;
    double limit_deg;   /* fin deflection limit */
    double unit_deg;    /* fin deflection of one controller output unit; 0: 1 rad */
    double reference;   /* roll-rate set point [rad/s] */
    double max_rate;    /* largest valid gyro reading [rad/s] */
    double slew_deg_s;  /* fin command slew limit; 0: none */
    double data_timeout_s, startup_timeout_s;
    int anti_windup;    /* ARC_AW_* */
    int sign;           /* +1 or -1 */
    int rate_hz, imu_rate_hz, stale_periods, fins;
    double limit_rad;      /* derived: limit_deg in rad */
    int64_t imu_period_ns; /* derived */
} arc_options_t;

/* Parse argv: 0 on success; 1 when the usage was asked for (it is in msg); -1 on an error,
 * described in msg with the flag it concerns. */
int arc_options_parse(arc_options_t *opt, int argc, char **argv, char *msg, size_t msg_len);

/* The loop's configuration from the options, in float as the law runs it. */
void arc_options_config(const arc_options_t *opt, arc_loop_config_t *cfg);

#endif /* ARC_OPTIONS_H */
