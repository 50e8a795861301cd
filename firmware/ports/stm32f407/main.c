/* The firmware core on the STM32F407 board (register level). UNTESTED ON HARDWARE: it is built in CI and
 * documented in firmware/README.md, and stays a skeleton until someone runs it on the robot.
 *
 * Assumed wiring (change it here):
 *   clock    8 MHz HSE crystal -> PLL 168 MHz core, APB2 84 MHz, APB1 42 MHz (flash 5 wait states)
 *   host     USART1 PA9 TX / PA10 RX (AF7), 921600 baud 8N1 (a USB-UART bridge, or ST-LINK's VCP)
 *   motors   TIM1 20 kHz PWM: CH1 PE9 left, CH2 PE11 right (AF1); direction PE10 left, PE12 right;
 *            H-bridge enable PE13 (sign-magnitude drive: duty = |duty|, direction = sign)
 *   encoders TIM2 PA15/PB3 left (AF1), TIM5 PA0/PA1 right (AF2), quadrature x4 (1920 counts per wheel rev),
 *            right counter negated (mirrored motor): both count up rolling forward
 *   IMU      ICM-20948 on SPI1 PA5 SCK / PA6 MISO / PA7 MOSI (AF5), CS PA4; gyro +-2000 dps, accel +-4 g;
 *            body frame as mounted (the host's estimator.imu_axes says how); magnetometer not read yet
 *   battery  ADC1 IN9 on PB1 through a 10:1 divider (100 k / 10 k), 3.3 V reference */
#include <stdint.h>

#include "bsp.h"
#include "regs.h"
#include "twip_fw.h"
#include "twip_loop.h"
#include "twip_onboard.h"
#include "twip_runtime.h"

#define PWM_ARR 8399u /* 168 MHz / 8400 = 20 kHz */
#define ICM_WHO_AM_I 0xEAu
#define BATTERY_DIVIDER 11u

static twip_fw_t g_fw;
static twip_onboard_state_t g_onboard;
static twip_loop_t g_loop;
static uint8_t g_imu_ok;

/* ---- clocks and pins ------------------------------------------------------------------------------ */

static void clock_init(void)
{
    RCC_CR |= 1u << 16; /* HSEON */
    while (!(RCC_CR & (1u << 17))) {
    }
    /* PLL: M = 8, N = 336, P = 2 (168 MHz), Q = 7 (48 MHz), source HSE */
    RCC_PLLCFGR = 8u | (336u << 6) | (0u << 16) | (1u << 22) | (7u << 24);
    RCC_CR |= 1u << 24; /* PLLON */
    while (!(RCC_CR & (1u << 25))) {
    }
    FLASH_ACR = 5u | (1u << 8) | (1u << 9) | (1u << 10); /* 5 wait states, prefetch, I- and D-cache */
    RCC_CFGR = (5u << 10) | (4u << 13) | 2u;            /* APB1 /4, APB2 /2, SYSCLK = PLL */
    while (((RCC_CFGR >> 2) & 3u) != 2u) {
    }
}

static void pin_af(char port, uint32_t pin, uint32_t af)
{
    GPIO_MODER(port) = (GPIO_MODER(port) & ~(3u << (2u * pin))) | (2u << (2u * pin));
    GPIO_OSPEEDR(port) |= 3u << (2u * pin);
    GPIO_AFR(port, pin) = (GPIO_AFR(port, pin) & ~(0xFu << (4u * (pin & 7u)))) | (af << (4u * (pin & 7u)));
}

static void pin_output(char port, uint32_t pin)
{
    GPIO_MODER(port) = (GPIO_MODER(port) & ~(3u << (2u * pin))) | (1u << (2u * pin));
}

static void pin_write(char port, uint32_t pin, int high)
{
    GPIO_BSRR(port) = high ? (1u << pin) : (1u << (pin + 16u));
}

/* ---- motors: TIM1 PWM, direction pins --------------------------------------------------------------- */

static void motors_init(void)
{
    pin_af('E', 9u, 1u);
    pin_af('E', 11u, 1u);
    pin_output('E', 10u);
    pin_output('E', 12u);
    pin_output('E', 13u);
    TIM_PSC(TIM1_BASE) = 0u;
    TIM_ARR(TIM1_BASE) = PWM_ARR;
    TIM_CCMR1(TIM1_BASE) = (6u << 4) | (1u << 3) | (6u << 12) | (1u << 11); /* PWM mode 1, preload, CH1/CH2 */
    TIM_CCER(TIM1_BASE) = (1u << 0) | (1u << 4);
    TIM_BDTR(TIM1_BASE) = 1u << 15; /* main output enable */
    TIM_EGR(TIM1_BASE) = 1u;
    TIM_CR1(TIM1_BASE) = (1u << 7) | 1u;
    pin_write('E', 13u, 1);
}

