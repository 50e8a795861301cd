/* twip_fw.c - the device contract of protocols/README.md (see twip_fw.h). */
#include "twip_fw.h"

#include <math.h>
#include <string.h>

#define LATCHED_FLAGS                                                                                  \
    (TWIP_STATUS_FLAGS_WATCHDOG_TRIPPED | TWIP_STATUS_FLAGS_TILT_CUTOFF | TWIP_STATUS_FLAGS_LOW_BATTERY | \
     TWIP_STATUS_FLAGS_ESTOP)
#define PER_SAMPLE_FLAGS                                                                               \
    (TWIP_STATUS_FLAGS_DUTY_SATURATED | TWIP_STATUS_FLAGS_RX_ERRORS | TWIP_STATUS_FLAGS_IMU_FAULT |   \
     TWIP_STATUS_FLAGS_ENCODER_FAULT)
#define LOW_BATTERY_HOLD_US 1000000u
#define ARM_REFUSED_REPEAT_US 100000u /* while the host keeps asking, at most one ARM_REFUSED per 100 ms */
#define PITCH_FILTER_TIME_S 0.5f /* the cut-off's complementary filter trusts the accelerometer below ~0.3 Hz */
#define DISARMED_BY_MISMATCHING_HELLO 1 /* Event DISARMED detail (0: by a DISARMED Command) */
#define DEG_TO_RAD 0.017453292519943295f
#define STANDARD_GRAVITY 9.80665f
#define COUNTS_PER_FULL_SCALE 32768.0f

/* ---- sending ---------------------------------------------------------------------------------- */

static void send_wire(twip_fw_t *fw, const uint8_t *out, size_t n)
{
    if (n > 0u) {
        fw->hal->host_write(fw->hal_ctx, out, n);
        fw->tx_seq = (uint8_t)(fw->tx_seq + 1u);
    }
}

static void send_event(twip_fw_t *fw, uint8_t code, int32_t detail)
{
    uint8_t out[TWIP_MAX_WIRE_LEN];
    twip_event_t ev;
    ev.time_us = fw->now_us;
    ev.code = code;
    ev.detail = (int16_t)(detail > 32767 ? 32767 : (detail < -32768 ? -32768 : detail));
    send_wire(fw, out, twip_event_encode(&ev, fw->tx_seq, out, sizeof out));
}

static void send_device_info(twip_fw_t *fw)
{
    uint8_t out[TWIP_MAX_WIRE_LEN];
    twip_device_info_t info;
    info.protocol_hash = TWIP_PROTOCOL_HASH;
    info.firmware_major = TWIP_FW_VERSION_MAJOR;
    info.firmware_minor = TWIP_FW_VERSION_MINOR;
    info.firmware_patch = TWIP_FW_VERSION_PATCH;
    info.firmware_build = 0u;
    info.telemetry_rate_Hz = (uint16_t)fw->params[TWIP_PARAM_TELEMETRY_RATE_HZ];
    info.accel_full_scale_g = (uint8_t)fw->params[TWIP_PARAM_ACCEL_FULL_SCALE_G];
    info.device_id = fw->device_id;
    info.encoder_counts_per_rev = TWIP_FW_ENCODER_COUNTS_PER_REV;
    info.reset_cause = fw->reset_cause;
    info.gyro_full_scale_dps = (uint16_t)fw->params[TWIP_PARAM_GYRO_FULL_SCALE_DPS];
    info.mag_full_scale_uT = TWIP_FW_MAG_FULL_SCALE_UT;
    info.handshake = fw->handshake;
    info.watchdog_timeout_ms = (uint16_t)fw->params[TWIP_PARAM_WATCHDOG_TIMEOUT_MS];
    send_wire(fw, out, twip_device_info_encode(&info, fw->tx_seq, out, sizeof out));
}

static void send_param_value(twip_fw_t *fw, uint16_t id, float value, uint8_t status)
{
    uint8_t out[TWIP_MAX_WIRE_LEN];
    twip_param_value_t pv;
    pv.param_id = id;
    pv.value = value;
    pv.status = status;
    send_wire(fw, out, twip_param_value_encode(&pv, fw->tx_seq, out, sizeof out));
}

/* ---- state ------------------------------------------------------------------------------------ */

int twip_fw_armed(const twip_fw_t *fw)
{
    return fw->mode == TWIP_MODE_ARMED || fw->mode == TWIP_MODE_ONBOARD;
}

