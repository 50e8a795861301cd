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
CORE_SRC := $(ROOT)core/twip_fw.c $(PROTO)/twip_protocol.c
ifneq ($(DESIGN),)
ONBOARD_SRC := $(ROOT)core/twip_onboard_design.c $(abspath $(DESIGN))/twip_design.c
ONBOARD_DEF := -DTWIP_HAVE_DESIGN -I$(abspath $(DESIGN))
else
ONBOARD_SRC := $(ROOT)core/twip_onboard_none.c
ONBOARD_DEF :=
endif
INC := -I$(ROOT)core -I$(PROTO)
POSIX_SRC := $(ROOT)ports/posix/main.c $(ROOT)ports/posix/hil_client.c

.PHONY: all posix clean
all: posix

posix: $(BUILD)/posix/twip_posix

$(BUILD)/posix/twip_posix: $(CORE_SRC) $(ONBOARD_SRC) $(POSIX_SRC) $(wildcard $(ROOT)core/*.h) \
		$(PROTO)/twip_protocol.h $(ROOT)ports/posix/hil_client.h $(wildcard $(DESIGN)/*.h)
	@mkdir -p $(dir $@)
	$(CC) $(WARN) $(CFLAGS) $(INC) $(ONBOARD_DEF) -I$(ROOT)ports/posix -o $@ $(CORE_SRC) $(ONBOARD_SRC) $(POSIX_SRC) -lm

clean:
	rm -rf $(BUILD)
