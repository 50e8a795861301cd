/* HIL link client over TCP (see hil_client.h). */
#define _POSIX_C_SOURCE 200809L
#include "hil_client.h"

#include <errno.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <stdio.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

int hil_client_connect(hil_client_t *hil, const char *host_port)
{
    char host[128];
    const char *colon = strrchr(host_port, ':');
    struct addrinfo hints;
    struct addrinfo *res = NULL;
    int one = 1;
    memset(hil, 0, sizeof *hil);
    hil->fd = -1;
    twip_receiver_init(&hil->rx);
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
    hil->fd = socket(res->ai_family, res->ai_socktype, res->ai_protocol);
    if (hil->fd < 0 || connect(hil->fd, res->ai_addr, res->ai_addrlen) != 0) {
        freeaddrinfo(res);
        return -1;
    }
    freeaddrinfo(res);
    setsockopt(hil->fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    return 0;
}

void hil_client_set_pwm(hil_client_t *hil, int16_t left_bp, int16_t right_bp, int armed)
{
    hil->duty_bp[0] = left_bp;
    hil->duty_bp[1] = right_bp;
    hil->armed = (uint8_t)(armed ? 1u : 0u);
}

int hil_client_exchange(hil_client_t *hil, uint32_t period_us)
{
    uint8_t out[TWIP_MAX_WIRE_LEN];
    twip_hil_actuation_t act;
    size_t n;
    size_t sent = 0u;
    act.step = hil->step;
    act.period_us = period_us;
    act.duty_left_bp = hil->duty_bp[0];
    act.duty_right_bp = hil->duty_bp[1];
    act.armed = hil->armed;
    n = twip_hil_actuation_encode(&act, hil->tx_seq++, out, sizeof out);
    while (sent < n) {
        ssize_t k = write(hil->fd, out + sent, n - sent);
        if (k <= 0) {
            return -1;
        }
        sent += (size_t)k;
    }
    for (;;) {
        uint8_t buf[128];
        ssize_t k;
        ssize_t i;
        struct pollfd pfd;
        pfd.fd = hil->fd;
        pfd.events = POLLIN;
        if (poll(&pfd, 1, 5000) <= 0) {
            return -1;
        }
        k = read(hil->fd, buf, sizeof buf);
        if (k <= 0) {
            return -1;
        }
        for (i = 0; i < k; ++i) {
            twip_frame_t frame;
            if (twip_receiver_push(&hil->rx, buf[i], &frame) == TWIP_OK && frame.msg_id == TWIP_HIL_SENSORS_ID) {
                twip_hil_sensors_t s;
                twip_hil_sensors_unpack(frame.payload, &s);
                if (s.step == hil->step) {
                    hil->sensors = s;
                    hil->step++;
                    return 0; /* one answer per request: nothing else is in flight */
                }
            }
        }
    }
}

int hil_client_imu(const hil_client_t *hil, twip_imu_sample_t *out)
{
    const twip_hil_sensors_t *s = &hil->sensors;
    out->gyro[0] = s->gyro_x;
    out->gyro[1] = s->gyro_y;
    out->gyro[2] = s->gyro_z;
    out->accel[0] = s->accel_x;
    out->accel[1] = s->accel_y;
    out->accel[2] = s->accel_z;
    out->mag[0] = s->mag_x;
    out->mag[1] = s->mag_y;
    out->mag[2] = s->mag_z;
    out->temperature_cdegC = s->imu_temperature_cdegC;
    return 0;
}

int hil_client_encoders(const hil_client_t *hil, int32_t *left, int32_t *right)
{
    *left = hil->sensors.encoder_left;
    *right = hil->sensors.encoder_right;
    return 0;
}

uint16_t hil_client_battery_mV(const hil_client_t *hil)
{
    return hil->sensors.battery_voltage_mV;
}

void hil_client_close(hil_client_t *hil)
{
    if (hil->fd >= 0) {
        close(hil->fd);
        hil->fd = -1;
    }
}
