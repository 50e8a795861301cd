/* twip_hal.h - the hardware the firmware core needs, as a table of functions a port fills in.
 *
 * Every function gets the port's context pointer. None may block for longer than a few microseconds
 * except where a port documents otherwise (the HIL simulation port steps its plant in imu_read).
 * Portable C99: no dynamic memory, no double. */
#ifndef TWIP_HAL_H
#define TWIP_HAL_H

#include <stddef.h>
#include <stdint.h>

/* One IMU sample in raw counts, body frame as mounted (protocols/README.md, Telemetry). */
typedef struct {
    int16_t gyro[3];
    int16_t accel[3];
    int16_t mag[3];
    int16_t temperature_cdegC;
} twip_imu_sample_t;

typedef struct {
    /* Microseconds since reset (wraps). */
    uint32_t (*time_us)(void *ctx);
    /* Host link: read up to cap received bytes without blocking (returns how many); write all of buf. */
    size_t (*host_read)(void *ctx, uint8_t *buf, size_t cap);
    void (*host_write)(void *ctx, const uint8_t *buf, size_t len);
    /* Sensors, once per control period: return 0 on success, a driver error code otherwise. */
    int (*imu_read)(void *ctx, twip_imu_sample_t *out);
    int (*encoders_read)(void *ctx, int32_t *left_counts, int32_t *right_counts);
    uint16_t (*battery_mV)(void *ctx);
    /* Motor PWM duty in basis points, +-10000 = +-100 %, positive drives the wheel forward. */
    void (*pwm_write)(void *ctx, int16_t left_bp, int16_t right_bp);
} twip_hal_t;

#endif
