/* twip_hil.h - the firmware's side of the HIL link (protocols/twip.toml, HilActuation / HilSensors):
 * a simulation port's IMU, encoder, battery and PWM HAL, answered by `twiplab simdevice --hil`.
 * One exchange per control period: the PWM for the next period goes out, the plant advances exactly that
 * long and answers with the sensors at its end. Portable C99 on a byte channel the port provides. */
#ifndef TWIP_HIL_H
#define TWIP_HIL_H

#include <stddef.h>
#include <stdint.h>

#include "twip_hal.h"
#include "twip_protocol.h"

typedef struct {
    /* write all bytes; read up to cap bytes, waiting at most timeout_ms for the first (returns the count,
     * 0 on timeout, -1 if the channel is gone) */
    void (*write)(void *ctx, const uint8_t *buf, size_t len);
    int (*read)(void *ctx, uint8_t *buf, size_t cap, uint32_t timeout_ms);
    void *ctx;
} twip_hil_channel_t;

typedef struct {
    twip_hil_channel_t channel;
    uint32_t step;
    uint8_t tx_seq;
    int16_t duty_bp[2];
    uint8_t armed;
    twip_hil_sensors_t sensors;
    twip_receiver_t rx;
} twip_hil_t;

void twip_hil_init(twip_hil_t *hil, const twip_hil_channel_t *channel);
void twip_hil_set_pwm(twip_hil_t *hil, int16_t left_bp, int16_t right_bp, int armed);
/* Send the PWM for the next period_us and wait (up to 5 s) for the plant's answer: 0 ok, -1 link lost. */
int twip_hil_exchange(twip_hil_t *hil, uint32_t period_us);
int twip_hil_imu(const twip_hil_t *hil, twip_imu_sample_t *out);
int twip_hil_encoders(const twip_hil_t *hil, int32_t *left, int32_t *right);
uint16_t twip_hil_battery_mV(const twip_hil_t *hil);

#endif