static uint32_t compare(int16_t duty_bp)
{
    uint32_t magnitude = (uint32_t)(duty_bp < 0 ? -duty_bp : duty_bp);
    return magnitude * (PWM_ARR + 1u) / 10000u;
}

static void hal_pwm_write(void *ctx, int16_t left_bp, int16_t right_bp)
{
    (void)ctx;
    pin_write('E', 10u, left_bp >= 0);
    pin_write('E', 12u, right_bp >= 0);
    TIM_CCR1(TIM1_BASE) = compare(left_bp);
    TIM_CCR2(TIM1_BASE) = compare(right_bp);
}

/* ---- encoders: TIM2 and TIM5 in encoder mode --------------------------------------------------------- */

static void encoder_timer_init(uint32_t base)
{
    TIM_SMCR(base) = 3u;                          /* encoder mode 3: count on both edges of both inputs */
    TIM_CCMR1(base) = (1u << 0) | (1u << 8) | (0xFu << 4) | (0xFu << 12); /* TI1, TI2, max input filter */
    TIM_ARR(base) = 0xFFFFFFFFu;
    TIM_CNT(base) = 0u;
    TIM_CR1(base) = 1u;
}

static void encoders_init(void)
{
    pin_af('A', 15u, 1u);
    pin_af('B', 3u, 1u);
    pin_af('A', 0u, 2u);
    pin_af('A', 1u, 2u);
    encoder_timer_init(TIM2_BASE);
    encoder_timer_init(TIM5_BASE);
}

static int hal_encoders_read(void *ctx, int32_t *left, int32_t *right)
{
    (void)ctx;
    *left = (int32_t)TIM_CNT(TIM2_BASE);
    *right = (int32_t)(0u - TIM_CNT(TIM5_BASE)); /* mirrored motor */
    return 0;
}

/* ---- IMU: ICM-20948 on SPI1 (skeleton: accel, gyro and temperature; no magnetometer yet) ---------------- */

static uint8_t spi_transfer(uint8_t out)
{
    while (!(SPI_SR(SPI1_BASE) & 2u)) { /* TXE */
    }
    SPI_DR(SPI1_BASE) = out;
    while (!(SPI_SR(SPI1_BASE) & 1u)) { /* RXNE */
    }
    return (uint8_t)SPI_DR(SPI1_BASE);
}

static void icm_write(uint8_t reg, uint8_t value)
{
    pin_write('A', 4u, 0);
    spi_transfer(reg & 0x7Fu);
    spi_transfer(value);
    pin_write('A', 4u, 1);
}

static void icm_read(uint8_t reg, uint8_t *buf, uint32_t n)
{
    uint32_t i;
    pin_write('A', 4u, 0);
    spi_transfer((uint8_t)(reg | 0x80u));
    for (i = 0; i < n; ++i) {
        buf[i] = spi_transfer(0u);
    }
    pin_write('A', 4u, 1);
}

static void imu_init(void)
{
    uint8_t who = 0u;
    pin_af('A', 5u, 5u);
    pin_af('A', 6u, 5u);
    pin_af('A', 7u, 5u);
    pin_output('A', 4u);
    pin_write('A', 4u, 1);
    SPI_CR1(SPI1_BASE) = (1u << 2) | (3u << 3) | (1u << 8) | (1u << 9) | (1u << 0) | (1u << 1); /* 5.25 MHz */
    SPI_CR1(SPI1_BASE) |= 1u << 6;
    icm_write(0x7Fu, 0x00u); /* REG_BANK_SEL 0 */
    icm_write(0x06u, 0x01u); /* PWR_MGMT_1: wake, auto clock */
    icm_read(0x00u, &who, 1u);
    icm_write(0x7Fu, 0x20u); /* bank 2 */
    icm_write(0x01u, (3u << 1) | 1u); /* GYRO_CONFIG_1: +-2000 dps, DLPF on */
    icm_write(0x14u, (1u << 1) | 1u); /* ACCEL_CONFIG: +-4 g, DLPF on */
    icm_write(0x7Fu, 0x00u);
    g_imu_ok = who == ICM_WHO_AM_I;
}

static int16_t be16(const uint8_t *p)
{
    return (int16_t)(((uint16_t)p[0] << 8) | p[1]);
}

