# The flight computer's roll-rate loop in C: `make -C flightsw/c`.
#
#   all      build/arc-fsw-c (the HIL host program) and build/libarcpid.so (the law, for
#            flightsw/c_law.py)
#   asan     the same program and the law's test driver under AddressSanitizer and
#            UndefinedBehaviorSanitizer, in build/asan/; any report aborts the process
#   clean    remove build/
#
# The MAVLink C headers are generated into build/mavlink/ by pymavlink's own generator from
# the common dialect that the installed pymavlink ships; PYTHON names the interpreter whose
# pymavlink that is.

PYTHON ?= python3
CC ?= cc
CFLAGS ?= -O2 -g
BUILD := build

# C99, every warning an error; -ffp-contract=off: no fused multiply-add, so each operation
# rounds as the law says (the Python comparison's bound assumes it)
STRICT := -std=c99 -Wall -Wextra -Werror -Wshadow -Wdouble-promotion -ffp-contract=off
SANITIZE := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
# the generated headers are third-party code: included as system headers, outside -Werror
MAVLINK := $(BUILD)/mavlink/common/mavlink.h
INCLUDES := -Iinclude -isystem $(BUILD)/mavlink

LAW := src/arc_pid.c
HOST := src/arc_fsw_c.c src/arc_link.c src/arc_options.c
HEADERS := $(wildcard include/*.h)

.PHONY: all asan clean
all: $(BUILD)/arc-fsw-c $(BUILD)/libarcpid.so
asan: $(BUILD)/asan/arc-fsw-c $(BUILD)/asan/pid-driver

$(MAVLINK):
	@mkdir -p $(BUILD)
	@xml=$$($(PYTHON) -c 'import os, pymavlink; print(os.path.join(os.path.dirname(pymavlink.__file__), "dialects", "v20", "common.xml"))' 2>/dev/null) || \
	{ echo "$(PYTHON) has no pymavlink: make PYTHON=the-python-of-your-venv" >&2; exit 1; }; \
	test -f "$$xml" || { echo "no common.xml in the pymavlink of $(PYTHON): $$xml" >&2; exit 1; }; \
	rm -rf $(BUILD)/mavlink.tmp; \
	$(PYTHON) -m pymavlink.tools.mavgen --lang=C --wire-protocol=2.0 -o $(BUILD)/mavlink.tmp "$$xml" >/dev/null && \
	rm -rf $(BUILD)/mavlink && mv $(BUILD)/mavlink.tmp $(BUILD)/mavlink

$(BUILD)/arc-fsw-c: $(HOST) $(LAW) $(HEADERS) $(MAVLINK)
	$(CC) $(STRICT) $(CFLAGS) $(INCLUDES) -o $@ $(HOST) $(LAW) -lm

$(BUILD)/libarcpid.so: $(LAW) include/arc_pid.h
	@mkdir -p $(BUILD)
	$(CC) $(STRICT) $(CFLAGS) -fPIC -shared -Iinclude -o $@ $(LAW) -lm

$(BUILD)/asan/arc-fsw-c: $(HOST) $(LAW) $(HEADERS) $(MAVLINK)
	@mkdir -p $(BUILD)/asan
	$(CC) $(STRICT) $(CFLAGS) $(SANITIZE) $(INCLUDES) -o $@ $(HOST) $(LAW) -lm

$(BUILD)/asan/pid-driver: test/pid_driver.c $(LAW) include/arc_pid.h
	@mkdir -p $(BUILD)/asan
	$(CC) $(STRICT) $(CFLAGS) $(SANITIZE) -Iinclude -o $@ test/pid_driver.c $(LAW) -lm

clean:
	rm -rf $(BUILD)
