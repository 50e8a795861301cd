/* HIL link client (POSIX): the firmware's sensor and PWM HAL on a TCP connection to
 * `twiplab simdevice --hil`; one HilActuation -> HilSensors exchange per control period. */
#ifndef HIL_CLIENT_H
#define HIL_CLIENT_H

#include <stdint.h>

#include "twip_hal.h"
#include "twip_protocol.h"

typedef struct {
    int fd;
    uint32_t step;
    uint8_t tx_seq;
    int16_t duty_bp[2];
    uint8_t armed;
    twip_hil_sensors_t sensors;
    twip_receiver_t rx;
} hil_client_t;

int hil_client_connect(hil_client_t *hil, const char *host_port);
void hil_client_set_pwm(hil_client_t *hil, int16_t left_bp, int16_t right_bp, int armed);
/* Send the PWM for the next period_us, wait (up to 5 s) for the plant's sensors: 0 ok, -1 link lost. */
int hil_client_exchange(hil_client_t *hil, uint32_t period_us);
int hil_client_imu(const hil_client_t *hil, twip_imu_sample_t *out);
int hil_client_encoders(const hil_client_t *hil, int32_t *left, int32_t *right);
uint16_t hil_client_battery_mV(const hil_client_t *hil);
void hil_client_close(hil_client_t *hil);

#endif
