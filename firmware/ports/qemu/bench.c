/* Instructions per control cycle, measured in QEMU with -icount shift=0 (one instruction = 1 ns of
 * emulated time, so the SysTick clock counts instructions). Runs the firmware core for BENCH_STEPS periods on
 * synthetic sensor data with one Command per period, first ARMED (the host controls), then ONBOARD (the
 * emitted design runs on the board), and prints both on USART1:
 *   bench armed <instructions per cycle>
 *   bench onboard <instructions per cycle>
 * benchmarks/bench_firmware.py builds and runs it and compares with a 168 MHz / 1 kHz budget. */
#include <stdint.h>

#include "bsp.h"
#include "stm32f4.h"
#include "twip_fw.h"
#include "twip_onboard.h"

#define BENCH_STEPS 500u

static twip_fw_t g_fw;
static twip_onboard_state_t g_onboard;
static uint32_t g_time_us;
static uint32_t g_steps;

static uint32_t hal_time_us(void *ctx)
{
    (void)ctx;
    return g_time_us;
}

static size_t hal_host_read(void *ctx, uint8_t *buf, size_t cap)
{
    (void)ctx;
    (void)buf;
    (void)cap;
    return 0u;
}

static void hal_host_write(void *ctx, const uint8_t *buf, size_t len)
{
    (void)ctx;
    (void)buf;
    (void)len; /* the bytes are encoded (that is measured) but not sent: a UART's DMA would send them */
}

static int hal_imu_read(void *ctx, twip_imu_sample_t *out)
{
    (void)ctx;
    out->gyro[0] = 3;
    out->gyro[1] = (int16_t)((g_steps % 64u) * 4u) - 128; /* a wobbling robot */
    out->gyro[2] = -2;
    out->accel[0] = (int16_t)(-200 + (int32_t)(g_steps % 32u));
    out->accel[1] = 11;
    out->accel[2] = 8190;
    out->mag[0] = 134;
    out->mag[1] = 3;
    out->mag[2] = -267;
    out->temperature_cdegC = 3150;
    return 0;
}

static int hal_encoders_read(void *ctx, int32_t *left, int32_t *right)
{
    (void)ctx;
    *left = (int32_t)(g_steps % 100u);
    *right = (int32_t)(g_steps % 100u) + 1;
    return 0;
}

static uint16_t hal_battery_mV(void *ctx)
{
    (void)ctx;
    return 12000u;
}

static void hal_pwm_write(void *ctx, int16_t left_bp, int16_t right_bp)
{
    (void)ctx;
    (void)left_bp;
    (void)right_bp;
}

static const twip_hal_t HAL = {
    hal_time_us, hal_host_read, hal_host_write, hal_imu_read, hal_encoders_read, hal_battery_mV, hal_pwm_write,
};

static void print(const char *text)
{
    const char *p = text;
    while (*p != '\0') {
        ++p;
    }
    bsp_usart_write(USART1_BASE, (const uint8_t *)text, (size_t)(p - text));
}

static void print_u32(uint32_t v)
{
    char buf[11];
    int i = 10;
    buf[i] = '\0';
    do {
        buf[--i] = (char)('0' + v % 10u);
        v /= 10u;
    } while (v != 0u && i > 0);
    print(&buf[i]);
}

static void send(const uint8_t *wire, size_t n)
{
    twip_fw_receive(&g_fw, wire, n);
}

static uint32_t run(uint8_t mode)
{
    uint8_t wire[TWIP_MAX_WIRE_LEN];
    twip_command_t cmd;
    uint32_t start, i;
    cmd.duty_left_bp = 1200;
    cmd.duty_right_bp = 1200;
    cmd.mode = mode;
    cmd.telemetry_seq_echo = 0u;
    send(wire, twip_command_encode(&cmd, 1u, wire, sizeof wire));
    start = bsp_clock_us();
    for (i = 0; i < BENCH_STEPS; ++i) {
        cmd.telemetry_seq_echo = (uint8_t)i;
        send(wire, twip_command_encode(&cmd, (uint8_t)i, wire, sizeof wire)); /* the host's Command */
        g_time_us += twip_fw_period_us(&g_fw);
        g_steps++;
        twip_fw_step(&g_fw);
    }
    return (bsp_clock_us() - start) * 1000u / BENCH_STEPS; /* -icount shift=0: 1000 instructions per us */
}

int main(void)
{
    uint8_t wire[TWIP_MAX_WIRE_LEN];
    twip_host_hello_t hello;
    twip_command_t disarm = {0, 0, TWIP_MODE_DISARMED, 0u};
    uint32_t armed, onboard;
    bsp_usart_init(USART1_BASE, 0x5Bu);
    bsp_systick_init();
    twip_onboard_attach(&g_fw, &g_onboard);
    twip_fw_init(&g_fw, &HAL, 0, TWIP_RESET_CAUSE_POWER_ON, 1u);
    hello.protocol_hash = TWIP_PROTOCOL_HASH;
    send(wire, twip_host_hello_encode(&hello, 0u, wire, sizeof wire));
    armed = run(TWIP_MODE_ARMED);
    send(wire, twip_command_encode(&disarm, 0u, wire, sizeof wire));
    onboard = run(TWIP_MODE_ONBOARD);
    print("bench armed ");
    print_u32(armed);
    print("\nbench onboard ");
    print_u32(g_fw.mode == TWIP_MODE_ONBOARD ? onboard : 0u);
    print("\nbench done\n");
    for (;;) {
        bsp_wait_for_interrupt();
    }
}
