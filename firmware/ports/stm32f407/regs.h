/* regs.h - STM32F407 peripheral registers the board port uses (RM0090), beyond ports/stm32f4/stm32f4.h. */
#ifndef REGS_H
#define REGS_H

#include "stm32f4.h"

#define RCC_CR REG32(0x40023800u)
#define RCC_PLLCFGR REG32(0x40023804u)
#define RCC_CFGR REG32(0x40023808u)
#define RCC_AHB1ENR REG32(0x40023830u)
#define RCC_CSR REG32(0x40023874u)
#define FLASH_ACR REG32(0x40023C00u)

#define GPIO_BASE(port) (0x40020000u + 0x400u * (uint32_t)((port) - 'A'))
#define GPIO_MODER(p) REG32(GPIO_BASE(p) + 0x00u)
#define GPIO_OSPEEDR(p) REG32(GPIO_BASE(p) + 0x08u)
#define GPIO_BSRR(p) REG32(GPIO_BASE(p) + 0x18u)
#define GPIO_AFR(p, pin) REG32(GPIO_BASE(p) + ((pin) < 8u ? 0x20u : 0x24u))

#define TIM1_BASE 0x40010000u
#define TIM2_BASE 0x40000000u
#define TIM5_BASE 0x40000C00u
#define TIM_CR1(b) REG32((b) + 0x00u)
#define TIM_SMCR(b) REG32((b) + 0x08u)
#define TIM_EGR(b) REG32((b) + 0x14u)
#define TIM_CCMR1(b) REG32((b) + 0x18u)
#define TIM_CCER(b) REG32((b) + 0x20u)
#define TIM_CNT(b) REG32((b) + 0x24u)
#define TIM_PSC(b) REG32((b) + 0x28u)
#define TIM_ARR(b) REG32((b) + 0x2Cu)
#define TIM_CCR1(b) REG32((b) + 0x34u)
#define TIM_CCR2(b) REG32((b) + 0x38u)
#define TIM_BDTR(b) REG32((b) + 0x44u)

#define SPI1_BASE 0x40013000u
#define SPI_CR1(b) REG32((b) + 0x00u)
#define SPI_SR(b) REG32((b) + 0x08u)
#define SPI_DR(b) REG32((b) + 0x0Cu)

#define ADC1_BASE 0x40012000u
#define ADC_SR(b) REG32((b) + 0x00u)
#define ADC_CR2(b) REG32((b) + 0x08u)
#define ADC_SMPR2(b) REG32((b) + 0x10u)
#define ADC_SQR3(b) REG32((b) + 0x34u)
#define ADC_DR(b) REG32((b) + 0x4Cu)

#define UID_BASE 0x1FFF7A10u /* 96-bit unique device id */

#endif
