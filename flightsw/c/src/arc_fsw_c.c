/* arc-fsw-c: the C roll-rate loop as a hardware-in-the-loop flight computer on a UDP or TCP
 * MAVLink link, speaking the protocol of flightsw/serial_link.py (bridge/wire/hil_protocol.py).
 *
 * Down come HIL_SENSOR (body axes FRD, SI units, time_usec = the sample's simulated time; the
 * roll rate is xgyro) and STATUSTEXT; up go HEARTBEAT at 1 Hz by the wall clock from the
 * start, and for every control-period sample, at once, ACTUATOR_OUTPUT_STATUS (time_usec =
 * the sample answered, actuator[i] = fin i [rad]) and SERVO_OUTPUT_RAW, plus a STATUSTEXT when
 * the failsafe is entered or cleared. A timer stands in for a sample that has not come 1.5
 * periods after the last one, so the stale-gyro failsafe acts as on the vehicle. The bridge's
 * STATUSTEXT "arc-sitl: flight over" ends the flight: the counters go up as NAMED_VALUE_INT,
 * then "done", and a JSON report goes to stdout. */
#define _POSIX_C_SOURCE 200809L

#include <errno.h>
#include <inttypes.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include <common/mavlink.h>

#include "arc_link.h"
#include "arc_options.h"
#include "arc_pid.h"

#define END_TEXT "arc-sitl: flight over"
#define PEER_DONE "done"
#define STALE_FACTOR 1.5 /* a sample later than this many periods after the last is missing */
#define SYSTEM_ID 1
#define COMPONENT_ID MAV_COMP_ID_AUTOPILOT1
#define MAX_SOURCES 8

typedef struct {
    uint32_t samples, lost, dup, ooo, bad_samples, seq_gaps, bad_frames, not_accepted;
    uint32_t steps, timer_steps, failsafes, heartbeats;
} counters_t;

typedef struct {
    uint8_t sysid, compid, seq;
} source_seq_t;

typedef struct {
    arc_options_t opt;
    arc_loop_config_t cfg;
    arc_loop_state_t state;
    arc_link_t link;
    counters_t n;
    source_seq_t sources[MAX_SOURCES];
    int n_sources;
    int64_t last_seq;        /* IMU sample number of the last sample used, -1: none yet */
    int64_t last_cycle_t_ns; /* time of the last control period run, -1: none yet */
    double deadline;         /* wall time by which the next sample is due; 0: no timer yet */
    int flight_over;
} fsw_t;

static volatile sig_atomic_t stop_signal = 0;

