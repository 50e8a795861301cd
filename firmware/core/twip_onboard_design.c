/* ONBOARD mode with the emitted design (twip_design.h from `twiplab design --emit-c`). */
#include "twip_onboard.h"

#include <string.h>

#define TWO_PI 6.283185307179586f

#if TWIP_DESIGN_PROTOCOL_HASH != TWIP_PROTOCOL_HASH
#error "the design was emitted for another protocol: emit it again with this twiplab"
#endif

static void onboard_reset(void *ctx)
{
    twip_onboard_state_t *s = ctx;
    twip_design_reset(&s->design);
}

static void onboard_step(void *ctx, const twip_telemetry_t *tel, float gyro_rad_s_per_count,
                         float accel_m_s2_per_count, twip_onboard_output_t *out)
{
    twip_onboard_state_t *s = ctx;
    twip_design_scales_t sc;
    twip_design_output_t o;
    int16_t gyro[3], accel[3], mag[3];
    gyro[0] = tel->gyro_x;
    gyro[1] = tel->gyro_y;
    gyro[2] = tel->gyro_z;
    accel[0] = tel->accel_x;
    accel[1] = tel->accel_y;
    accel[2] = tel->accel_z;
    mag[0] = tel->mag_x;
    mag[1] = tel->mag_y;
    mag[2] = tel->mag_z;
    sc.gyro_rad_s_per_count = gyro_rad_s_per_count;
    sc.accel_m_s2_per_count = accel_m_s2_per_count;
    sc.mag_per_count = (float)TWIP_FW_MAG_FULL_SCALE_UT / 32768.0f;
    sc.rad_per_count = TWO_PI / (float)TWIP_FW_ENCODER_COUNTS_PER_REV;
    twip_design_step(&s->design, &sc, tel->time_us, tel->encoder_left, tel->encoder_right, gyro, accel, mag, &o);
    out->sigma = o.sigma;
    out->u_Nm = o.u_Nm;
    out->duty_left = o.duty;
    out->duty_right = o.duty;
}

void twip_onboard_attach(twip_fw_t *fw, twip_onboard_state_t *state)
{
    twip_onboard_t ob;
    twip_design_reset(&state->design);
    ob.reset = onboard_reset;
    ob.step = onboard_step;
    ob.ctx = state;
    twip_fw_set_onboard(fw, &ob);
}