static uint16_t status_flags(const twip_fw_t *fw)
{
    return (uint16_t)(fw->flags | (twip_fw_armed(fw) ? TWIP_STATUS_FLAGS_ARMED : 0u));
}

static void motors_off(twip_fw_t *fw)
{
    fw->duty_bp[0] = 0;
    fw->duty_bp[1] = 0;
    fw->hal->pwm_write(fw->hal_ctx, 0, 0);
}

static void fault_disarm(twip_fw_t *fw, uint16_t flag, uint8_t code, int32_t detail)
{
    motors_off(fw);
    fw->mode = TWIP_MODE_DISARMED;
    fw->flags = (uint16_t)(fw->flags | flag);
    send_event(fw, code, detail);
}

static uint32_t device_time(const twip_fw_t *fw)
{
    return fw->hal->time_us(fw->hal_ctx) - fw->boot_us;
}

void twip_fw_init(twip_fw_t *fw, const twip_hal_t *hal, void *hal_ctx, uint8_t reset_cause,
                  uint32_t device_id)
{
    size_t i;
    twip_onboard_t onboard = fw->onboard; /* survives a software reset: it is code, not state */
    memset(fw, 0, sizeof *fw);
    fw->onboard = onboard;
    fw->hal = hal;
    fw->hal_ctx = hal_ctx;
    fw->reset_cause = reset_cause;
    fw->device_id = device_id;
    for (i = 0; i < TWIP_PARAM_COUNT; ++i) {
        fw->params[twip_params[i].id] = twip_params[i].default_value;
    }
    fw->mode = TWIP_MODE_DISARMED;
    fw->handshake = TWIP_HANDSHAKE_NO_HELLO;
    fw->round_trip_us = 0xFFFFu;
    twip_receiver_init(&fw->rx);
    motors_off(fw);
    fw->boot_us = hal->time_us(hal_ctx);
    fw->now_us = 0u;
    {
        const uint8_t idle = 0u; /* one delimiter after reset: the first frame is not glued to noise */
        hal->host_write(hal_ctx, &idle, 1u);
    }
    send_device_info(fw);
    send_event(fw, TWIP_EVENT_CODE_RESET, (int32_t)reset_cause);
}

void twip_fw_set_onboard(twip_fw_t *fw, const twip_onboard_t *onboard)
{
    fw->onboard = *onboard;
}

uint32_t twip_fw_period_us(const twip_fw_t *fw)
{
    return (uint32_t)(1000000.0f / fw->params[TWIP_PARAM_TELEMETRY_RATE_HZ] + 0.5f);
}

/* ---- receiving -------------------------------------------------------------------------------- */

static int16_t clip_duty(twip_fw_t *fw, int32_t duty_bp)
{
    int32_t limit = (int32_t)(fw->params[TWIP_PARAM_DUTY_LIMIT_PCT] * 100.0f + 0.5f);
    if (duty_bp > limit) {
        fw->flags |= TWIP_STATUS_FLAGS_DUTY_SATURATED;
        return (int16_t)limit;
    }
    if (duty_bp < -limit) {
        fw->flags |= TWIP_STATUS_FLAGS_DUTY_SATURATED;
        return (int16_t)-limit;
    }
    return (int16_t)duty_bp;
}

static void refuse_arming(twip_fw_t *fw, uint16_t detail)
{
    /* the first refused Command, then at most every 100 ms, and at once when the reason changes */
    if (!fw->refused_sent || detail != fw->refused_detail || fw->now_us - fw->refused_us >= ARM_REFUSED_REPEAT_US) {
        fw->refused_sent = 1u;
        fw->refused_detail = detail;
        fw->refused_us = fw->now_us;
        send_event(fw, TWIP_EVENT_CODE_ARM_REFUSED, (int32_t)detail);
    }
}

