# The reference firmware. `make posix` builds the native port (firmware/build/posix/twip_posix).
# DESIGN=DIR links the controller emitted by `twiplab design EXP.yaml --emit-c DIR` (ONBOARD mode);
# without it ONBOARD is refused. BUILD=DIR puts the objects elsewhere (one directory per design).
CC ?= cc
BUILD ?= build
DESIGN ?=
WARN = -std=c99 -Wall -Wextra -Werror -pedantic -Wdouble-promotion -Wshadow -Wstrict-prototypes
CFLAGS ?= -O2 -g
ROOT := $(dir $(abspath $(lastword $(MAKEFILE_LIST))))
PROTO := $(ROOT)../protocols/c
CORE_SRC := $(ROOT)core/twip_fw.c $(ROOT)core/twip_hil.c $(ROOT)core/twip_loop.c $(PROTO)/twip_protocol.c \
	$(PROTO)/twip_runtime.c
ifneq ($(DESIGN),)
ONBOARD_SRC := $(ROOT)core/twip_onboard_design.c $(abspath $(DESIGN))/twip_design.c
ONBOARD_DEF := -DTWIP_HAVE_DESIGN -I$(abspath $(DESIGN))
else
ONBOARD_SRC := $(ROOT)core/twip_onboard_none.c
ONBOARD_DEF :=
endif
INC := -I$(ROOT)core -I$(PROTO)
POSIX_SRC := $(ROOT)ports/posix/main.c

.PHONY: all posix qemu qemu-bench stm32f407 clean
all: posix

# ---- QEMU netduinoplus2 (STM32F405, Cortex-M4F) --------------------------------------------------------
ARM_CC ?= arm-none-eabi-gcc
ARM_SIZE ?= arm-none-eabi-size
ARM_FLAGS = -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 -ffunction-sections -fdata-sections \
	-fstack-usage -fcallgraph-info=su -Os -g
ARM_LD = -T$(ROOT)ports/stm32f4/link.ld -nostartfiles --specs=nano.specs --specs=nosys.specs -Wl,--gc-sections
BSP_SRC := $(ROOT)ports/stm32f4/startup.c $(ROOT)ports/stm32f4/bsp.c
QEMU_SRC := $(BSP_SRC) $(ROOT)ports/qemu/main.c

qemu: $(BUILD)/qemu/twip_qemu.elf

$(BUILD)/qemu/twip_qemu.elf: $(CORE_SRC) $(ONBOARD_SRC) $(QEMU_SRC) $(wildcard $(ROOT)core/*.h) $(wildcard $(ROOT)ports/stm32f4/*.h) \
		$(ROOT)ports/stm32f4/link.ld $(PROTO)/twip_protocol.h $(wildcard $(DESIGN)/*.h)
	@mkdir -p $(dir $@)
	cd $(dir $@) && $(ARM_CC) $(WARN) $(ARM_FLAGS) $(INC) $(ONBOARD_DEF) -I$(ROOT)ports/stm32f4 -o $(notdir $@) \
		$(CORE_SRC) $(ONBOARD_SRC) $(QEMU_SRC) $(ARM_LD) -lm
	$(ARM_SIZE) $@

posix: $(BUILD)/posix/twip_posix

$(BUILD)/posix/twip_posix: $(CORE_SRC) $(ONBOARD_SRC) $(POSIX_SRC) $(wildcard $(ROOT)core/*.h) \
		$(PROTO)/twip_protocol.h $(wildcard $(DESIGN)/*.h)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) $(CFLAGS) $(INC) $(ONBOARD_DEF) -I$(ROOT)ports/posix -o $@ $(CORE_SRC) $(ONBOARD_SRC) $(POSIX_SRC) -lm

qemu-bench: $(BUILD)/qemu/twip_bench.elf

$(BUILD)/qemu/twip_bench.elf: $(CORE_SRC) $(ONBOARD_SRC) $(BSP_SRC) $(ROOT)ports/qemu/bench.c $(wildcard $(ROOT)core/*.h) \
		$(wildcard $(ROOT)ports/stm32f4/*.h) $(ROOT)ports/stm32f4/link.ld $(wildcard $(PROTO)/*.h) $(wildcard $(DESIGN)/*.h)
	@mkdir -p $(dir $@)
	cd $(dir $@) && $(ARM_CC) $(WARN) $(ARM_FLAGS) $(INC) $(ONBOARD_DEF) -I$(ROOT)ports/stm32f4 -o $(notdir $@) \
		$(CORE_SRC) $(ONBOARD_SRC) $(BSP_SRC) $(ROOT)ports/qemu/bench.c $(ARM_LD) -lm

# ---- STM32F407 board (register level; untested on hardware) ----------------------------------------------
F407_SRC := $(BSP_SRC) $(ROOT)ports/stm32f407/main.c

stm32f407: $(BUILD)/stm32f407/twip_stm32f407.elf

$(BUILD)/stm32f407/twip_stm32f407.elf: $(CORE_SRC) $(ONBOARD_SRC) $(F407_SRC) $(wildcard $(ROOT)core/*.h) \
		$(wildcard $(ROOT)ports/stm32f4/*.h) $(wildcard $(ROOT)ports/stm32f407/*.h) $(ROOT)ports/stm32f4/link.ld \
		$(wildcard $(PROTO)/*.h) $(wildcard $(DESIGN)/*.h)
	@mkdir -p $(dir $@)
	cd $(dir $@) && $(ARM_CC) $(WARN) $(ARM_FLAGS) $(INC) $(ONBOARD_DEF) -I$(ROOT)ports/stm32f4 \
		-I$(ROOT)ports/stm32f407 -o $(notdir $@) $(CORE_SRC) $(ONBOARD_SRC) $(F407_SRC) $(ARM_LD) -lm
	$(ARM_SIZE) $@

clean:
	rm -rf $(BUILD)
