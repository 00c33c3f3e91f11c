# The robot firmware (ATtiny85, avr-gcc, avr-libc) and the simavr shim the arena runs it with.
# `make` here (or `make firmware` at the top): build/swarmbot-<layout>.elf for every layout of swarmlight/link.py,
# build/swarmbot.elf and .hex (the default layout), build/libswarmshim.so; prints the sizes, fails over the limits.
PYTHON ?= python3
CONFIG ?=                  # a config file over config/swarmlight.toml: the link timing the firmware is built for
B := build
FLASH_MAX := 5310          # what the Trinket's bootloader leaves
RAM_MAX := 400             # static RAM (.data + .bss); the rest of the 512 B is the stack
MCU := attiny85
AVR_CFLAGS := -mmcu=$(MCU) -DF_CPU=8000000UL -Os -std=gnu99 -Wall -Wextra -Werror -ffunction-sections \
	-fdata-sections -I. -I$(B)
AVR_LDFLAGS := -Wl,--gc-sections
GEN_FROM := gen_link.py ../swarmlight/link.py ../swarmlight/colours.py ../services/arena/firmware.py \
	../config/swarmlight.toml $(CONFIG)

.PHONY: all sizes dual flash clean

all: sizes $(B)/libswarmshim.so

$(B)/link_gen.h $(B)/link_gen.json $(B)/layouts.mk: $(GEN_FROM)
	@mkdir -p $(B)
	$(PYTHON) gen_link.py $(B) $(CONFIG)
	@touch $(B)/link_gen.h $(B)/link_gen.json $(B)/layouts.mk

-include $(B)/layouts.mk
ELFS := $(LAYOUTS:%=$(B)/swarmbot-%.elf)
# the dual receivers (setpoints and commands in one ELF, docs/protocol.md): `make dual`, not yet in `all`: over the
# flash limit so far (firmware/README.md)
DUAL_ELFS := $(DUAL_LAYOUTS:%=$(B)/swarmbot-%.elf)

$(B)/swarmbot-%.elf: swarmbot.c config.h $(B)/link_gen.h
	avr-gcc $(AVR_CFLAGS) -DLAYOUT_ID=LAYOUT_$(shell echo $* | tr a-z+ A-Z_) -o $@ swarmbot.c $(AVR_LDFLAGS)

$(B)/swarmbot.elf: $(B)/swarmbot-$(DEFAULT_LAYOUT).elf
	cp $< $@

$(B)/swarmbot.hex: $(B)/swarmbot.elf
	avr-objcopy -O ihex -R .eeprom $< $@

$(B)/libswarmshim.so: shim.c
	@mkdir -p $(B)
	gcc -O2 -Wall -Wextra -shared -fPIC -o $@ shim.c -lsimavr

sizes: $(ELFS) $(B)/swarmbot.elf $(B)/swarmbot.hex
	@for f in $(ELFS); do avr-size -A $$f | awk -v f=$$f -v fm=$(FLASH_MAX) -v rm=$(RAM_MAX) \
		'$$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{b=$$2} $$1==".noinit"{n=$$2} \
		END{fl=t+d; ram=d+b+n; printf "%s: flash %d B (limit %d), RAM %d B static (limit %d)\n", f, fl, fm, ram, rm; \
		if (fl > fm || ram > rm) {print f ": over the limit"; exit 1}}' || exit 1; done

dual: $(DUAL_ELFS) $(B)/libswarmshim.so
	@for f in $(DUAL_ELFS); do avr-size -A $$f | awk -v f=$$f -v fm=$(FLASH_MAX) -v rm=$(RAM_MAX) \
		'$$1==".text"{t=$$2} $$1==".data"{d=$$2} $$1==".bss"{b=$$2} $$1==".noinit"{n=$$2} \
		END{fl=t+d; ram=d+b+n; printf "%s: flash %d B (limit %d), RAM %d B static (limit %d)%s\n", f, fl, fm, ram, rm, \
		(fl > fm || ram > rm) ? ": OVER THE LIMIT" : ""}'; done

# the Trinket's bootloader: press its reset button, then flash within 10 s (udev rule: firmware/README.md)
flash: $(B)/swarmbot.hex
	avrdude -c usbtiny -p $(MCU) -U flash:w:$(B)/swarmbot.hex:i

clean:
	rm -rf $(B)