static void handle_command(twip_fw_t *fw, const twip_command_t *cmd, uint8_t seq)
{
    uint32_t now = device_time(fw);
    if (fw->telemetry_sent_valid[cmd->telemetry_seq_echo]) {
        uint32_t rtt = now - fw->telemetry_sent_us[cmd->telemetry_seq_echo];
        fw->round_trip_us = (uint16_t)(rtt > 0xFFFEu ? 0xFFFEu : rtt);
    }
    fw->last_command_us = now;
    fw->have_command = 1u;
    fw->commands_received++;
    if (fw->awaiting_answer == 0u || (fw->awaiting_answer == 1u && cmd->telemetry_seq_echo == fw->awaiting_seq)) {
        fw->answers_received++; /* it answers the latest Telemetry (a late answer to an older one does not) */
        fw->awaiting_answer = 2u;
    }
    fw->last_command_seq = seq;
    fw->now_us = now;
    if (cmd->mode == TWIP_MODE_DISARMED) {
        if (fw->mode != TWIP_MODE_DISARMED) {
            send_event(fw, TWIP_EVENT_CODE_DISARMED, 0);
        }
        fw->mode = TWIP_MODE_DISARMED;
        motors_off(fw);
        fw->flags = (uint16_t)(fw->flags & ~LATCHED_FLAGS);
        fw->low_battery_pending = 0u;
        return;
    }
    if (cmd->mode == TWIP_MODE_ESTOP) {
        if (!(fw->flags & TWIP_STATUS_FLAGS_ESTOP)) {
            fault_disarm(fw, TWIP_STATUS_FLAGS_ESTOP, TWIP_EVENT_CODE_ESTOP, 0);
        }
        fw->mode = TWIP_MODE_ESTOP;
        motors_off(fw);
        return;
    }
    if (cmd->mode != TWIP_MODE_ARMED && cmd->mode != TWIP_MODE_ONBOARD) {
        return; /* an unknown mode changes nothing (the Command still fed the watchdog) */
    }
    if (!twip_fw_armed(fw) || fw->mode != cmd->mode) {
        uint16_t forbidding = (uint16_t)(fw->flags & LATCHED_FLAGS);
        if (fw->handshake != TWIP_HANDSHAKE_MATCH) {
            forbidding |= TWIP_STATUS_FLAGS_HANDSHAKE_OK;
        }
        if (!fw->pitch_valid || !(fabsf(fw->pitch_rad) <= fw->params[TWIP_PARAM_TILT_LIMIT_RAD])) {
            forbidding |= TWIP_STATUS_FLAGS_TILT_CUTOFF; /* tilted (or no attitude yet): not a fault, a block */
        }
        if (twip_fw_armed(fw) && fw->mode != cmd->mode) {
            /* switching ARMED <-> ONBOARD without disarming is refused: the host must disarm first */
            refuse_arming(fw, (uint16_t)TWIP_STATUS_FLAGS_ARMED);
            return;
        }
        if (cmd->mode == TWIP_MODE_ONBOARD && fw->onboard.step == NULL) {
            refuse_arming(fw, forbidding); /* this build has no on-board controller */
            return;
        }
        if (forbidding) {
            refuse_arming(fw, forbidding);
            return;
        }
        fw->refused_sent = 0u;
        fw->mode = cmd->mode;
        if (cmd->mode == TWIP_MODE_ONBOARD && fw->onboard.reset != NULL) {
            fw->onboard.reset(fw->onboard.ctx);
        }
        send_event(fw, TWIP_EVENT_CODE_ARMED, (int32_t)cmd->mode);
    }
    if (fw->mode == TWIP_MODE_ARMED) {
        fw->duty_bp[0] = clip_duty(fw, cmd->duty_left_bp);
        fw->duty_bp[1] = clip_duty(fw, cmd->duty_right_bp);
        fw->hal->pwm_write(fw->hal_ctx, fw->duty_bp[0], fw->duty_bp[1]);
    }
}

static void handle_param_set(twip_fw_t *fw, const twip_param_set_t *set)
{
    /* the table, its domains and when each parameter is writable come from protocols/twip.toml */
    const twip_param_desc_t *param = twip_param_find(set->param_id);
    float current;
    if (param == NULL) {
        send_param_value(fw, set->param_id, 0.0f, TWIP_PARAM_STATUS_UNKNOWN_PARAM);
        return;
    }
    current = fw->params[param->id];
    if (!twip_param_writable_now(param, twip_fw_armed(fw))) {
        send_param_value(fw, param->id, current,
                         param->writable == TWIP_PARAM_WRITABLE_NEVER ? TWIP_PARAM_STATUS_READ_ONLY
                                                                      : TWIP_PARAM_STATUS_REJECTED_WHILE_ARMED);
    } else if (!twip_param_value_allowed(param, set->value)) {
        send_param_value(fw, param->id, current, TWIP_PARAM_STATUS_OUT_OF_RANGE);
    } else {
        fw->params[param->id] = set->value;
        send_param_value(fw, param->id, set->value, TWIP_PARAM_STATUS_OK);
        send_event(fw, TWIP_EVENT_CODE_PARAM_CHANGED, (int32_t)param->id);
    }
}

