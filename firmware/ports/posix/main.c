/* The firmware core as a native POSIX executable: the host link on a new pty (its path is printed),
 * the sensors and motors either on the HIL link to `twiplab simdevice --hil` (the plant in Python) or,
 * without --hil, a bench stand-in: a board lying still at --bench-pitch-rad with the wheels blocked.
 *
 *   twip_posix [--clock realtime|lockstep] [--hil HOST:PORT] [--bench-pitch-rad X] [--battery-mV N]
 *              [--device-id N] [--duration S] [--lockstep-silence-ms MS]
 *
 * Clocks: realtime = CLOCK_MONOTONIC; lockstep (spec section 14, item 12) = device time starts with the
 * host's first Command and advances one control period per Command answering the latest Telemetry, or
 * after --lockstep-silence-ms of wall time without one (default 5 ms, the spec's; a test that pauses
 * between Commands, or a host in a debugger, may ask for longer), so a run does not depend on the
 * machine's speed.
 * Signals: SIGHUP resets the firmware (reset cause SOFTWARE, like the NRST button); SIGTERM/SIGINT turn
 * the motors off and exit 0. */
#define _XOPEN_SOURCE 700
#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <sys/socket.h>
#include <math.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "twip_fw.h"
#include "twip_hil.h"
#include "twip_loop.h"
#include "twip_onboard.h"

typedef struct {
    int host_fd;
    int hil_fd;
    twip_loop_t loop;
    float bench_pitch_rad;
    uint16_t battery_mV;
    int16_t duty_bp[2];
    twip_fw_t *fw;
    twip_hil_t *hil;
} posix_ctx_t;

static volatile sig_atomic_t g_reset_requested;
static volatile sig_atomic_t g_stop_requested;

static void on_hup(int sig)
{
    (void)sig;
    g_reset_requested = 1;
}

static void on_stop(int sig)
{
    (void)sig;
    g_stop_requested = 1;
}

static uint64_t monotonic_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000u + (uint64_t)ts.tv_nsec / 1000u;
}

static uint32_t hal_time_us(void *c)
{
    posix_ctx_t *ctx = c;
    return ctx->loop.lockstep ? ctx->loop.virtual_us : (uint32_t)monotonic_us();
}

static size_t hal_host_read(void *c, uint8_t *buf, size_t cap)
{
    posix_ctx_t *ctx = c;
    ssize_t n = read(ctx->host_fd, buf, cap);
    return n > 0 ? (size_t)n : 0u;
}

static void hal_host_write(void *c, const uint8_t *buf, size_t len)
{
    /* like a UART transmitter: never blocks; when nobody reads and the pty is full, bytes are lost */
    posix_ctx_t *ctx = c;
    while (len > 0u) {
        ssize_t n = write(ctx->host_fd, buf, len);
        if (n <= 0) {
            return;
        }
        buf += n;
        len -= (size_t)n;
    }
}

static int16_t counts(float value, float per_count)
{
    float c = value / per_count;
    c = c < 0.0f ? c - 0.5f : c + 0.5f;
    return (int16_t)(c > 32767.0f ? 32767.0f : (c < -32768.0f ? -32768.0f : c));
}

static int hal_imu_read(void *c, twip_imu_sample_t *out)
{
    posix_ctx_t *ctx = c;
    if (ctx->hil != NULL) {
        return twip_hil_imu(ctx->hil, out);
    }
    {
        float g_per_count = ctx->fw->params[TWIP_PARAM_ACCEL_FULL_SCALE_G] / 32768.0f;
        float g = 9.81f / 9.80665f;
        memset(out, 0, sizeof *out);
        out->accel[0] = counts(-g * sinf(ctx->bench_pitch_rad), g_per_count);
        out->accel[2] = counts(g * cosf(ctx->bench_pitch_rad), g_per_count);
        out->mag[0] = counts(20.0f, 4900.0f / 32768.0f);
        out->mag[2] = counts(-40.0f, 4900.0f / 32768.0f);
        out->temperature_cdegC = 2500;
    }
    return 0;
}

static int hal_encoders_read(void *c, int32_t *left, int32_t *right)
{
    posix_ctx_t *ctx = c;
    if (ctx->hil != NULL) {
        return twip_hil_encoders(ctx->hil, left, right);
    }
    *left = 0;
    *right = 0;
    return 0;
}

static uint16_t hal_battery_mV(void *c)
{
    posix_ctx_t *ctx = c;
    if (ctx->hil != NULL) {
        return twip_hil_battery_mV(ctx->hil);
    }
    return ctx->battery_mV;
}

