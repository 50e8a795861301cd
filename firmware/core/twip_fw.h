/* twip_fw.h - the device side of the TWIP protocol (protocols/README.md) in portable C99.
 *
 * The core is the spec's conformance checklist in code: handshake and protocol hash, a new session as a
 * fresh reset, DeviceInfo, modes, arming and its refusal rules, latched faults, watchdog, tilt cut-off, low
 * battery, parameters over ParamGet/ParamSet (the generated table twip_params[]), Heartbeat, Telemetry
 * scheduling and DeviceControl in ONBOARD mode. It talks to the
 * hardware only through twip_hal_t. No dynamic memory, no double, no printf.
 *
 * A port calls, from its main loop:
 *   twip_fw_init(&fw, &hal, hal_ctx, reset_cause, device_id)   once (and again on a software reset);
 *   twip_fw_poll(&fw)                                          as often as it likes (host link input);
 *   twip_fw_step(&fw)                                          once per control period,
 *                                                              every twip_fw_period_us(&fw) microseconds. */
#ifndef TWIP_FW_H
#define TWIP_FW_H

#include <stddef.h>
#include <stdint.h>

#include "twip_hal.h"
#include "twip_protocol.h"

#define TWIP_FW_VERSION_MAJOR 0u
#define TWIP_FW_VERSION_MINOR 1u
#define TWIP_FW_VERSION_PATCH 0u
#define TWIP_FW_ENCODER_COUNTS_PER_REV 1920u
#define TWIP_FW_MAG_FULL_SCALE_UT 4900u

/* What the on-board controller (ONBOARD mode) computed for one Telemetry sample. */
typedef struct {
    float sigma;      /* sliding variable (NaN for controllers without one) */
    float u_Nm;       /* total torque of both motors, N*m */
    float duty_left;  /* -1..1 */
    float duty_right; /* -1..1 */
} twip_onboard_output_t;

/* The on-board controller: the design emitted by `twiplab design --emit-c`, or none (step == NULL:
 * ONBOARD is refused with Event ARM_REFUSED, detail 0). */
typedef struct {
    void (*reset)(void *ctx);
    void (*step)(void *ctx, const twip_telemetry_t *tel, float gyro_rad_s_per_count,
                 float accel_m_s2_per_count, twip_onboard_output_t *out);
    void *ctx;
} twip_onboard_t;

typedef struct {
    const twip_hal_t *hal;
    void *hal_ctx;
    twip_onboard_t onboard;
    twip_receiver_t rx;
    uint32_t device_id;
    uint8_t reset_cause;
    uint8_t tx_seq;
    uint8_t mode;
    uint8_t handshake;
    uint16_t flags;           /* latched and per-sample StatusFlags (ARMED is derived from mode) */
    float params[TWIP_PARAM_ID_MAX + 1u];  /* current values, indexed by parameter id (twip_params[]) */
    int16_t duty_bp[2];       /* what the PWM applies */
    uint8_t last_command_seq;
    uint8_t have_command;     /* a Command arrived since reset: a later HostHello is a new session */
    uint32_t last_command_us;
    uint32_t boot_us;         /* time_us() at init */
    uint32_t now_us;          /* device time (since init) of the current step */
    uint32_t last_step_us;
    uint32_t last_heartbeat_us;
    uint8_t heartbeat_sent;
    uint8_t stepped;
    uint32_t low_battery_since_us;
    uint8_t low_battery_pending;
    float pitch_rad;          /* the cut-off's pitch: complementary filter of accelerometer and gyro */
    uint8_t pitch_valid;
    uint16_t round_trip_us;
    uint32_t telemetry_sent_us[256]; /* send time of each Telemetry sequence number (device-side RTT) */
    uint8_t telemetry_sent_valid[256];
    uint16_t rx_ok;
    uint16_t rx_rejected;
    uint32_t steps;
    uint32_t commands_received; /* valid Commands since reset (the first starts a lockstep port's clock) */
    uint32_t answers_received;  /* Commands answering the latest Telemetry since reset (a lockstep port
                                 * advances one period on each) */
    uint8_t awaiting_answer;    /* 0: no Telemetry sent yet (any Command answers), 1: the latest Telemetry
                                 * (awaiting_seq) is unanswered, 2: it has been answered */
    uint8_t awaiting_seq;
    uint8_t refused_sent;       /* ARM_REFUSED sent since the last arming */
    uint16_t refused_detail;    /* ... with this detail */
    uint32_t refused_us;        /* ... at this device time */
    uint8_t imu_fault_reported; /* Event IMU_FAULT sent for the current fault */
} twip_fw_t;

void twip_fw_init(twip_fw_t *fw, const twip_hal_t *hal, void *hal_ctx, uint8_t reset_cause,
                  uint32_t device_id);
void twip_fw_set_onboard(twip_fw_t *fw, const twip_onboard_t *onboard);
void twip_fw_poll(twip_fw_t *fw);
void twip_fw_step(twip_fw_t *fw);
uint32_t twip_fw_period_us(const twip_fw_t *fw);
int twip_fw_armed(const twip_fw_t *fw);
/* Feed received bytes directly (ports whose link delivers bytes by interrupt or DMA). */
void twip_fw_receive(twip_fw_t *fw, const uint8_t *data, size_t len);

#endif
