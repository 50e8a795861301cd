/* The firmware core on QEMU's netduinoplus2 (STM32F405, Cortex-M4F, FPU on), processor in the loop:
 * USART1 = host link (the wire protocol), USART2 = HIL link to `twiplab simdevice --hil` (sensors in,
 * PWM out, one control period per exchange). Time: SysTick at the 168 MHz core clock. The control loop
 * runs in lockstep (one period per Command, or per 50 ms of silence), so a run does not depend on how fast
 * the emulator runs. Register level, no vendor libraries: receive by interrupt into ring buffers, transmit
 * polled, and the core sleeps (WFI) whenever it waits, so the emulator's I/O thread is never starved. */
#include <stdint.h>

#include "stm32f4.h"
#include "twip_fw.h"
#include "twip_hil.h"
#include "twip_loop.h"
#include "twip_onboard.h"

#define CORE_CLOCK_HZ 168000000u
#define TICKS_PER_MS (CORE_CLOCK_HZ / 1000u)
/* lockstep: a period advances without a Command after this long (the emulated UART moves about one byte
 * per millisecond, so a Command and a HIL answer take tens of milliseconds of emulated time) */
#define LOCKSTEP_SILENCE_US 200000u
#define DEVICE_ID 0x51E40500u /* QEMU has no unique-id registers: a fixed id for the emulated board */

static volatile uint32_t g_ms;
static twip_fw_t g_fw;
static twip_onboard_state_t g_onboard;
static twip_hil_t g_hil;
static twip_loop_t g_loop;
static int16_t g_duty[2];

void SysTick_Handler(void)
{
    g_ms++;
}

/* microseconds since power-on from the 1 ms tick and the current count (wraps after 71 min) */
static uint32_t clock_us(void)
{
    uint32_t ms, val;
    do {
        ms = g_ms;
        val = SYST_CVR;
    } while (ms != g_ms);
    return ms * 1000u + (TICKS_PER_MS - 1u - val) / (TICKS_PER_MS / 1000u);
}

typedef struct {
    volatile uint8_t buf[256];
    volatile uint8_t head; /* written by the interrupt */
    volatile uint8_t tail; /* written by the main loop */
    volatile uint32_t overflows;
} ring_t;

static ring_t g_rx_host;
static ring_t g_rx_hil;

static void ring_isr(ring_t *r, uint32_t base)
{
    while (USART_SR(base) & USART_SR_RXNE) {
        uint8_t byte = (uint8_t)USART_DR(base);
        uint8_t next = (uint8_t)(r->head + 1u);
        if (next == r->tail) {
            r->overflows++; /* the main loop fell 255 bytes behind: the byte is lost (a UART overrun) */
        } else {
            r->buf[r->head] = byte;
            r->head = next;
        }
    }
}

void USART1_IRQHandler(void)
{
    ring_isr(&g_rx_host, USART1_BASE);
}

void USART2_IRQHandler(void)
{
    ring_isr(&g_rx_hil, USART2_BASE);
}

static size_t ring_read(ring_t *r, uint8_t *buf, size_t cap)
{
    size_t n = 0;
    while (n < cap && r->tail != r->head) {
        buf[n++] = r->buf[r->tail];
        r->tail = (uint8_t)(r->tail + 1u);
    }
    return n;
}

static void uart_init(uint32_t base)
{
    USART_BRR(base) = 0x2Du; /* 921600 baud at 42 MHz APB (QEMU ignores it) */
    USART_CR1(base) = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
}

static void uart_write(uint32_t base, const uint8_t *buf, size_t len)
{
    size_t i;
    for (i = 0; i < len; ++i) {
        while (!(USART_SR(base) & USART_SR_TXE)) {
        }
        USART_DR(base) = buf[i];
    }
}

static void wait_for_interrupt(void)
{
    __asm__ volatile("wfi");
}

/* ---- HAL ---------------------------------------------------------------------------------------- */

static uint32_t hal_time_us(void *ctx)
{
    (void)ctx;
    return g_loop.virtual_us;
}

static size_t hal_host_read(void *ctx, uint8_t *buf, size_t cap)
{
    (void)ctx;
    return ring_read(&g_rx_host, buf, cap);
}

static void hal_host_write(void *ctx, const uint8_t *buf, size_t len)
{
    (void)ctx;
    uart_write(USART1_BASE, buf, len);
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
    uart_write(USART2_BASE, buf, len);
}

static int hil_read(void *ctx, uint8_t *buf, size_t cap, uint32_t timeout_ms)
{
    uint32_t start = g_ms;
    (void)ctx;
    for (;;) {
        size_t n = ring_read(&g_rx_hil, buf, cap);
        if (n > 0u) {
            return (int)n;
        }
        if (g_ms - start >= timeout_ms) {
            return 0;
        }
        wait_for_interrupt(); /* a byte or the next tick */
    }
}

static const twip_hal_t HAL = {
    hal_time_us, hal_host_read, hal_host_write, hal_imu_read, hal_encoders_read, hal_battery_mV, hal_pwm_write,
};

int main(void)
{
    twip_hil_channel_t channel;
    RCC_APB2ENR |= RCC_APB2ENR_USART1EN;
    RCC_APB1ENR |= RCC_APB1ENR_USART2EN;
    uart_init(USART1_BASE);
    uart_init(USART2_BASE);
    NVIC_ISER1 = (1u << (USART1_IRQN - 32u)) | (1u << (USART2_IRQN - 32u));
    SYST_RVR = TICKS_PER_MS - 1u;
    SYST_CVR = 0u;
    SYST_CSR = 0x7u; /* core clock, interrupt, enable */

    channel.write = hil_write;
    channel.read = hil_read;
    channel.ctx = 0;
    twip_hil_init(&g_hil, &channel);
    twip_loop_init(&g_loop, 1, LOCKSTEP_SILENCE_US, clock_us());
    twip_onboard_attach(&g_fw, &g_onboard);
    if (twip_hil_exchange(&g_hil, 0u) != 0) { /* the first sample, before the first period */
        for (;;) {
        }
    }
    twip_fw_init(&g_fw, &HAL, 0, TWIP_RESET_CAUSE_POWER_ON, DEVICE_ID);
    for (;;) {
        twip_fw_poll(&g_fw);
        if (twip_loop_due(&g_loop, &g_fw, clock_us())) {
            twip_hil_set_pwm(&g_hil, g_duty[0], g_duty[1], twip_fw_armed(&g_fw));
            if (twip_hil_exchange(&g_hil, twip_fw_period_us(&g_fw)) != 0) {
                g_duty[0] = g_duty[1] = 0; /* the plant is gone: motors off, wait for it */
            }
            twip_fw_step(&g_fw);
        } else if (g_rx_host.tail == g_rx_host.head) {
            wait_for_interrupt(); /* a byte from the host or the next tick */
        }
    }
}