static void handle_param_get(twip_fw_t *fw, uint16_t id)
{
    size_t i;
    if (id == TWIP_PARAM_ALL) {
        for (i = 0; i < TWIP_PARAM_COUNT; ++i) {
            send_param_value(fw, twip_params[i].id, fw->params[twip_params[i].id], TWIP_PARAM_STATUS_OK);
        }
    } else if (twip_param_find(id) != NULL) {
        send_param_value(fw, id, fw->params[id], TWIP_PARAM_STATUS_OK);
    } else {
        send_param_value(fw, id, 0.0f, TWIP_PARAM_STATUS_UNKNOWN_PARAM);
    }
}

/* A HostHello while disarmed after a Command since reset: a new host session. The firmware restarts as
 * after a reset (reset cause SOFTWARE: DeviceInfo NO_HELLO and Event RESET go out first), except for
 * what is not the session's: the counts of Commands received and answering keep running (a lockstep port's clock must
 * not see it go back), and the pitch estimate is kept (the robot did not move; arming needs it). */
static void new_session(twip_fw_t *fw)
{
    uint32_t commands = fw->commands_received;
    uint32_t answers = fw->answers_received;
    float pitch_rad = fw->pitch_rad;
    uint8_t pitch_valid = fw->pitch_valid;
    twip_fw_init(fw, fw->hal, fw->hal_ctx, TWIP_RESET_CAUSE_SOFTWARE, fw->device_id);
    fw->commands_received = commands;
    fw->answers_received = answers;
    fw->pitch_rad = pitch_rad;
    fw->pitch_valid = pitch_valid;
}

static void handle_frame(twip_fw_t *fw, const twip_frame_t *frame)
{
    fw->rx_ok = (uint16_t)(fw->rx_ok + 1u);
    switch (frame->msg_id) {
    case TWIP_COMMAND_ID: {
        twip_command_t cmd;
        twip_command_unpack(frame->payload, &cmd);
        handle_command(fw, &cmd, frame->seq);
        break;
    }
    case TWIP_HOST_HELLO_ID: {
        twip_host_hello_t hello;
        twip_host_hello_unpack(frame->payload, &hello);
        if (!twip_fw_armed(fw) && fw->have_command) {
            new_session(fw); /* the previous host left: the next one meets a freshly reset board */
        }
        fw->now_us = device_time(fw);
        if (hello.protocol_hash == TWIP_PROTOCOL_HASH) {
            fw->handshake = TWIP_HANDSHAKE_MATCH;
            fw->flags |= TWIP_STATUS_FLAGS_HANDSHAKE_OK;
        } else {
            fw->handshake = TWIP_HANDSHAKE_MISMATCH;
            fw->flags = (uint16_t)(fw->flags & ~TWIP_STATUS_FLAGS_HANDSHAKE_OK);
            if (twip_fw_armed(fw)) { /* another host with another definition has taken the link */
                fw->mode = TWIP_MODE_DISARMED;
                motors_off(fw);
                send_event(fw, TWIP_EVENT_CODE_DISARMED, DISARMED_BY_MISMATCHING_HELLO);
            }
        }
        send_device_info(fw);
        break;
    }
    case TWIP_PARAM_GET_ID: {
        twip_param_get_t get;
        twip_param_get_unpack(frame->payload, &get);
        handle_param_get(fw, get.param_id);
        break;
    }
    case TWIP_PARAM_SET_ID: {
        twip_param_set_t set;
        twip_param_set_unpack(frame->payload, &set);
        fw->now_us = device_time(fw);
        handle_param_set(fw, &set);
        break;
    }
    default:
        break; /* a device-to-host message sent to the device: valid, ignored */
    }
}

void twip_fw_receive(twip_fw_t *fw, const uint8_t *data, size_t len)
{
    size_t i;
    twip_frame_t frame;
    for (i = 0; i < len; ++i) {
        twip_status_t st = twip_receiver_push(&fw->rx, data[i], &frame);
        if (st == TWIP_OK) {
            handle_frame(fw, &frame);
        } else if (st < 0) {
            fw->rx_rejected = (uint16_t)(fw->rx_rejected + 1u);
            fw->flags |= TWIP_STATUS_FLAGS_RX_ERRORS;
        }
    }
}

void twip_fw_poll(twip_fw_t *fw)
{
    uint8_t buf[64];
    size_t n;
    do {
        n = fw->hal->host_read(fw->hal_ctx, buf, sizeof buf);
        twip_fw_receive(fw, buf, n);
    } while (n == sizeof buf);
}