static void on_signal(int sig)
{
    stop_signal = sig;
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

/* Frames are packed on channel 0, whose sequence number the MAVLink library keeps. */
static size_t put(const mavlink_message_t *msg, uint8_t *buf)
{
    return mavlink_msg_to_send_buffer(buf, msg);
}

static void send_heartbeat(fsw_t *f)
{
    mavlink_message_t msg;
    uint8_t buf[MAVLINK_MAX_PACKET_LEN];
    mavlink_msg_heartbeat_pack_chan(SYSTEM_ID, COMPONENT_ID, MAVLINK_COMM_0, &msg,
                                    MAV_TYPE_ROCKET, MAV_AUTOPILOT_GENERIC,
                                    MAV_MODE_FLAG_SAFETY_ARMED |
                                        MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                    0, MAV_STATE_ACTIVE);
    arc_link_write(&f->link, buf, put(&msg, buf));
    f->n.heartbeats++;
}

static uint16_t pwm_us(float fin_rad, double max_rad)
{
    double x = (double)fin_rad / max_rad;
    x = x < -1.0 ? -1.0 : x > 1.0 ? 1.0 : x;
    return (uint16_t)lrint(1500.0 + 500.0 * x); /* half to even, as Python's round */
}

static void status_text(const fsw_t *f, const arc_loop_info_t *info, char *text, size_t len)
{
    if (info->status == ARC_STATUS_CLEARED) {
        snprintf(text, len, "FAILSAFE cleared: control resumed");
    } else if (info->failsafe == ARC_FS_STALE) {
        snprintf(text, len, "FAILSAFE no gyro for %d periods: fins neutral",
                 (int)f->cfg.stale_periods);
    } else if (info->failsafe == ARC_FS_NOT_FINITE) {
        snprintf(text, len, "FAILSAFE gyro not finite: fins neutral");
    } else {
        snprintf(text, len, "FAILSAFE gyro %+.0f rad/s over range: fins neutral",
                 (double)info->measurement_rad_s);
    }
}

/* One control period: run the law, answer at once. */
static void cycle(fsw_t *f, int has_sample, int64_t t_ns, float roll_rate_rad_s)
{
    arc_loop_info_t info;
    const float fin = arc_loop_step(&f->cfg, &f->state, has_sample, t_ns, roll_rate_rad_s,
                                    &info);
    float actuators[32] = {0};
    uint16_t servo[8] = {0};
    for (int i = 0; i < f->opt.fins; i++) {
        actuators[i] = fin;
        if (i < 8)
            servo[i] = pwm_us(fin, f->opt.limit_rad);
    }
    mavlink_message_t msg;
    uint8_t buf[3 * MAVLINK_MAX_PACKET_LEN];
    size_t len = 0;
    const uint64_t t_us = (uint64_t)(t_ns / 1000);
    mavlink_msg_actuator_output_status_pack_chan(SYSTEM_ID, COMPONENT_ID, MAVLINK_COMM_0, &msg,
                                                 t_us, (uint32_t)((1ull << f->opt.fins) - 1),
                                                 actuators);
    len += put(&msg, buf + len);
    mavlink_msg_servo_output_raw_pack_chan(
        SYSTEM_ID, COMPONENT_ID, MAVLINK_COMM_0, &msg, (uint32_t)t_us, 0, servo[0], servo[1],
        servo[2], servo[3], servo[4], servo[5], servo[6], servo[7], 0, 0, 0, 0, 0, 0, 0, 0);
    len += put(&msg, buf + len);
    if (info.status != ARC_STATUS_NONE) {
        char text[64];
        status_text(f, &info, text, sizeof text);
        const int entered = info.status == ARC_STATUS_FAILSAFE;
        char field[50] = {0}; /* STATUSTEXT's text: 50 characters, no terminator when full */
        memcpy(field, text, strlen(text) < sizeof field ? strlen(text) : sizeof field);
        mavlink_msg_statustext_pack_chan(SYSTEM_ID, COMPONENT_ID, MAVLINK_COMM_0, &msg,
                                         entered ? MAV_SEVERITY_CRITICAL : MAV_SEVERITY_INFO,
                                         field, 0, 0);
        len += put(&msg, buf + len);
        f->n.failsafes += entered;
        fprintf(stderr, "arc-fsw-c: %s at %.2f s\n", text, (double)t_ns * 1e-9);
    }
    arc_link_write(&f->link, buf, len);
    f->n.steps++;
    f->last_cycle_t_ns = t_ns;
    const double period = (double)f->cfg.control_period_ns * 1e-9;
    f->deadline = has_sample ? now_s() + STALE_FACTOR * period : f->deadline + period;
}

static void on_hil_sensor(fsw_t *f, const mavlink_message_t *msg)
{
    /* decoded by copy: the library's field getters read the payload in place, unaligned */
    mavlink_hil_sensor_t hil;
    mavlink_msg_hil_sensor_decode(msg, &hil);
    const uint64_t t_us = hil.time_usec;
    const int64_t imu_ns = f->opt.imu_period_ns;
    f->n.samples++;
    if (t_us > (uint64_t)(INT64_MAX - imu_ns) / 2000u) { /* centuries: not a sample time */
        f->n.bad_samples++;
        return;
    }
    /* the bridge cuts the sample's time to whole microseconds: take the nearest sample */
    const int64_t seq = (2 * (int64_t)t_us * 1000 + imu_ns) / (2 * imu_ns);
    if (seq == f->last_seq) {
        f->n.dup++;
        return;
    }
    if (seq < f->last_seq) {
        f->n.ooo++;
        return;
    }
    if (f->last_seq >= 0)
        f->n.lost += (uint32_t)(seq - f->last_seq - 1);
    f->last_seq = seq;
    const int64_t t_ns = seq * imu_ns;
    if (t_ns % f->cfg.control_period_ns == 0)
        cycle(f, 1, t_ns, hil.xgyro);
}

static void on_statustext(fsw_t *f, const mavlink_message_t *msg)
{
    mavlink_statustext_t st;
    mavlink_msg_statustext_decode(msg, &st);
    char text[sizeof st.text + 1] = {0}; /* 50 characters, no terminator when full */
    memcpy(text, st.text, sizeof st.text);
    if (strcmp(text, END_TEXT) == 0)
        f->flight_over = 1;
}

/* Frames lost between two of a sender's frames, from its sequence numbers. */
static void watch_seq(fsw_t *f, const mavlink_message_t *msg)
{
    for (int i = 0; i < f->n_sources; i++) {
        source_seq_t *s = &f->sources[i];
        if (s->sysid == msg->sysid && s->compid == msg->compid) {
            const uint8_t gap = (uint8_t)(msg->seq - s->seq - 1);
            if (gap != 0xFF) /* 0xFF: the same frame twice */
                f->n.seq_gaps += gap;
            s->seq = msg->seq;
            return;
        }
    }
    if (f->n_sources < MAX_SOURCES)
        f->sources[f->n_sources++] = (source_seq_t){msg->sysid, msg->compid, msg->seq};
}

static void on_bytes(fsw_t *f, const uint8_t *data, long n)
{
    for (long i = 0; i < n && !f->flight_over; i++) {
        mavlink_message_t msg;
        mavlink_status_t status;
        const uint8_t got = mavlink_parse_char(MAVLINK_COMM_0, data[i], &msg, &status);
        f->n.bad_frames += status.packet_rx_drop_count; /* parse errors since the last byte */
        if (!got)
            continue;
        if (msg.magic != MAVLINK_STX) { /* MAVLink 1: not this line's protocol */
            f->n.not_accepted++;
            continue;
        }
        watch_seq(f, &msg);
        if (msg.msgid == MAVLINK_MSG_ID_HIL_SENSOR)
            on_hil_sensor(f, &msg);
        else if (msg.msgid == MAVLINK_MSG_ID_STATUSTEXT)
            on_statustext(f, &msg);
        else if (msg.msgid != MAVLINK_MSG_ID_HEARTBEAT)
            f->n.not_accepted++;
    }
}

static void send_counters(fsw_t *f)
{
    const struct {
        const char *name;
        uint32_t value;
    } rows[] = {{"samples", f->n.samples}, {"lost", f->n.lost}, {"dup", f->n.dup},
                {"ooo", f->n.ooo},         {"seq_gaps", f->n.seq_gaps},
                {"bad_frames", f->n.bad_frames}, {"steps", f->n.steps},
                {"failsafes", f->n.failsafes}, {PEER_DONE, 0}};
    const uint32_t t_ms = (uint32_t)((f->last_cycle_t_ns < 0 ? 0 : f->last_cycle_t_ns) /
                                     1000000);
    uint8_t buf[sizeof rows / sizeof rows[0] * MAVLINK_MAX_PACKET_LEN];
    size_t len = 0;
    for (size_t i = 0; i < sizeof rows / sizeof rows[0]; i++) {
        char name[10] = {0}; /* NAMED_VALUE_INT's name: 10 characters */
        memcpy(name, rows[i].name, strlen(rows[i].name));
        mavlink_message_t msg;
        mavlink_msg_named_value_int_pack_chan(SYSTEM_ID, COMPONENT_ID, MAVLINK_COMM_0, &msg,
                                              t_ms, name,
                                              (int32_t)(rows[i].value > INT32_MAX
                                                            ? INT32_MAX : rows[i].value));
        len += put(&msg, buf + len);
    }
    arc_link_write(&f->link, buf, len);
}

static void json_string(const char *s)
{
    putchar('"');
    for (; *s; s++) {
        if (*s == '"' || *s == '\\')
            printf("\\%c", *s);
        else if ((unsigned char)*s < 0x20)
            printf("\\u%04x", (unsigned)(unsigned char)*s);
        else
            putchar(*s);
    }
    putchar('"');
}

/* The report on stdout, one JSON line, as flightsw --serial prints its own. */
static void print_report(const fsw_t *f, const char *reason)
{
    const counters_t *n = &f->n;
    const struct {
        const char *name;
        uint32_t value;
    } rows[] = {{"samples", n->samples},   {"lost", n->lost},
                {"dup", n->dup},           {"ooo", n->ooo},
                {"bad_samples", n->bad_samples}, {"seq_gaps", n->seq_gaps},
                {"bad_frames", n->bad_frames}, {"not_accepted", n->not_accepted},
                {"steps", n->steps},       {"timer_steps", n->timer_steps},
                {"failsafes", n->failsafes}, {"heartbeats", n->heartbeats},
                {"write_fails", f->link.write_fails}};
    printf("{\"node\": \"arc-fsw-c\", \"link\": ");
    json_string(f->opt.link);
    printf(", \"reason\": ");
    json_string(reason);
    printf(", \"sim_time_s\": %.9f, \"counters\": {",
           (double)(f->last_cycle_t_ns < 0 ? 0 : f->last_cycle_t_ns) * 1e-9);
    for (size_t i = 0; i < sizeof rows / sizeof rows[0]; i++)
        printf("%s\"%s\": %" PRIu32, i ? ", " : "", rows[i].name, rows[i].value);
    printf("}}\n");
    fflush(stdout);
}

/* The loop; returns NULL at the end of the flight, else why it stopped (an error). */
static const char *run(fsw_t *f, char *err, size_t err_len)
{
    const double t0 = now_s();
    double next_hb = t0, last_data = -1.0;
    while (!f->flight_over) {
        if (stop_signal) {
            snprintf(err, err_len, "stopped by signal %d", (int)stop_signal);
            return err;
        }
        double now = now_s();
        if (now >= next_hb) {
            send_heartbeat(f);
            next_hb = next_hb + 1.0 > now ? next_hb + 1.0 : now;
        }
        double wait = next_hb - now < 0.1 ? next_hb - now : 0.1;
        if (f->deadline > 0.0 && f->deadline - now < wait)
            wait = f->deadline - now;
        struct pollfd pfd = {.fd = f->link.fd, .events = POLLIN, .revents = 0};
        const int timeout_ms = wait > 0.0 ? (int)ceil(wait * 1e3) : 0;
        if (poll(&pfd, 1, timeout_ms) < 0 && errno != EINTR) {
            snprintf(err, err_len, "waiting on the link: %s", strerror(errno));
            return err;
        }
        if (pfd.revents) {
            uint8_t data[4096];
            const long n = arc_link_read(&f->link, data, sizeof data, err, err_len);
            if (n < 0)
                return err;
            const uint32_t before = f->n.samples;
            on_bytes(f, data, n);
            if (f->n.samples != before)
                last_data = now_s();
        }
        now = now_s();
        if (f->deadline > 0.0 && now >= f->deadline && !f->flight_over) {
            /* the timer fires without a sample: the loop runs on, towards the failsafe */
            f->n.timer_steps++;
            cycle(f, 0, f->last_cycle_t_ns + f->cfg.control_period_ns, NAN);
        }
        if (last_data < 0.0 && now - t0 > f->opt.startup_timeout_s) {
            snprintf(err, err_len, "no sensor data on %s within %g s", f->opt.link,
                     f->opt.startup_timeout_s);
            return err;
        }
        if (last_data >= 0.0 && now - last_data > f->opt.data_timeout_s) {
            snprintf(err, err_len, "no sensor data on %s for %g s", f->opt.link,
                     f->opt.data_timeout_s);
            return err;
        }
    }
    return NULL;
}

int main(int argc, char **argv)
{
    static fsw_t f; /* static: a few kB that need not live on the stack */
    char err[4096];
    const int rc = arc_options_parse(&f.opt, argc, argv, err, sizeof err);
    if (rc != 0) {
        fprintf(rc > 0 ? stdout : stderr, "%s\n", err);
        return rc > 0 ? 0 : 2; /* > 0: --help */
    }
    arc_options_config(&f.opt, &f.cfg);
    arc_loop_init(&f.state);
    f.last_seq = -1;
    f.last_cycle_t_ns = -1;
    if (arc_link_open(&f.link, f.opt.link, err, sizeof err) != 0) {
        fprintf(stderr, "arc-fsw-c: %s\n", err);
        return 1;
    }
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    fprintf(stderr, "arc-fsw-c: flying on %s\n", f.opt.link);
    const char *error = run(&f, err, sizeof err);
    char reason[4200] = "flight_over";
    if (error != NULL)
        snprintf(reason, sizeof reason, "error: %s", error);
    send_counters(&f);
    arc_link_close(&f.link);
    print_report(&f, reason);
    fprintf(stderr, "arc-fsw-c: %s after %" PRIu32 " steps\n", reason, f.n.steps);
    return error ? 1 : 0;
}
