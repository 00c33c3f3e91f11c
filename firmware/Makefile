# The robot firmware (ATtiny85, avr-gcc, avr-libc) and the simavr shim the arena runs it with.
# `make` here (or `make firmware` at the top): build/swarmbot-<layout>.elf for every layout of swarmlight/link.py,
# build/swarmbot.elf and .hex (the default layout), build/libswarmshim.so; prints the sizes, fails over the limits.
PYTHON ?= python3
CONFIG ?=                  # a config file over config/swarmlight.toml: the link timing the firmware is built for
B := build
FLASH_MAX := 5310          # what the Trinket's bootloader leaves
RAM_MAX := 400             # static RAM (.data + .bss); the rest of the 512 B is the stack
MCU := attiny85
# -Os and, each measured by leaving it out (dual / setpoint / motion8 B): shared register save/restore
# (-mcall-prologues: 60 / 40 / 8), no phi-to-branch rewrites (-fno-ssa-phiopt: 18 / 20 / 12), no pure/const
# discovery (-fno-ipa-pure-const: 14 / 8 / 6); -flto, -mrelax, -mstrict-X, -fno-inline-small-functions saved nothing
AVR_SIZE_FLAGS := -Os -mcall-prologues -fno-ssa-phiopt -fno-ipa-pure-const
AVR_CFLAGS := -mmcu=$(MCU) -DF_CPU=8000000UL $(AVR_SIZE_FLAGS) -std=gnu99 -Wall -Wextra -Werror -ffunction-sections \
	-fdata-sections -I. -I$(B)
AVR_LDFLAGS := -Wl,--gc-sections
GEN_FROM := gen_link.py ../swarmlight/link.py ../swarmlight/colours.py ../services/arena/firmware.py \
	../config/swarmlight.toml $(CONFIG)

.PHONY: all sizes dual flash clean cflags

all: sizes $(B)/libswarmshim.so

$(B)/link_gen.h $(B)/link_gen.json $(B)/layouts.mk: $(GEN_FROM)
	@mkdir -p $(B)
	$(PYTHON) gen_link.py $(B) $(CONFIG)
	@touch $(B)/link_gen.h $(B)/link_gen.json $(B)/layouts.mk

-include $(B)/layouts.mk
ELFS := $(LAYOUTS:%=$(B)/swarmbot-%.elf)
# the dual receivers (setpoints and commands in one ELF, docs/protocol.md), built and size-checked with the others
DUAL_ELFS := $(DUAL_LAYOUTS:%=$(B)/swarmbot-%.elf)

$(B)/swarmbot-%.elf: swarmbot.c config.h $(B)/link_gen.h Makefile
	avr-gcc $(AVR_CFLAGS) -DLAYOUT_ID=LAYOUT_$(shell echo $* | tr a-z+ A-Z_) -o $@ swarmbot.c $(AVR_LDFLAGS)

$(B)/swarmbot.elf: $(B)/swarmbot-$(DEFAULT_LAYOUT).elf
	cp $< $@

$(B)/swarmbot.hex: $(B)/swarmbot.elf
	avr-objcopy -O ihex -R .eeprom $< $@

$(B)/libswarmshim.so: shim.c
	@mkdir -p $(B)
	gcc -O2 -Wall -Wextra -shared -fPIC -o $@ shim.c -lsimavr

sizes: $(ELFS) $(DUAL_ELFS) $(B)/swarmbot.elf $(B)/swarmbot.hex
	@for f in $(ELFS) $(DUAL_ELFS); do avr-size -A $$f | awk -v f=$$f -v fm=$(FLASH_MAX) -v rm=$(RAM_MAX) \
		'$$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{b=$$2} $$1==".noinit"{n=$$2} \
		END{fl=t+d; ram=d+b+n; printf "%s: flash %d B (limit %d), RAM %d B static (limit %d)\n", f, fl, fm, ram, rm; \
		if (fl > fm || ram > rm) {print f ": over the limit"; exit 1}}' || exit 1; done

dual: sizes $(B)/libswarmshim.so     # the dual receivers are in `all` now; kept for the old name

# the compiler flags of the ELFs (tools/edge_cycles.py builds its probe ELFs with them)
cflags:
	@echo $(AVR_SIZE_FLAGS)

# the Trinket's bootloader: press its reset button, then flash within 10 s (udev rule: firmware/README.md)
flash: $(B)/swarmbot.hex
	avrdude -c usbtiny -p $(MCU) -U flash:w:$(B)/swarmbot.hex:i

clean:
	rm -rf $(B)