/* ---- one control period ----------------------------------------------------------------------- */

static void update_pitch(twip_fw_t *fw, const twip_imu_sample_t *imu, float dt_s)
{
    float gyro_scale = fw->params[TWIP_PARAM_GYRO_FULL_SCALE_DPS] * DEG_TO_RAD / COUNTS_PER_FULL_SCALE;
    float ax = (float)imu->accel[0];
    float az = (float)imu->accel[2];
    float accel_pitch;
    if (ax == 0.0f && az == 0.0f) {
        return; /* no gravity reference in this sample */
    }
    accel_pitch = atan2f(-ax, az);
    if (!fw->pitch_valid || !(dt_s > 0.0f) || dt_s > 0.5f) {
        fw->pitch_rad = accel_pitch;
        fw->pitch_valid = 1u;
        return;
    }
    fw->pitch_rad += (float)imu->gyro[1] * gyro_scale * dt_s;
    fw->pitch_rad += dt_s / (PITCH_FILTER_TIME_S + dt_s) * (accel_pitch - fw->pitch_rad);
    if (!(fw->pitch_rad == fw->pitch_rad)) { /* NaN never switches the cut-off off */
        fw->pitch_rad = accel_pitch;
    }
}

static void safety(twip_fw_t *fw, uint16_t battery_mV)
{
    float cutoff_mV = fw->params[TWIP_PARAM_LOW_BATTERY_CUTOFF_V] * 1000.0f;
    if (!twip_fw_armed(fw)) {
        fw->low_battery_pending = 0u;
        return;
    }
    {
        uint32_t since = fw->now_us - fw->last_command_us;
        uint32_t limit = (uint32_t)fw->params[TWIP_PARAM_WATCHDOG_TIMEOUT_MS] * 1000u;
        if (!fw->have_command || since > limit) {
            fault_disarm(fw, TWIP_STATUS_FLAGS_WATCHDOG_TRIPPED, TWIP_EVENT_CODE_WATCHDOG_TRIP,
                         (int32_t)((since + 500u) / 1000u));
            return;
        }
    }
    if (!fw->pitch_valid || !(fabsf(fw->pitch_rad) <= fw->params[TWIP_PARAM_TILT_LIMIT_RAD])) {
        fault_disarm(fw, TWIP_STATUS_FLAGS_TILT_CUTOFF, TWIP_EVENT_CODE_TILT_LIMIT,
                     (int32_t)(fw->pitch_rad * 1000.0f));
        return;
    }
    if ((float)battery_mV < cutoff_mV) {
        if (!fw->low_battery_pending) {
            fw->low_battery_pending = 1u;
            fw->low_battery_since_us = fw->now_us;
        } else if (fw->now_us - fw->low_battery_since_us >= LOW_BATTERY_HOLD_US) {
            fault_disarm(fw, TWIP_STATUS_FLAGS_LOW_BATTERY, TWIP_EVENT_CODE_LOW_BATTERY, (int32_t)battery_mV);
        }
    } else {
        fw->low_battery_pending = 0u;
    }
}

static int16_t duty_to_bp(float duty)
{
    float bp = duty * 10000.0f;
    if (!(bp == bp)) {
        return 0;
    }
    if (bp > 10000.0f) {
        bp = 10000.0f;
    } else if (bp < -10000.0f) {
        bp = -10000.0f;
    }
    return (int16_t)(bp < 0.0f ? bp - 0.5f : bp + 0.5f);
}

static void send_heartbeat(twip_fw_t *fw)
{
    uint8_t out[TWIP_MAX_WIRE_LEN];
    twip_heartbeat_t hb;
    hb.uptime_ms = fw->now_us / 1000u;
    hb.device_mode = fw->mode;
    hb.status_flags = status_flags(fw);
    hb.round_trip_us = fw->round_trip_us;
    hb.rx_frames_ok = fw->rx_ok;
    hb.rx_frames_rejected = fw->rx_rejected;
    hb.cpu_load_pct = 0u;
    send_wire(fw, out, twip_heartbeat_encode(&hb, fw->tx_seq, out, sizeof out));
    fw->round_trip_us = 0xFFFFu;
}

