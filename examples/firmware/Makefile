# The speed-controller firmware and its host unit tests.
#
#   make         build/hil_speed_controller (SocketCAN, Linux)
#   make test    unit tests on the host: control law against the Python
#                reference, protocol state machine frame by frame (no CAN needed)
#   make clean
#
# The pack/unpack code is generated here from dbc/hil_bench.dbc by cantools
# (build/generated/, never edited or committed).  Paths are computed from
# this Makefile's location, so `make -C examples/firmware` works from anywhere.

HERE := $(patsubst %/,%,$(dir $(abspath $(lastword $(MAKEFILE_LIST)))))
ROOT := $(abspath $(HERE)/../..)

CANTOOLS ?= $(ROOT)/.venv/bin/cantools
PYTHON ?= $(ROOT)/.venv/bin/python
DBC := $(ROOT)/dbc/hil_bench.dbc

BUILD := $(HERE)/build
GEN := $(BUILD)/generated
OBJ := $(BUILD)/obj

CC ?= cc
CFLAGS ?= -O2
# Not optional: C99 with every warning an error, and no fused multiply-add
# contraction, because the control law must round exactly as the Python
# reference does (GCC contracts by default in its GNU modes and on targets
# with FMA, e.g. aarch64).
ALL_CFLAGS := -std=c99 -Wall -Wextra -Werror $(CFLAGS) -ffp-contract=off -I$(HERE)/src -I$(GEN) -I$(BUILD) -MMD -MP
LDLIBS := -lm

FIRMWARE := $(BUILD)/hil_speed_controller
TESTS := $(BUILD)/test_control_law $(BUILD)/test_node

.PHONY: all test clean
.DELETE_ON_ERROR:

all: $(FIRMWARE)

test: $(TESTS)
	$(BUILD)/test_control_law
	$(BUILD)/test_node

clean:
	rm -rf $(BUILD)

# --use-round: encode physical values with round(), as the bench's codec
# (cantools) does, not by truncation.
$(GEN)/%.c $(GEN)/%.h: $(ROOT)/dbc/%.dbc
	@command -v $(CANTOOLS) >/dev/null || { echo "$(CANTOOLS) not found: run ./scripts/bootstrap in $(ROOT), or make CANTOOLS=/path/to/cantools" >&2; exit 1; }
	@mkdir -p $(GEN)
	$(CANTOOLS) generate_c_source --use-round $< -o $(GEN)

# Test vectors from the Python reference controller (harness.controllers.speed).
$(BUILD)/vectors.h: $(HERE)/tests/make_vectors.py $(wildcard $(ROOT)/harness/controllers/speed/*.py) \
                    $(ROOT)/scenarios/espina_table2_no_load.toml $(DBC)
	@mkdir -p $(BUILD)
	PYTHONPATH=$(ROOT) $(PYTHON) $< $@

$(OBJ)/%.o: $(HERE)/src/%.c | $(GEN)/hil_bench.h
	@mkdir -p $(OBJ)
	$(CC) $(ALL_CFLAGS) -c $< -o $@

$(OBJ)/%.o: $(HERE)/tests/%.c | $(GEN)/hil_bench.h
	@mkdir -p $(OBJ)
	$(CC) $(ALL_CFLAGS) -c $< -o $@

$(OBJ)/hil_bench.o: $(GEN)/hil_bench.c $(GEN)/hil_bench.h
	@mkdir -p $(OBJ)
	$(CC) $(ALL_CFLAGS) -c $< -o $@

$(OBJ)/test_control_law.o $(OBJ)/test_node.o: | $(BUILD)/vectors.h

$(FIRMWARE): $(OBJ)/main.o $(OBJ)/node.o $(OBJ)/e2e.o $(OBJ)/control_law.o $(OBJ)/hil_bench.o
	$(CC) $(LDFLAGS) $^ -o $@ $(LDLIBS)

$(BUILD)/test_control_law: $(OBJ)/test_control_law.o $(OBJ)/control_law.o
	$(CC) $(LDFLAGS) $^ -o $@ $(LDLIBS)

$(BUILD)/test_node: $(OBJ)/test_node.o $(OBJ)/node.o $(OBJ)/e2e.o $(OBJ)/control_law.o $(OBJ)/hil_bench.o
	$(CC) $(LDFLAGS) $^ -o $@ $(LDLIBS)

-include $(wildcard $(OBJ)/*.d)
