# formlearn_sym embedded C: static libraries, the example main loop, the C tests, the
# benchmark driver and the Cortex-M4F builds, from the generated code in $(GEN).
#
#   make                          host libraries, example, test drivers, benchmark
#   make check VEC=vectors.bin    run the C test drivers on test vectors
#                                 (python -m formlearn_sym.export.verify VEC writes them)
#   make SAN=1 OPT=-O0 BUILD=build-asan check VEC=...   the same under ASan + UBSan
#                                 (-O0: instrumenting the generated units at -O2 is slow)
#   make run-example              agent 1 at 100 Hz for 60 s against the HIL plant
#   make arm                      Cortex-M4F objects and images, double and single
#                                 precision; prints text/data/bss and stack use
#
# Flags: every C file is compiled with -std=c99 -Wall -Wextra -Werror -pedantic.
# CasADi-generated units add -Wno-unused-parameter (their fixed ABI f(arg,res,iw,w,mem)
# leaves parameters unused in leaf functions); single-precision units add
# -Wdouble-promotion -Wfloat-conversion, so any double arithmetic left is an error.

GEN   ?= ../generated
BUILD ?= build
CC    ?= gcc
OPT   ?= -O2
SAN   ?=

CSTD  := -std=c99 -Wall -Wextra -Werror -pedantic
GENW  := -Wno-unused-parameter
F32W  := -Wdouble-promotion -Wfloat-conversion
ifneq ($(SAN),)
SANFLAGS := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer -g
endif
HOSTFLAGS = $(CSTD) $(OPT) $(SANFLAGS) -I$(GEN)
HOST := $(BUILD)/host

ARM_CC   ?= arm-none-eabi-gcc
ARM_SIZE ?= arm-none-eabi-size
ARM_NM   ?= arm-none-eabi-nm
ARM_CPU  := -mcpu=cortex-m4 -mthumb -mfpu=fpv4-sp-d16 -mfloat-abi=hard
# casadi_int = int: 32-bit indices and loop counters on the 32-bit core
ARM_FLAGS = $(CSTD) $(ARM_CPU) -O2 -ffunction-sections -fdata-sections \
            -fstack-usage -fcallgraph-info=su -Dcasadi_int=int -I$(GEN)
ARM_LDFLAGS := $(ARM_CPU) --specs=nano.specs --specs=nosys.specs -Wl,--gc-sections

.PHONY: all lib check run-example arm arm-double arm-single clean
all: lib $(HOST)/example_agent $(HOST)/test_functions $(HOST)/test_functions_f32 \
     $(HOST)/bench_step $(HOST)/bench_step_f32

lib: $(BUILD)/libformlearn_fw.a $(BUILD)/libformlearn_fw_f32.a $(BUILD)/libformlearn_blocks.a

# ---------------------------------------------------------------- host objects
$(HOST)/fl_blocks.o $(HOST)/fl_firmware.o: UNITW := $(GENW)
$(HOST)/fl_firmware_f32.o: UNITW := $(GENW) $(F32W)
$(HOST)/fl_registry_f32.o: UNITW := $(F32W)

