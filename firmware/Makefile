# Firmware builds. Everything goes under build/ (git-ignored).
#   make            host build: unit tests, the host firmware (pty + plant channel), pid_tool,
#                   trace_tool (the core on a simulated clock against a ToF trace)
#   make test       build and run the unit tests
#   make avr        ATmega328P image (needs avr-g++ and avr-libc), build/avr/stembot.hex
#   make flash PORT=/dev/ttyUSB0   upload with avrdude (Nano, old or new bootloader: BAUD=57600|115200)
#   make fuzz       libFuzzer harness of the serial parser and dispatch (clang, ASan + UBSan),
#                   build/fuzz/fuzz_serial; run it with python -m bench.fuzz_firmware
#   make fuzz-cov   the harness with source coverage (bench.fuzz_firmware --source-coverage)
CXX ?= g++
CXXFLAGS ?= -O2 -g -Wall -Wextra -Werror -std=c++11
SRC := src/protocol.cpp src/pid.cpp src/firmware.cpp
HDR := $(wildcard src/*.h)
B := build/host

all: $(B)/test_firmware $(B)/stembot_fw_host $(B)/pid_tool $(B)/trace_tool

$(B)/test_firmware: tests/test_main.cpp host/memory_hal.h $(SRC) $(HDR) | $(B)
	$(CXX) $(CXXFLAGS) -o $@ tests/test_main.cpp $(SRC)

$(B)/stembot_fw_host: host/main.cpp $(SRC) $(HDR) | $(B)
	$(CXX) $(CXXFLAGS) -pthread -o $@ host/main.cpp $(SRC) -lutil

$(B)/pid_tool: host/pid_tool.cpp src/pid.cpp src/pid.h | $(B)
	$(CXX) $(CXXFLAGS) -o $@ host/pid_tool.cpp src/pid.cpp

$(B)/trace_tool: host/trace_tool.cpp host/memory_hal.h $(SRC) $(HDR) | $(B)
	$(CXX) $(CXXFLAGS) -o $@ host/trace_tool.cpp $(SRC)

$(B):
	mkdir -p $@

test: $(B)/test_firmware
	./$(B)/test_firmware

FUZZ_CXX ?= clang++
FUZZ_FLAGS := -O1 -g -std=c++11 -Wall -Wextra -fno-omit-frame-pointer \
	-fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all
FUZZ_B := build/fuzz

fuzz: $(FUZZ_B)/fuzz_serial

$(FUZZ_B)/fuzz_serial: fuzz/fuzz_serial.cpp $(SRC) $(HDR)
	mkdir -p $(FUZZ_B)
	$(FUZZ_CXX) $(FUZZ_FLAGS) -o $@ fuzz/fuzz_serial.cpp $(SRC)

# The same harness with source-based coverage (no sanitizers), for the bench's line coverage.
fuzz-cov: $(FUZZ_B)/fuzz_serial_cov

$(FUZZ_B)/fuzz_serial_cov: fuzz/fuzz_serial.cpp $(SRC) $(HDR)
	mkdir -p $(FUZZ_B)
	$(FUZZ_CXX) -O0 -g -std=c++11 -fsanitize=fuzzer -fprofile-instr-generate -fcoverage-mapping \
		-o $@ fuzz/fuzz_serial.cpp $(SRC)

AVR_CXX ?= avr-g++
AVR_OBJCOPY ?= avr-objcopy
AVR_FLAGS := -mmcu=atmega328p -DF_CPU=16000000UL -Os -Wall -Wextra -std=gnu++11 \
	-fno-exceptions -fno-rtti -ffunction-sections -fdata-sections -Wl,--gc-sections
AVR_SRC := $(SRC) avr/main.cpp avr/hal_avr.cpp avr/vl6180x.cpp

avr: build/avr/stembot.hex

build/avr/stembot.elf: $(AVR_SRC) $(HDR) $(wildcard avr/*.h)
	mkdir -p build/avr
	$(AVR_CXX) $(AVR_FLAGS) -o $@ $(AVR_SRC)
	avr-size $@ || true

build/avr/stembot.hex: build/avr/stembot.elf
	$(AVR_OBJCOPY) -O ihex -R .eeprom $< $@

PORT ?= /dev/ttyUSB0
BAUD ?= 115200
flash: build/avr/stembot.hex
	avrdude -p m328p -c arduino -P $(PORT) -b $(BAUD) -U flash:w:$<:i

clean:
	rm -rf build

.PHONY: all test fuzz fuzz-cov avr flash clean
