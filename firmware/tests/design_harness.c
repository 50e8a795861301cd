/* Native test harness for an emitted design: one Telemetry sample per input line
 *   time_us enc_left enc_right gyro_x gyro_y gyro_z accel_x accel_y accel_z mag_x mag_y mag_z
 * and one output line per sample: x1 x2 x3 x4 sigma u_cmd u duty saturated.
 * Arguments: gyro_rad_s_per_count accel_m_s2_per_count mag_per_count rad_per_count.
 * `design_harness control`: lines of t x1 x2 x3 x4 -> sigma u (the controller alone). */
#include <stdio.h>
#include <stdlib.h>

#include "twip_design.h"

int main(int argc, char **argv)
{
    twip_design_t d;
    twip_design_scales_t sc;
    unsigned long t;
    long el, er;
    int g[3], a[3], m[3];
    if (argc == 2 && argv[1][0] == 'c') { /* "control": lines of t x1 x2 x3 x4 -> sigma u */
        float x[4];
        float tt;
        twip_design_reset(&d);
        while (scanf("%f %f %f %f %f", &tt, &x[0], &x[1], &x[2], &x[3]) == 5) {
            float sigma;
            float u = twip_design_control(&d, tt, x, &sigma);
            printf("%.9g %.9g\n", (double)sigma, (double)u);
        }
        return 0;
    }
    if (argc != 5) {
        fprintf(stderr, "usage: design_harness GYRO_SCALE ACCEL_SCALE MAG_SCALE RAD_PER_COUNT < samples\n");
        return 2;
    }
    sc.gyro_rad_s_per_count = strtof(argv[1], NULL);
    sc.accel_m_s2_per_count = strtof(argv[2], NULL);
    sc.mag_per_count = strtof(argv[3], NULL);
    sc.rad_per_count = strtof(argv[4], NULL);
    twip_design_reset(&d);
    while (scanf("%lu %ld %ld %d %d %d %d %d %d %d %d %d", &t, &el, &er, &g[0], &g[1], &g[2], &a[0], &a[1], &a[2],
                 &m[0], &m[1], &m[2]) == 12) {
        int16_t gyro[3], accel[3], mag[3];
        twip_design_output_t o;
        int i;
        for (i = 0; i < 3; ++i) {
            gyro[i] = (int16_t)g[i];
            accel[i] = (int16_t)a[i];
            mag[i] = (int16_t)m[i];
        }
        twip_design_step(&d, &sc, (uint32_t)t, (int32_t)el, (int32_t)er, gyro, accel, mag, &o);
        printf("%.9g %.9g %.9g %.9g %.9g %.9g %.9g %.9g %d\n", (double)o.x[0], (double)o.x[1], (double)o.x[2],
               (double)o.x[3], (double)o.sigma, (double)o.u_cmd_Nm, (double)o.u_Nm, (double)o.duty, o.saturated);
    }
    return 0;
}
