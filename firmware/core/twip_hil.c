/* twip_hil.c - the HIL link client (see twip_hil.h). */
#include "twip_hil.h"

#include <string.h>

#define HIL_TIMEOUT_MS 5000u

void twip_hil_init(twip_hil_t *hil, const twip_hil_channel_t *channel)
{
    memset(hil, 0, sizeof *hil);
    hil->channel = *channel;
    twip_receiver_init(&hil->rx);
}

void twip_hil_set_pwm(twip_hil_t *hil, int16_t left_bp, int16_t right_bp, int armed)
{
    hil->duty_bp[0] = left_bp;
    hil->duty_bp[1] = right_bp;
    hil->armed = (uint8_t)(armed ? 1u : 0u);
}

int twip_hil_exchange(twip_hil_t *hil, uint32_t period_us)
{
    uint8_t out[TWIP_MAX_WIRE_LEN];
    twip_hil_actuation_t act;
    size_t n;
    act.step = hil->step;
    act.period_us = period_us;
    act.duty_left_bp = hil->duty_bp[0];
    act.duty_right_bp = hil->duty_bp[1];
    act.armed = hil->armed;
    n = twip_hil_actuation_encode(&act, hil->tx_seq, out, sizeof out);
    hil->tx_seq = (uint8_t)(hil->tx_seq + 1u);
    hil->channel.write(hil->channel.ctx, out, n);
    for (;;) {
        uint8_t buf[64];
        int k = hil->channel.read(hil->channel.ctx, buf, sizeof buf, HIL_TIMEOUT_MS);
        int i;
        if (k <= 0) {
            return -1; /* the plant is gone, or silent for 5 s */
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

int twip_hil_imu(const twip_hil_t *hil, twip_imu_sample_t *out)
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

int twip_hil_encoders(const twip_hil_t *hil, int32_t *left, int32_t *right)
{
    *left = hil->sensors.encoder_left;
    *right = hil->sensors.encoder_right;
    return 0;
}

uint16_t twip_hil_battery_mV(const twip_hil_t *hil)
{
    return hil->sensors.battery_voltage_mV;
}
