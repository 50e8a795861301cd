/* The firmware core on QEMU's netduinoplus2 (STM32F405, Cortex-M4F, FPU on), processor in the loop:
 * USART1 = host link (the wire protocol), USART2 = HIL link to `twiplab simdevice --hil` (sensors in,
 * PWM out, one control period per exchange). Time: SysTick at the 168 MHz core clock. The control loop
 * runs in lockstep (one period per Command answering the latest Telemetry, or per LOCKSTEP_SILENCE_US of
 * silence), so a run does not depend on how fast the emulator runs. Register level (ports/stm32f4), no
 * vendor libraries; the core sleeps (WFI) whenever it waits, so the emulator's I/O thread is never starved. */
#include <stdint.h>

#include "bsp.h"
#include "stm32f4.h"
#include "twip_fw.h"
#include "twip_hil.h"
#include "twip_loop.h"
#include "twip_onboard.h"

/* lockstep: a period advances without an answering Command after this long, in emulated time. Longer than
 * the spec's 5 ms (section 14, item 12) because QEMU's USART model moves about one byte per emulated
 * millisecond here: a Command and a HIL answer take tens of milliseconds of emulated time, so 5 ms would
 * lose every period. */
#define LOCKSTEP_SILENCE_US 200000u
#define DEVICE_ID 0x51E40500u /* QEMU has no unique-id registers: a fixed id for the emulated board */
#define USART2_BRR 0x5Bu /* ignored by QEMU */

static twip_fw_t g_fw;
static twip_onboard_state_t g_onboard;
static twip_hil_t g_hil;
static twip_loop_t g_loop;
static int16_t g_duty[2];

static uint32_t hal_time_us(void *ctx)
{
    (void)ctx;
    return g_loop.virtual_us;
}

static int hal_imu_read(void *ctx, twip_imu_sample_t *out)
{
    (void)ctx;
    return twip_hil_imu(&g_hil, out);
}

static int hal_encoders_read(void *ctx, int32_t *left, int32_t *right)
{
    (void)ctx;
    return twip_hil_encoders(&g_hil, left, right);
}

static uint16_t hal_battery_mV(void *ctx)
{
    (void)ctx;
    return twip_hil_battery_mV(&g_hil);
}

static void hal_pwm_write(void *ctx, int16_t left_bp, int16_t right_bp)
{
    (void)ctx;
    g_duty[0] = left_bp;
    g_duty[1] = right_bp;
}

static void hil_write(void *ctx, const uint8_t *buf, size_t len)
{
    (void)ctx;
    bsp_usart_write(USART2_BASE, buf, len);
}

static int hil_read(void *ctx, uint8_t *buf, size_t cap, uint32_t timeout_ms)
{
    uint32_t start = bsp_ms();
    (void)ctx;
    for (;;) {
        size_t n = bsp_ring_read(&bsp_rx_usart2, buf, cap);
        if (n > 0u) {
            return (int)n;
        }
        if (bsp_ms() - start >= timeout_ms) {
            return 0;
        }
        bsp_wait_for_interrupt(); /* a byte or the next tick */
    }
}

static const twip_hal_t HAL = {
    hal_time_us, bsp_host_read, bsp_host_write, hal_imu_read, hal_encoders_read, hal_battery_mV, hal_pwm_write,
};

int main(void)
{
    twip_hil_channel_t channel;
    bsp_host_link_init();
    RCC_APB1ENR |= RCC_APB1ENR_USART2EN;
    bsp_usart_init(USART2_BASE, USART2_BRR); /* the HIL link */
    bsp_systick_init();

    channel.write = hil_write;
    channel.read = hil_read;
    channel.ctx = 0;
    twip_hil_init(&g_hil, &channel);
    twip_loop_init(&g_loop, 1, LOCKSTEP_SILENCE_US, bsp_clock_us());
    twip_onboard_attach(&g_fw, &g_onboard);
    if (twip_hil_exchange(&g_hil, 0u) != 0) { /* the first sample, before the first period */
        for (;;) {
            bsp_wait_for_interrupt();
        }
    }
    twip_fw_init(&g_fw, &HAL, 0, TWIP_RESET_CAUSE_POWER_ON, DEVICE_ID);
    for (;;) {
        twip_fw_poll(&g_fw);
        if (twip_loop_due(&g_loop, &g_fw, bsp_clock_us())) {
            twip_hil_set_pwm(&g_hil, g_duty[0], g_duty[1], twip_fw_armed(&g_fw));
            if (twip_hil_exchange(&g_hil, twip_fw_period_us(&g_fw)) != 0) {
                g_duty[0] = g_duty[1] = 0; /* the plant is gone: motors off */
            }
            twip_fw_step(&g_fw);
        } else if (bsp_ring_empty(&bsp_rx_usart1)) {
            bsp_wait_for_interrupt(); /* a byte from the host or the next tick */
        }
    }
}