$(HOST)/%.o: $(GEN)/%.c $(wildcard $(GEN)/*.h) | $(HOST)
	$(CC) $(HOSTFLAGS) $(UNITW) -c $< -o $@

$(HOST)/%.o: %.c $(wildcard $(GEN)/*.h) | $(HOST)
	$(CC) $(HOSTFLAGS) -c $< -o $@

$(HOST)/%_f32.o: %.c $(wildcard $(GEN)/*.h) | $(HOST)
	$(CC) $(HOSTFLAGS) -DFL_F32 -c $< -o $@

$(BUILD)/libformlearn_fw.a: $(HOST)/fl_firmware.o
	$(AR) rcs $@ $^
$(BUILD)/libformlearn_fw_f32.a: $(HOST)/fl_firmware_f32.o
	$(AR) rcs $@ $^
$(BUILD)/libformlearn_blocks.a: $(HOST)/fl_blocks.o
	$(AR) rcs $@ $^

$(HOST)/example_agent: $(HOST)/example_agent.o $(BUILD)/libformlearn_fw.a $(BUILD)/libformlearn_blocks.a
	$(CC) $(SANFLAGS) $^ -o $@ -lm
$(HOST)/test_functions: $(HOST)/test_functions.o $(HOST)/fl_registry.o \
                        $(BUILD)/libformlearn_fw.a $(BUILD)/libformlearn_blocks.a
	$(CC) $(SANFLAGS) $^ -o $@ -lm
$(HOST)/test_functions_f32: $(HOST)/test_functions_f32.o $(HOST)/fl_registry_f32.o \
                            $(BUILD)/libformlearn_fw_f32.a
	$(CC) $(SANFLAGS) $^ -o $@ -lm
$(HOST)/bench_step: $(HOST)/bench_step.o $(HOST)/fl_registry.o \
                    $(BUILD)/libformlearn_fw.a $(BUILD)/libformlearn_blocks.a
	$(CC) $(SANFLAGS) $^ -o $@ -lm
$(HOST)/bench_step_f32: $(HOST)/bench_step_f32.o $(HOST)/fl_registry_f32.o $(BUILD)/libformlearn_fw_f32.a
	$(CC) $(SANFLAGS) $^ -o $@ -lm

$(HOST) $(BUILD)/arm-double $(BUILD)/arm-single:
	mkdir -p $@

# ---------------------------------------------------------------- checks
# the single-precision driver compares against CasADi's double results: F32TOL is the
# float rounding budget (see docs/export.md)
F32TOL ?= 1e-5
check: $(HOST)/test_functions $(HOST)/test_functions_f32
	@test -n "$(VEC)" || (echo "set VEC=<vectors file>"; exit 2)
	$(HOST)/test_functions $(VEC) 1e-12
	$(HOST)/test_functions_f32 $(VEC) $(F32TOL)

run-example: $(HOST)/example_agent
	$(HOST)/example_agent

# ---------------------------------------------------------------- Cortex-M4F
ARMD := $(BUILD)/arm-double
ARMS := $(BUILD)/arm-single

$(ARMD)/fl_firmware.o: $(GEN)/fl_firmware.c | $(ARMD)
	$(ARM_CC) $(ARM_FLAGS) $(GENW) -c $< -o $@
$(ARMS)/fl_firmware_f32.o: $(GEN)/fl_firmware_f32.c | $(ARMS)
	$(ARM_CC) $(ARM_FLAGS) $(GENW) $(F32W) -c $< -o $@
$(ARMD)/arm_learning.o: arm_main.c | $(ARMD)
	$(ARM_CC) $(ARM_FLAGS) -c $< -o $@
$(ARMD)/arm_experience.o: arm_main.c | $(ARMD)
	$(ARM_CC) $(ARM_FLAGS) -DFL_EXPERIENCE -c $< -o $@
$(ARMS)/arm_learning.o: arm_main.c | $(ARMS)
	$(ARM_CC) $(ARM_FLAGS) $(F32W) -DFL_F32 -c $< -o $@
$(ARMS)/arm_experience.o: arm_main.c | $(ARMS)
	$(ARM_CC) $(ARM_FLAGS) $(F32W) -DFL_F32 -DFL_EXPERIENCE -c $< -o $@
$(ARMD)/%.elf: $(ARMD)/%.o $(ARMD)/fl_firmware.o
	$(ARM_CC) $(ARM_LDFLAGS) $^ -o $@ -lm
$(ARMS)/%.elf: $(ARMS)/%.o $(ARMS)/fl_firmware_f32.o
	$(ARM_CC) $(ARM_LDFLAGS) $^ -o $@ -lm

arm: arm-double arm-single
arm-double: $(ARMD)/arm_learning.elf $(ARMD)/arm_experience.elf
	@echo "== Cortex-M4F, double precision (software double on the single-precision FPU)"
	$(ARM_SIZE) $(ARMD)/fl_firmware.o $^
	@echo "-- largest stack frames (-fstack-usage, bytes):"
	@sort -t'	' -k2 -n -r $(ARMD)/*.su | head -8
	@echo "-- software double routines used:"; $(ARM_NM) -u $(ARMD)/fl_firmware.o | grep -c __aeabi_d || true
arm-single: $(ARMS)/arm_learning.elf $(ARMS)/arm_experience.elf
	@echo "== Cortex-M4F, single precision (fpv4-sp-d16 hardware float)"
	$(ARM_SIZE) $(ARMS)/fl_firmware_f32.o $^
	@echo "-- largest stack frames (-fstack-usage, bytes):"
	@sort -t'	' -k2 -n -r $(ARMS)/*.su | head -8
	@echo "-- software double routines used (must be 0):"; \
	  n=$$($(ARM_NM) -u $(ARMS)/fl_firmware_f32.o | grep -c __aeabi_d); echo $$n; test $$n -eq 0

clean:
	rm -rf $(BUILD)