static void hal_pwm_write(void *c, int16_t left_bp, int16_t right_bp)
{
    posix_ctx_t *ctx = c;
    ctx->duty_bp[0] = left_bp;
    ctx->duty_bp[1] = right_bp;
}

/* ---- the HIL link: a TCP connection to `twiplab simdevice --hil` ---------------------------------- */

static int hil_connect(const char *host_port)
{
    char host[128];
    const char *colon = strrchr(host_port, ':');
    struct addrinfo hints;
    struct addrinfo *res = NULL;
    int one = 1;
    int fd;
    if (colon == NULL || (size_t)(colon - host_port) >= sizeof host) {
        errno = EINVAL;
        return -1;
    }
    memcpy(host, host_port, (size_t)(colon - host_port));
    host[colon - host_port] = '\0';
    memset(&hints, 0, sizeof hints);
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    if (getaddrinfo(host, colon + 1, &hints, &res) != 0 || res == NULL) {
        errno = EHOSTUNREACH;
        return -1;
    }
    fd = socket(res->ai_family, res->ai_socktype, res->ai_protocol);
    if (fd < 0 || connect(fd, res->ai_addr, res->ai_addrlen) != 0) {
        freeaddrinfo(res);
        return -1;
    }
    freeaddrinfo(res);
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    return fd;
}

static void hil_write(void *c, const uint8_t *buf, size_t len)
{
    posix_ctx_t *ctx = c;
    while (len > 0u) {
        ssize_t n = write(ctx->hil_fd, buf, len);
        if (n <= 0) {
            return;
        }
        buf += n;
        len -= (size_t)n;
    }
}

static int hil_read(void *c, uint8_t *buf, size_t cap, uint32_t timeout_ms)
{
    posix_ctx_t *ctx = c;
    struct pollfd pfd;
    ssize_t n;
    pfd.fd = ctx->hil_fd;
    pfd.events = POLLIN;
    if (poll(&pfd, 1, (int)timeout_ms) <= 0) {
        return 0;
    }
    n = read(ctx->hil_fd, buf, cap);
    return n > 0 ? (int)n : -1;
}

static int open_pty(char *path, size_t cap, int *slave_fd)
{
    struct termios tio;
    int master = posix_openpt(O_RDWR | O_NOCTTY);
    const char *name;
    if (master < 0 || grantpt(master) != 0 || unlockpt(master) != 0) {
        return -1;
    }
    name = ptsname(master);
    if (name == NULL || strlen(name) + 1u > cap) {
        return -1;
    }
    strcpy(path, name);
    /* keep the slave open: the master would read EIO whenever no host has it open */
    *slave_fd = open(path, O_RDWR | O_NOCTTY);
    if (*slave_fd < 0 || tcgetattr(*slave_fd, &tio) != 0) {
        return -1;
    }
    tio.c_iflag &= (tcflag_t)~(IGNBRK | BRKINT | PARMRK | ISTRIP | INLCR | IGNCR | ICRNL | IXON);
    tio.c_oflag &= (tcflag_t)~OPOST;
    tio.c_lflag &= (tcflag_t)~(ECHO | ECHONL | ICANON | ISIG | IEXTEN);
    tio.c_cflag &= (tcflag_t)~(CSIZE | PARENB);
    tio.c_cflag |= CS8;
    tcsetattr(*slave_fd, TCSANOW, &tio);
    fcntl(master, F_SETFL, fcntl(master, F_GETFL) | O_NONBLOCK);
    return master;
}

static void usage(void)
{
    fprintf(stderr, "usage: twip_posix [--clock realtime|lockstep] [--hil HOST:PORT] [--bench-pitch-rad X]\n"
                    "                  [--battery-mV N] [--device-id N] [--duration S]\n"
                    "                  [--lockstep-silence-ms MS]\n");
}

