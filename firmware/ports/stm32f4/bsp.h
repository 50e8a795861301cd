/* bsp.h - what both STM32F4 ports (QEMU netduinoplus2, STM32F407 board) share: the SysTick clock, USARTs
 * that receive by interrupt into ring buffers and transmit polled, the host link on USART1 as the firmware
 * HAL's host_read / host_write, and sleeping until an interrupt. */
#ifndef BSP_H
#define BSP_H

#include <stddef.h>
#include <stdint.h>

#define BSP_CORE_CLOCK_HZ 168000000u

typedef struct {
    volatile uint8_t buf[256];
    volatile uint8_t head; /* written by the interrupt */
    volatile uint8_t tail; /* written by the main loop */
    volatile uint32_t overflows;
} bsp_ring_t;

extern bsp_ring_t bsp_rx_usart1;
extern bsp_ring_t bsp_rx_usart2;

void bsp_systick_init(void);
uint32_t bsp_ms(void);
uint32_t bsp_clock_us(void); /* microseconds since bsp_systick_init (wraps after 71 min) */
/* Enable a USART (8N1, receive interrupt on); brr is its baud rate register value. */
void bsp_usart_init(uint32_t base, uint32_t brr);
void bsp_usart_write(uint32_t base, const uint8_t *buf, size_t len);
size_t bsp_ring_read(bsp_ring_t *ring, uint8_t *buf, size_t cap);
int bsp_ring_empty(const bsp_ring_t *ring);
void bsp_wait_for_interrupt(void);

/* The host link: USART1 at 921600 baud 8N1 (APB2 at 84 MHz; QEMU ignores the rate). bsp_host_link_init
 * enables and configures the USART (a board routes its pins first); bsp_host_read / bsp_host_write are
 * the twip_hal_t host_read / host_write (ctx unused). */
void bsp_host_link_init(void);
size_t bsp_host_read(void *ctx, uint8_t *buf, size_t cap);
void bsp_host_write(void *ctx, const uint8_t *buf, size_t len);

#endif
