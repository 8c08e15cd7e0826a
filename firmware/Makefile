# holofc firmware: host tests, AVR images, simavr co-simulation.
#   make test     host gcc build of the logic + fakes, runs the unit tests
#   make logic    the boards' logic as a host shared library (holofc/sim/world/emu_boards.py)
#   make avr      both ELFs for the ATmega1284P at 20 MHz, with a size report
#   make sim      the co-simulation library + both ELFs (holofc/sim/world/fw_boards.py),
#                 needs avr-gcc, libsimavr-dev, libelf-dev
#   make flash-uc / flash-imu   avrdude, see README.md

FW        := $(abspath $(dir $(lastword $(MAKEFILE_LIST))))
BUILD     := $(FW)/build
GOLDEN    ?= $(FW)/../tests/golden/protocol_vectors.json
PYTHON    ?= python3

# ---------------------------------------------------------------- host ----
CC        ?= cc
HOST_CFLAGS := -std=c99 -O1 -g -Wall -Wextra -Werror -Wshadow -Wconversion -Wstrict-prototypes \
               -Wmissing-prototypes -fno-common
SANITIZE  ?= -fsanitize=address,undefined -fno-sanitize-recover=all
HB        := $(BUILD)/host

COMMON_SRC := common/protocol.c
UC_SRC     := uc_board/uc_logic.c uc_board/uc_app.c
IMU_SRC    := imu_board/imu_logic.c imu_board/imu_app.c
HOSTHAL    := hal/host/hal_host.c

TESTS := test_protocol test_uc test_imu test_golden

.PHONY: all test logic avr sim clean flash-uc flash-imu size

all: test avr

$(HB) $(BUILD)/avr $(BUILD)/sim:
	mkdir -p $@

# Golden vectors -> C header at build time (python3); without the JSON the
# test reports SKIP, so the rest of the suite still runs.
$(HB)/golden_vectors.h: tools/golden2c.py $(wildcard $(GOLDEN)) | $(HB)
	$(PYTHON) tools/golden2c.py $(GOLDEN) $@

$(HB)/test_protocol: test/test_protocol.c $(COMMON_SRC) test/check.h | $(HB)
	$(CC) $(HOST_CFLAGS) $(SANITIZE) -o $@ test/test_protocol.c $(COMMON_SRC)

$(HB)/test_golden: test/test_golden.c $(COMMON_SRC) $(HB)/golden_vectors.h test/check.h | $(HB)
	$(CC) $(HOST_CFLAGS) $(SANITIZE) -I$(HB) -o $@ test/test_golden.c $(COMMON_SRC)