void twip_fw_step(twip_fw_t *fw)
{
    const twip_hal_t *hal = fw->hal;
    twip_imu_sample_t imu;
    twip_telemetry_t tel;
    int32_t enc_left = 0;
    int32_t enc_right = 0;
    uint16_t battery_mV;
    int imu_err;
    float dt_s;
    uint8_t out[TWIP_MAX_WIRE_LEN];
    uint8_t tel_seq;

    fw->now_us = device_time(fw);
    dt_s = fw->stepped ? (float)(fw->now_us - fw->last_step_us) * 1e-6f : 0.0f;
    fw->last_step_us = fw->now_us;
    fw->stepped = 1u;
    fw->steps++;

    memset(&imu, 0, sizeof imu);
    imu_err = hal->imu_read(fw->hal_ctx, &imu);
    if (imu_err != 0) {
        if (!fw->imu_fault_reported) {
            fw->imu_fault_reported = 1u;
            send_event(fw, TWIP_EVENT_CODE_IMU_FAULT, imu_err);
        }
        fw->flags |= TWIP_STATUS_FLAGS_IMU_FAULT;
        fw->pitch_valid = 0u; /* no attitude: the cut-off disarms an armed board */
    } else {
        fw->imu_fault_reported = 0u;
        update_pitch(fw, &imu, dt_s);
    }
    if (hal->encoders_read(fw->hal_ctx, &enc_left, &enc_right) != 0) {
        fw->flags |= TWIP_STATUS_FLAGS_ENCODER_FAULT;
    }
    battery_mV = hal->battery_mV(fw->hal_ctx);
    safety(fw, battery_mV);

    tel.time_us = fw->now_us;
    tel.status_flags = status_flags(fw);
    tel.device_mode = fw->mode;
    tel.encoder_left = enc_left;
    tel.applied_duty_left_bp = fw->duty_bp[0];
    tel.last_command_seq = fw->last_command_seq;
    tel.encoder_right = enc_right;
    tel.applied_duty_right_bp = fw->duty_bp[1];
    tel.gyro_x = imu.gyro[0];
    tel.gyro_y = imu.gyro[1];
    tel.gyro_z = imu.gyro[2];
    tel.accel_x = imu.accel[0];
    tel.accel_y = imu.accel[1];
    tel.accel_z = imu.accel[2];
    tel.mag_x = imu.mag[0];
    tel.mag_y = imu.mag[1];
    tel.mag_z = imu.mag[2];
    tel.battery_voltage_mV = battery_mV;
    tel.imu_temperature_cdegC = imu.temperature_cdegC;
    tel_seq = fw->tx_seq;
    send_wire(fw, out, twip_telemetry_encode(&tel, tel_seq, out, sizeof out));
    fw->telemetry_sent_us[tel_seq] = fw->now_us;
    fw->telemetry_sent_valid[tel_seq] = 1u;
    fw->awaiting_answer = 1u;
    fw->awaiting_seq = tel_seq;

    if (fw->mode == TWIP_MODE_ONBOARD && fw->onboard.step != NULL) {
        twip_onboard_output_t o;
        twip_device_control_t dc;
        float gyro_scale = fw->params[TWIP_PARAM_GYRO_FULL_SCALE_DPS] * DEG_TO_RAD / COUNTS_PER_FULL_SCALE;
        float accel_scale = fw->params[TWIP_PARAM_ACCEL_FULL_SCALE_G] * STANDARD_GRAVITY / COUNTS_PER_FULL_SCALE;
        fw->onboard.step(fw->onboard.ctx, &tel, gyro_scale, accel_scale, &o);
        fw->duty_bp[0] = clip_duty(fw, duty_to_bp(o.duty_left));
        fw->duty_bp[1] = clip_duty(fw, duty_to_bp(o.duty_right));
        hal->pwm_write(fw->hal_ctx, fw->duty_bp[0], fw->duty_bp[1]);
        dc.telemetry_seq = tel_seq;
        dc.sigma = o.sigma;
        dc.u_Nm = o.u_Nm;
        send_wire(fw, out, twip_device_control_encode(&dc, fw->tx_seq, out, sizeof out));
    }
    fw->flags = (uint16_t)(fw->flags & ~PER_SAMPLE_FLAGS);
    {
        uint32_t hb_period_us = (uint32_t)(1000000.0f / fw->params[TWIP_PARAM_HEARTBEAT_RATE_HZ] + 0.5f);
        if (!fw->heartbeat_sent || fw->now_us - fw->last_heartbeat_us >= hb_period_us) {
            fw->heartbeat_sent = 1u;
            fw->last_heartbeat_us = fw->now_us;
            send_heartbeat(fw);
        }
    }
}