static int hal_imu_read(void *ctx, twip_imu_sample_t *out)
{
    uint8_t raw[14];
    int32_t temp;
    (void)ctx;
    if (!g_imu_ok) {
        return 1; /* no ICM-20948 answered WHO_AM_I */
    }
    icm_read(0x2Du, raw, sizeof raw); /* ACCEL_XOUT_H .. TEMP_OUT_L */
    out->accel[0] = be16(&raw[0]);
    out->accel[1] = be16(&raw[2]);
    out->accel[2] = be16(&raw[4]);
    out->gyro[0] = be16(&raw[6]);
    out->gyro[1] = be16(&raw[8]);
    out->gyro[2] = be16(&raw[10]);
    out->mag[0] = out->mag[1] = out->mag[2] = 0; /* AK09916 through the ICM's I2C master: not yet */
    temp = (int32_t)be16(&raw[12]);
    out->temperature_cdegC = (int16_t)(temp * 100 / 334 + 2100); /* datasheet: 333.87 LSB/degC, 21 degC */
    return 0;
}

/* ---- battery: ADC1 IN9 ---------------------------------------------------------------------------- */

static void battery_init(void)
{
    GPIO_MODER('B') |= 3u << 2; /* PB1 analog */
    ADC_SMPR2(ADC1_BASE) = 7u << 27; /* 480 cycles on channel 9 */
    ADC_SQR3(ADC1_BASE) = 9u;
    ADC_CR2(ADC1_BASE) = 1u; /* ADON */
}

static uint16_t hal_battery_mV(void *ctx)
{
    uint32_t raw;
    (void)ctx;
    ADC_CR2(ADC1_BASE) |= 1u << 30; /* SWSTART */
    while (!(ADC_SR(ADC1_BASE) & 2u)) { /* EOC (about 30 us) */
    }
    raw = ADC_DR(ADC1_BASE) & 0xFFFu;
    return (uint16_t)(raw * 3300u * BATTERY_DIVIDER / 4095u);
}

/* ---- host link and time --------------------------------------------------------------------------- */

static uint32_t hal_time_us(void *ctx)
{
    (void)ctx;
    return bsp_clock_us();
}

static uint8_t reset_cause(void)
{
    uint32_t csr = RCC_CSR;
    RCC_CSR |= 1u << 24; /* RMVF: clear the flags for the next reset */
    if (csr & (1u << 31)) {
        return TWIP_RESET_CAUSE_LOW_POWER;
    }
    if (csr & (1u << 30)) {
        return TWIP_RESET_CAUSE_WINDOW_WATCHDOG;
    }
    if (csr & (1u << 29)) {
        return TWIP_RESET_CAUSE_INDEPENDENT_WATCHDOG;
    }
    if (csr & (1u << 28)) {
        return TWIP_RESET_CAUSE_SOFTWARE;
    }
    if (csr & (1u << 27)) {
        return TWIP_RESET_CAUSE_POWER_ON;
    }
    if (csr & (1u << 26)) {
        return TWIP_RESET_CAUSE_PIN;
    }
    if (csr & (1u << 25)) {
        return TWIP_RESET_CAUSE_BROWNOUT;
    }
    return TWIP_RESET_CAUSE_UNKNOWN;
}

static const twip_hal_t HAL = {
    hal_time_us, bsp_host_read, bsp_host_write, hal_imu_read, hal_encoders_read, hal_battery_mV, hal_pwm_write,
};

int main(void)
{
    uint8_t cause = reset_cause();
    clock_init();
    RCC_AHB1ENR |= (1u << 0) | (1u << 1) | (1u << 4); /* GPIOA, GPIOB, GPIOE */
    RCC_APB1ENR |= (1u << 0) | (1u << 3);             /* TIM2, TIM5 */
    RCC_APB2ENR |= (1u << 0) | (1u << 8) | (1u << 12); /* TIM1, ADC1, SPI1 */
    pin_af('A', 9u, 7u); /* the host link, USART1 */
    pin_af('A', 10u, 7u);
    bsp_host_link_init();
    bsp_systick_init();
    motors_init();
    encoders_init();
    imu_init();
    battery_init();
    twip_loop_init(&g_loop, 0, 0u, bsp_clock_us());
    twip_onboard_attach(&g_fw, &g_onboard);
    twip_fw_init(&g_fw, &HAL, 0, cause, twip_crc32(0u, (const uint8_t *)UID_BASE, 12u));
    for (;;) {
        twip_fw_poll(&g_fw);
        if (twip_loop_due(&g_loop, &g_fw, bsp_clock_us())) {
            twip_fw_step(&g_fw);
        }
    }
}