$(HB)/test_uc: test/test_uc.c $(COMMON_SRC) $(UC_SRC) $(HOSTHAL) test/check.h \
               uc_board/*.h hal/*.h hal/host/*.h | $(HB)
	$(CC) $(HOST_CFLAGS) $(SANITIZE) -o $@ test/test_uc.c $(COMMON_SRC) $(UC_SRC) $(HOSTHAL)

$(HB)/test_imu: test/test_imu.c $(COMMON_SRC) $(IMU_SRC) $(HOSTHAL) test/check.h \
                imu_board/*.h hal/*.h hal/host/*.h | $(HB)
	$(CC) $(HOST_CFLAGS) $(SANITIZE) -o $@ test/test_imu.c $(COMMON_SRC) $(IMU_SRC) $(HOSTHAL)

test: $(addprefix $(HB)/,$(TESTS))
	@set -e; for t in $(TESTS); do $(HB)/$$t; done
	@echo "host tests: all passed"

# The same logic files the boards run, for the emulated boards (ctypes): no HAL, no app.
LOGIC_LIB := $(HB)/libholofc_logic.so
LOGIC_SRC := $(COMMON_SRC) uc_board/uc_logic.c imu_board/imu_logic.c sim/logic_py.c
$(LOGIC_LIB): $(LOGIC_SRC) common/*.h uc_board/*.h imu_board/*.h | $(HB)
	$(CC) $(HOST_CFLAGS) -O2 -fPIC -shared -o $@.tmp $(LOGIC_SRC) && mv $@.tmp $@

logic: $(LOGIC_LIB)

# ----------------------------------------------------------------- AVR ----
AVR_CC    := avr-gcc
AVR_SIZE  := avr-size
MCU       := atmega1284p
F_CPU     := 20000000UL
AVR_CFLAGS := -mmcu=$(MCU) -DF_CPU=$(F_CPU) -std=c99 -Os -g -Wall -Wextra -Werror -Wshadow \
              -Wstrict-prototypes -ffunction-sections -fdata-sections -fshort-enums
AVR_LDFLAGS := -mmcu=$(MCU) -Wl,--gc-sections
AB        := $(BUILD)/avr

HAL_AVR_CORE := hal/avr/hal_avr_core.c hal/avr/hal_avr_uart.c hal/avr/hal_avr_i2c.c
UC_AVR_SRC   := $(COMMON_SRC) $(UC_SRC) uc_board/main_avr.c $(HAL_AVR_CORE) hal/avr/hal_avr_servo.c \
                hal/avr/hal_avr_ucin.c
IMU_AVR_SRC  := $(COMMON_SRC) $(IMU_SRC) imu_board/main_avr.c $(HAL_AVR_CORE) hal/avr/hal_avr_adc.c
AVR_HDRS     := $(wildcard common/*.h hal/*.h hal/avr/*.h uc_board/*.h imu_board/*.h)

$(AB)/uc_board.elf: $(UC_AVR_SRC) $(AVR_HDRS) | $(BUILD)/avr
	$(AVR_CC) $(AVR_CFLAGS) $(AVR_LDFLAGS) -o $@ $(UC_AVR_SRC)

$(AB)/imu_board.elf: $(IMU_AVR_SRC) $(AVR_HDRS) | $(BUILD)/avr
	$(AVR_CC) $(AVR_CFLAGS) $(AVR_LDFLAGS) -o $@ $(IMU_AVR_SRC)

%.hex: %.elf
	avr-objcopy -O ihex -R .eeprom -R .fuse -R .lock -R .signature $< $@

avr: $(AB)/uc_board.elf $(AB)/imu_board.elf $(AB)/uc_board.hex $(AB)/imu_board.hex
	@$(MAKE) --no-print-directory size

size:
	@for e in uc_board imu_board; do \
	  echo "== $$e.elf (ATmega1284P: 128 KiB flash, 16 KiB SRAM)"; \
	  $(AVR_SIZE) --format=avr --mcu=$(MCU) $(AB)/$$e.elf | grep -E 'Program|Data'; \
	done

# -------------------------------------------------------------- simavr ----
SIMAVR_CFLAGS := $(shell pkg-config --cflags simavr 2>/dev/null || echo -I/usr/include/simavr)
SIMAVR_LIBS   := $(shell pkg-config --libs simavr 2>/dev/null || echo -lsimavr) -lelf
COSIM_LIB     := $(BUILD)/sim/libholofc_cosim.so

$(COSIM_LIB): sim/cosim.c sim/cosim.h | $(BUILD)/sim
	$(CC) -std=gnu99 -O2 -g -Wall -Wextra -Werror -fPIC -shared $(SIMAVR_CFLAGS) -o $@.tmp \
	    sim/cosim.c $(SIMAVR_LIBS) && mv $@.tmp $@

sim: $(COSIM_LIB) $(AB)/uc_board.elf $(AB)/imu_board.elf

# ---------------------------------------------------------------- flash ----
# Fuses for a 20 MHz crystal, BOD 4.3 V, JTAG off, SPI programming on: see README.md.
AVRDUDE_PROG ?= usbasp
AVRDUDE := avrdude -p m1284p -c $(AVRDUDE_PROG)
FUSES   := -U lfuse:w:0xD7:m -U hfuse:w:0xD9:m -U efuse:w:0xFC:m

flash-uc: $(AB)/uc_board.hex
	$(AVRDUDE) $(FUSES) -U flash:w:$<:i

flash-imu: $(AB)/imu_board.hex
	$(AVRDUDE) $(FUSES) -U flash:w:$<:i

clean:
	rm -rf $(BUILD)
