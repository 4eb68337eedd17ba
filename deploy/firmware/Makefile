# pendulab reference firmware (docs/hardware.md, "Reference firmware").
#
#   make host      the portable core as a shared library for the host (the device
#                  emulator's C build, the tests) and a self-test program
#   make check     make host, then run the self-test
#   make sanitize  the self-test under AddressSanitizer and UBSan, run
#   make stm32     the STM32F103C8 images of both rigs (ELF and bin), with their sizes
#   make clean
#
# BUILD=dir puts everything under another folder (the tests build in a temporary one).

BUILD ?= build
HOST_CC ?= gcc
ARM_PREFIX ?= arm-none-eabi-

WARN := -Wall -Wextra -Werror -Wpedantic -Wshadow -Wstrict-prototypes \
        -Wmissing-prototypes -Wconversion -Wsign-conversion
HOST_CFLAGS := -std=c11 $(WARN) -O2 -fPIC
ARM_CFLAGS := -std=c11 $(WARN) -mcpu=cortex-m3 -mthumb -Os -g \
              -ffreestanding -nostdlib -ffunction-sections -fdata-sections
ARM_LDFLAGS := -nostdlib -T stm32/stm32f103c8.ld -Wl,--gc-sections -lgcc

CORE := core/pl_protocol.c core/pl_device.c
CORE_H := core/pl_protocol.h core/pl_device.h core/pl_board.h
STM32_SRC := stm32/startup.c stm32/main.c stm32/libc.c
STM32_H := stm32/stm32f103.h stm32/board.h

# What each rig's build holds (RAM: the core's buffers are sized to the board).
RIG_furuta := -DPL_DEV_ENCODERS=1u -DPL_DEV_SUB_SAMPLES=1u -DPL_SAMPLE_RING=2u
RIG_hbridge := -DPL_DEV_ENCODERS=3u -DPL_DEV_SUB_SAMPLES=20u -DPL_SAMPLE_RING=64u
RIGS := furuta hbridge

.PHONY: host check sanitize stm32 clean

host: $(BUILD)/libpendulab_fw.so $(BUILD)/fw_selftest

$(BUILD):
	mkdir -p $@

$(BUILD)/libpendulab_fw.so: $(CORE) host/pl_host.c host/pl_link.c $(CORE_H) | $(BUILD)
	$(HOST_CC) $(HOST_CFLAGS) -shared -o $@ $(CORE) host/pl_host.c host/pl_link.c

$(BUILD)/fw_selftest: $(CORE) host/fw_selftest.c $(CORE_H) | $(BUILD)
	$(HOST_CC) $(HOST_CFLAGS) -o $@ $(CORE) host/fw_selftest.c

check: host
	$(BUILD)/fw_selftest

sanitize: $(CORE) host/fw_selftest.c $(CORE_H)
	mkdir -p $(BUILD)/sanitize
	$(HOST_CC) -std=c11 $(WARN) -O1 -g -fsanitize=address,undefined \
	    -fno-sanitize-recover=all -o $(BUILD)/sanitize/fw_selftest $(CORE) host/fw_selftest.c
	$(BUILD)/sanitize/fw_selftest

stm32: $(foreach r,$(RIGS),$(BUILD)/stm32/pendulab-$(r).elf $(BUILD)/stm32/pendulab-$(r).bin)
	$(ARM_PREFIX)size $(foreach r,$(RIGS),$(BUILD)/stm32/pendulab-$(r).elf)

$(BUILD)/stm32/pendulab-%.elf: $(CORE) $(CORE_H) $(STM32_SRC) $(STM32_H) stm32/board_%.c stm32/stm32f103c8.ld
	mkdir -p $(BUILD)/stm32
	$(ARM_PREFIX)gcc $(ARM_CFLAGS) $(RIG_$*) -o $@ $(CORE) $(STM32_SRC) stm32/board_$*.c \
	    $(ARM_LDFLAGS) -Wl,-Map=$(BUILD)/stm32/pendulab-$*.map

$(BUILD)/stm32/pendulab-%.bin: $(BUILD)/stm32/pendulab-%.elf
	$(ARM_PREFIX)objcopy -O binary $< $@

clean:
	rm -rf $(BUILD)
