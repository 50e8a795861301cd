/* bsp.c - SysTick clock and interrupt-driven USART receive for the STM32F4 ports (see bsp.h). */
#include "bsp.h"

#include "stm32f4.h"

#define TICKS_PER_MS (BSP_CORE_CLOCK_HZ / 1000u)
#define USART_BRR_921600_AT_84MHZ 0x5Bu

static volatile uint32_t g_ms;
bsp_ring_t bsp_rx_usart1;
bsp_ring_t bsp_rx_usart2;

void SysTick_Handler(void);
void USART1_IRQHandler(void);
void USART2_IRQHandler(void);

void SysTick_Handler(void)
{
    g_ms++;
}

void bsp_systick_init(void)
{
    SYST_RVR = TICKS_PER_MS - 1u;
    SYST_CVR = 0u;
    SYST_CSR = 0x7u; /* core clock, interrupt, enable */
}

uint32_t bsp_ms(void)
{
    return g_ms;
}

uint32_t bsp_clock_us(void)
{
    uint32_t ms, val;
    do {
        ms = g_ms;
        val = SYST_CVR;
    } while (ms != g_ms);
    return ms * 1000u + (TICKS_PER_MS - 1u - val) / (TICKS_PER_MS / 1000u);
}

static void ring_isr(bsp_ring_t *r, uint32_t base)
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
    ring_isr(&bsp_rx_usart1, USART1_BASE);
}

void USART2_IRQHandler(void)
{
    ring_isr(&bsp_rx_usart2, USART2_BASE);
}

void bsp_usart_init(uint32_t base, uint32_t brr)
{
    USART_BRR(base) = brr;
    USART_CR1(base) = USART_CR1_UE | USART_CR1_TE | USART_CR1_RE | USART_CR1_RXNEIE;
    NVIC_ISER1 = 1u << ((base == USART1_BASE ? USART1_IRQN : USART2_IRQN) - 32u);
}

void bsp_usart_write(uint32_t base, const uint8_t *buf, size_t len)
{
    size_t i;
    for (i = 0; i < len; ++i) {
        while (!(USART_SR(base) & USART_SR_TXE)) {
        }
        USART_DR(base) = buf[i];
    }
}

size_t bsp_ring_read(bsp_ring_t *r, uint8_t *buf, size_t cap)
{
    size_t n = 0;
    while (n < cap && r->tail != r->head) {
        buf[n++] = r->buf[r->tail];
        r->tail = (uint8_t)(r->tail + 1u);
    }
    return n;
}

int bsp_ring_empty(const bsp_ring_t *r)
{
    return r->tail == r->head;
}

void bsp_wait_for_interrupt(void)
{
    __asm__ volatile("wfi");
}

void bsp_host_link_init(void)
{
    RCC_APB2ENR |= RCC_APB2ENR_USART1EN;
    bsp_usart_init(USART1_BASE, USART_BRR_921600_AT_84MHZ);
}

size_t bsp_host_read(void *ctx, uint8_t *buf, size_t cap)
{
    (void)ctx;
    return bsp_ring_read(&bsp_rx_usart1, buf, cap);
}

void bsp_host_write(void *ctx, const uint8_t *buf, size_t len)
{
    (void)ctx;
    bsp_usart_write(USART1_BASE, buf, len);
}
