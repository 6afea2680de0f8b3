# Host build of the flextrack node firmware core (no ESP8266 toolchain needed).
#
#   make -C firmware/host                 build/flextrack-node-host, build/test_node_core
#   make -C firmware/host test            build and run the unit tests
#   make -C firmware/host sketch-check    syntax-check the sketch against declaration-only
#                                         stand-ins for the ESP8266 core's headers, and the core
#                                         as C++11 without exceptions or RTTI
#   make -C firmware/host smoke           end-to-end: python3 smoke_test.py (loopback only)
#   make -C firmware/host xtensa          the core built for the ESP8266's CPU (Debian's
#                                         gcc-xtensa-lx106), its code size and static RAM
#   make -C firmware/host clean

CXX      ?= g++
CXXFLAGS ?= -O2
WARN     := -Wall -Wextra -Werror
STD      := -std=c++17
SKETCH   := ../flextrack-node
BUILD    := build
SMOKE_ADDR ?= 127.0.1.200

CORE_SRC := $(SKETCH)/node_core.cpp
CORE_HDR := $(SKETCH)/node_core.h

.PHONY: all test sketch-check smoke xtensa clean

all: $(BUILD)/flextrack-node-host $(BUILD)/test_node_core

$(BUILD):
	mkdir -p $@

$(BUILD)/node_core.o: $(CORE_SRC) $(CORE_HDR) | $(BUILD)
	$(CXX) $(STD) $(CXXFLAGS) $(WARN) -I$(SKETCH) -c $< -o $@

$(BUILD)/flextrack-node-host: host_main.cpp $(BUILD)/node_core.o $(CORE_HDR) | $(BUILD)
	$(CXX) $(STD) $(CXXFLAGS) $(WARN) -I$(SKETCH) host_main.cpp $(BUILD)/node_core.o -o $@

$(BUILD)/test_node_core: test_node_core.cpp $(BUILD)/node_core.o $(CORE_HDR) | $(BUILD)
	$(CXX) $(STD) $(CXXFLAGS) $(WARN) -I$(SKETCH) test_node_core.cpp $(BUILD)/node_core.o -o $@

test: $(BUILD)/test_node_core
	./$(BUILD)/test_node_core

# The sketch is checked in a copy of its folder where config.example.h stands in for config.h
# (the real config.h holds credentials and is not in git). Arduino's builder prepends
# #include <Arduino.h>; -include does the same here. A second copy without config.h must fail
# with the sketch's #error.
SKETCH_FLAGS := -std=gnu++17 -x c++ -fsyntax-only $(WARN) -fno-exceptions -fno-rtti \
                -Iarduino-decls -include Arduino.h

sketch-check: | $(BUILD)
	rm -rf $(BUILD)/sketch-check $(BUILD)/sketch-noconfig
	mkdir -p $(BUILD)/sketch-check/flextrack-node $(BUILD)/sketch-noconfig/flextrack-node
	cp $(SKETCH)/flextrack-node.ino $(SKETCH)/node_core.h $(SKETCH)/node_core.cpp \
	   $(SKETCH)/config.example.h $(BUILD)/sketch-check/flextrack-node/
	cp $(SKETCH)/config.example.h $(BUILD)/sketch-check/flextrack-node/config.h
	cp $(SKETCH)/flextrack-node.ino $(SKETCH)/node_core.h $(BUILD)/sketch-noconfig/flextrack-node/
	$(CXX) $(SKETCH_FLAGS) $(BUILD)/sketch-check/flextrack-node/flextrack-node.ino
	@# The other branches: logging, static address, auto-send at start-up.
	sed -e 's/^#define FLEXTRACK_LOG 0/#define FLEXTRACK_LOG 1/' \
	    -e 's/^#define FLEXTRACK_STATIC_IP 0/#define FLEXTRACK_STATIC_IP 1/' \
	    -e 's/^#define FLEXTRACK_AUTO_SEND_HZ 0/#define FLEXTRACK_AUTO_SEND_HZ 100/' \
	    $(SKETCH)/config.example.h > $(BUILD)/sketch-check/flextrack-node/config.h
	grep -q '^#define FLEXTRACK_LOG 1' $(BUILD)/sketch-check/flextrack-node/config.h
	$(CXX) $(SKETCH_FLAGS) $(BUILD)/sketch-check/flextrack-node/flextrack-node.ino
	$(CXX) -std=c++11 -pedantic -fsyntax-only $(WARN) -fno-exceptions -fno-rtti $(CORE_SRC)
	@if $(CXX) $(SKETCH_FLAGS) $(BUILD)/sketch-noconfig/flextrack-node/flextrack-node.ino \
	      2> $(BUILD)/sketch-noconfig/log; then \
	    echo "sketch-check: the sketch compiled without config.h (expected an #error)"; exit 1; \
	  elif grep -q "config.example.h" $(BUILD)/sketch-noconfig/log; then \
	    echo "sketch-check: missing config.h gives the #error, as it should"; \
	  else \
	    cat $(BUILD)/sketch-noconfig/log; echo "sketch-check: unexpected failure without config.h"; exit 1; \
	  fi
	@echo "sketch-check: ok"

# The ESP8266's compiler (xtensa-lx106, as the ESP8266 Arduino core builds with: -Os,
# -mlongcalls, -mtext-section-literals, no exceptions, no RTTI). Debian's package has no C
# library, so the core is compiled freestanding with xtensa/string.h declaring the four
# functions it calls; nothing is linked. The size of a static NodeCore is its RAM (.bss; the
# ESP-12S has about 80 KB for the user program).
XTENSA_CXX   ?= xtensa-lx106-elf-g++
XTENSA_SIZE  ?= xtensa-lx106-elf-size
XTENSA_FLAGS := -std=c++11 -Os -ffreestanding -fno-exceptions -fno-rtti -mlongcalls \
                -mtext-section-literals -ffunction-sections -fdata-sections $(WARN) \
                -Ixtensa -I$(SKETCH)

xtensa: | $(BUILD)
	$(XTENSA_CXX) $(XTENSA_FLAGS) -c $(CORE_SRC) -o $(BUILD)/node_core.xtensa.o
	$(XTENSA_CXX) $(XTENSA_FLAGS) -c xtensa/static_node.cpp -o $(BUILD)/static_node.xtensa.o
	@$(XTENSA_SIZE) $(BUILD)/node_core.xtensa.o $(BUILD)/static_node.xtensa.o
	@$(XTENSA_SIZE) $(BUILD)/node_core.xtensa.o | awk 'NR==2 { printf "xtensa: node core code %d bytes, constant data %d bytes\n", $$1, $$2 }'
	@$(XTENSA_SIZE) $(BUILD)/static_node.xtensa.o | awk 'NR==2 { printf "xtensa: static RAM of one NodeCore %d bytes (%.1f%% of 80 KB)\n", $$3, 100 * $$3 / 81920 }'

smoke: $(BUILD)/flextrack-node-host
	python3 smoke_test.py --binary $(BUILD)/flextrack-node-host --addr $(SMOKE_ADDR)

clean:
	rm -rf $(BUILD)