int main(int argc, char **argv)
{
    static twip_fw_t fw;
    static twip_onboard_state_t onboard_state;
    static twip_hil_t hil;
    posix_ctx_t ctx;
    twip_hal_t hal;
    char path[128];
    int slave_fd = -1;
    int i;
    int lockstep = 0;
    const char *hil_addr = NULL;
    uint32_t device_id = 0x7F17A000u;
    double duration_s = -1.0;
    uint32_t silence_us = TWIP_LOOP_LOCKSTEP_SILENCE_US;
    uint64_t start_us;

    memset(&ctx, 0, sizeof ctx);
    ctx.battery_mV = 12000u;
    ctx.hil_fd = -1;
    for (i = 1; i < argc; ++i) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(a, "--clock") == 0 && v != NULL) {
            if (strcmp(v, "lockstep") == 0) {
                lockstep = 1;
            } else if (strcmp(v, "realtime") != 0) {
                fprintf(stderr, "twip_posix: --clock %s: expected realtime or lockstep\n", v);
                return 2;
            }
        } else if (strcmp(a, "--hil") == 0 && v != NULL) {
            hil_addr = v;
        } else if (strcmp(a, "--bench-pitch-rad") == 0 && v != NULL) {
            ctx.bench_pitch_rad = strtof(v, NULL);
        } else if (strcmp(a, "--battery-mV") == 0 && v != NULL) {
            ctx.battery_mV = (uint16_t)strtoul(v, NULL, 0);
        } else if (strcmp(a, "--device-id") == 0 && v != NULL) {
            device_id = (uint32_t)strtoul(v, NULL, 0);
        } else if (strcmp(a, "--duration") == 0 && v != NULL) {
            duration_s = strtod(v, NULL);
        } else if (strcmp(a, "--lockstep-silence-ms") == 0 && v != NULL) {
            char *end = NULL;
            double ms = strtod(v, &end);
            if (end == v || *end != '\0' || !(ms >= 1.0 && ms <= 60000.0)) {
                fprintf(stderr, "twip_posix: --lockstep-silence-ms %s: expected a number of ms in [1, 60000]\n", v);
                return 2;
            }
            silence_us = (uint32_t)(ms * 1000.0);
        } else {
            usage();
            return 2;
        }
        ++i;
    }
    if (hil_addr != NULL) {
        twip_hil_channel_t channel;
        ctx.hil_fd = hil_connect(hil_addr);
        if (ctx.hil_fd < 0) {
            fprintf(stderr, "twip_posix: --hil %s: %s\n", hil_addr, strerror(errno));
            return 2;
        }
        channel.write = hil_write;
        channel.read = hil_read;
        channel.ctx = &ctx;
        twip_hil_init(&hil, &channel);
        ctx.hil = &hil;
    }
    ctx.host_fd = open_pty(path, sizeof path, &slave_fd);
    if (ctx.host_fd < 0) {
        fprintf(stderr, "twip_posix: cannot open a pty: %s\n", strerror(errno));
        return 2;
    }
    signal(SIGHUP, on_hup);
    signal(SIGTERM, on_stop);
    signal(SIGINT, on_stop);

    hal.time_us = hal_time_us;
    hal.host_read = hal_host_read;
    hal.host_write = hal_host_write;
    hal.imu_read = hal_imu_read;
    hal.encoders_read = hal_encoders_read;
    hal.battery_mV = hal_battery_mV;
    hal.pwm_write = hal_pwm_write;
    ctx.fw = &fw;
    start_us = monotonic_us();
    twip_loop_init(&ctx.loop, lockstep, silence_us, (uint32_t)start_us);
    twip_onboard_attach(&fw, &onboard_state);
    twip_fw_init(&fw, &hal, &ctx, TWIP_RESET_CAUSE_POWER_ON, device_id);
    printf("twip-firmware: serving on %s (%s)\n", path, lockstep ? "lockstep" : "realtime");
    fflush(stdout);

    while (!g_stop_requested) {
        uint64_t now = monotonic_us();
        struct pollfd pfd;
        if (duration_s >= 0.0 && (double)(now - start_us) * 1e-6 >= duration_s) {
            break;
        }
        if (g_reset_requested) {
            g_reset_requested = 0;
            twip_fw_init(&fw, &hal, &ctx, TWIP_RESET_CAUSE_SOFTWARE, device_id);
            twip_loop_restart(&ctx.loop, &fw);
        }
        twip_fw_poll(&fw);
        if (twip_loop_due(&ctx.loop, &fw, (uint32_t)now)) {
            if (ctx.hil != NULL) {
                twip_hil_set_pwm(&hil, ctx.duty_bp[0], ctx.duty_bp[1], twip_fw_armed(&fw));
                if (twip_hil_exchange(&hil, twip_fw_period_us(&fw)) != 0) {
                    fprintf(stderr, "twip_posix: HIL link lost\n");
                    break;
                }
            }
            twip_fw_step(&fw);
            continue;
        }
        pfd.fd = ctx.host_fd;
        pfd.events = POLLIN;
        poll(&pfd, 1, lockstep ? 1 : (int)((ctx.loop.next_step_us - (uint32_t)now) / 1000u));
    }
    hal_pwm_write(&ctx, 0, 0);
    if (ctx.hil != NULL) {
        twip_hil_set_pwm(&hil, 0, 0, 0);
        close(ctx.hil_fd);
    }
    close(ctx.host_fd);
    if (slave_fd >= 0) {
        close(slave_fd);
    }
    return 0;
}
