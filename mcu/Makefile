# AT89C51 conveyor firmware: SDCC build within the chip's limits, and host-gcc unit tests.
# `make` builds build/conveyor.ihx and prints code/data/stack use; `make test` runs the unit tests.

SDCC     ?= sdcc
CC_HOST  ?= gcc
BUILD    := build
PROTO    := ../proto
# AT89C51: 4 KB flash, 128 B internal RAM, no external RAM
CODE_MAX := 4096
IRAM_MAX := 128
# Worst case from the listings: the tick interrupt's frame, 11 B (9 pushes + return), on
# top of the deepest main-loop chain, 9 B (main -> conv_poll, 2 saved registers, -> fault,
# 1, -> motor_stop; main -> link_poll, 4, -> tx_u8 is 8 B). Both interrupts have one
# priority, so their frames never stack.
STACK_MIN := 20
SDCCFLAGS := -mmcs51 --model-small --iram-size $(IRAM_MAX) --xram-size 0 --code-size $(CODE_MAX) \
             --Werror -I$(PROTO)
HOSTFLAGS := -std=c99 -Wall -Wextra -Werror -O1 -I$(PROTO)

SRCS := main_8051.c conveyor.c sched.c link.c crc16.c
RELS := $(SRCS:%.c=$(BUILD)/%.rel)
HDRS := $(wildcard *.h) $(PROTO)/stripeline_proto.h

# The simulators ship the image they emulate as package data (../sim/stripeline/sim/firmware, gitignored), with
# the sha256 of its sources and of itself beside it: stripeline.sim.firmware refuses a copy older than the sources.
SIM_FW   := ../sim/stripeline/sim/firmware/conveyor.ihx
SIM_SUMS := $(SIM_FW:.ihx=.sha256)

.PHONY: all test clean sizes wrap

all: $(BUILD)/conveyor.ihx sizes $(SIM_FW) $(SIM_SUMS)

$(SIM_FW) $(SIM_SUMS): $(BUILD)/conveyor.ihx $(SRCS) $(HDRS)
	mkdir -p $(dir $(SIM_FW))
	cp $< $(SIM_FW)
	sha256sum $(SRCS) $(HDRS) $< > $(SIM_SUMS)

$(BUILD)/%.rel: %.c $(HDRS) | $(BUILD)
	$(SDCC) $(SDCCFLAGS) -c $< -o $@

# The linker enforces CODE_MAX and IRAM_MAX itself (the build fails beyond them).
$(BUILD)/conveyor.ihx: $(RELS)
	$(SDCC) $(SDCCFLAGS) $(RELS) -o $@

sizes: $(BUILD)/conveyor.ihx
	@code=$$(awk '/ROM\/EPROM\/FLASH/{print $$4}' $(BUILD)/conveyor.mem); \
	stack=$$(sed -n 's/.*Stack starts at: 0x\([0-9a-f]*\).* with \([0-9]*\) bytes available.*/\2/p' $(BUILD)/conveyor.mem); \
	data=$$(( $(IRAM_MAX) - stack )); \
	echo "firmware: code $$code / $(CODE_MAX) B, data $$data / $(IRAM_MAX) B (registers, variables, bits), stack $$stack B free (need $(STACK_MIN))"; \
	if [ "$$stack" -lt $(STACK_MIN) ]; then echo "error: only $$stack B left for the stack, need $(STACK_MIN)"; exit 1; fi

$(BUILD):
	mkdir -p $(BUILD)

# The soak's image: the same firmware with the encoder count 4096 counts and the uptime 4096 ms before their
# u32 wraps at power-on (conveyor.h), so that a run crosses both. Never flashed: build/wrap/conveyor.ihx.
WRAP_DEFS := -DCONV_START_COUNT=0xFFFFF000UL -DCONV_START_MS=0xFFFFF000UL
wrap: $(BUILD)/wrap/conveyor.ihx

$(BUILD)/wrap/%.rel: %.c $(HDRS)
	mkdir -p $(BUILD)/wrap
	$(SDCC) $(SDCCFLAGS) $(WRAP_DEFS) -c $< -o $@

$(BUILD)/wrap/conveyor.ihx: $(SRCS:%.c=$(BUILD)/wrap/%.rel)
	$(SDCC) $(SDCCFLAGS) $(WRAP_DEFS) $^ -o $@

# Host unit tests: the portable modules compiled with gcc, against proto/vectors.txt.
$(BUILD)/test_host: test_host.c conveyor.c sched.c link.c crc16.c $(HDRS) $(PROTO)/vectors.txt | $(BUILD)
	$(CC_HOST) $(HOSTFLAGS) test_host.c conveyor.c sched.c link.c crc16.c -o $@

test: $(BUILD)/test_host
	$(BUILD)/test_host $(PROTO)/vectors.txt

clean:
	rm -rf $(BUILD) $(SIM_FW) $(SIM_SUMS)
