# facet — plain GNU Makefile. Targets: all check bench demo install uninstall clean fuzz.
#   make SAN=1 ...   AddressSanitizer + UBSan build in build-san/
#   make TSAN=1 ...  ThreadSanitizer build in build-tsan/
#   make check       builds them and runs every test tier (plain, sanitized,
#                    the threaded tests under TSan)
#   make check-arm64 cross-built aarch64 unit tests under qemu-aarch64
PREFIX   ?= /usr/local
LIBDIR   ?= $(PREFIX)/lib
DESTDIR  ?=
SAN      ?= 0
TSAN     ?= 0
ifeq ($(SAN),1)
BUILD    ?= build-san
else ifeq ($(TSAN),1)
BUILD    ?= build-tsan
else
BUILD    ?= build
endif

# make V=1 shows the full command lines.
V        ?= 0
ifeq ($(V),0)
Q        := @
msg       = @printf '  %-7s %s\n' $(1) $(2)
else
Q        :=
msg       =
endif

CC       ?= gcc
CXX      ?= g++
PKG_CONFIG ?= pkg-config

WARN     := -Wall -Wextra -Werror -Wshadow -Wpointer-arith -Wstrict-prototypes \
            -Wmissing-prototypes -Wformat=2 -Wundef -Wvla -Wno-psabi
OPT      ?= -O2
CPPFLAGS += -I. -D_GNU_SOURCE -MMD -MP
CFLAGS   += -std=c17 $(OPT) -g -pthread $(WARN) -fno-strict-aliasing
CXXFLAGS += -std=c++17 $(OPT) -g -pthread -Wall -Wextra -Werror
LDFLAGS  += -pthread -Wl,--as-needed
ifeq ($(SAN),1)
SANFLAGS := -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=all
CFLAGS   += $(SANFLAGS)
CXXFLAGS += $(SANFLAGS)
LDFLAGS  += $(SANFLAGS)
endif
ifeq ($(TSAN),1)
TSANFLAGS := -fsanitize=thread -fno-omit-frame-pointer
CFLAGS   += $(TSANFLAGS)
CXXFLAGS += $(TSANFLAGS)
LDFLAGS  += $(TSANFLAGS)
endif

# --- required libraries ---------------------------------------------------
REQ_PKGS := libpng libdeflate libtiff-4 jansson inih libsystemd libcrypto libmd libmicrohttpd libturbojpeg cairo fontconfig freetype2 sqlite3 libmosquitto
PKG_CFLAGS := $(shell $(PKG_CONFIG) --cflags $(REQ_PKGS))
PKG_LIBS   := $(shell $(PKG_CONFIG) --libs $(REQ_PKGS))

# --- optional backends, probed (ustreamer style) --------------------------
HAVE_ARAVIS    := $(shell $(PKG_CONFIG) --exists aravis-0.8 && echo 1)
HAVE_GPIOD     := $(shell $(PKG_CONFIG) --exists libgpiod && echo 1)
GPIOD_MAJOR    := $(firstword $(subst ., ,$(shell $(PKG_CONFIG) --modversion libgpiod 2>/dev/null)))
HAVE_LIBCAMERA := $(shell $(PKG_CONFIG) --exists libcamera && echo 1)
# Debian ships opencv4.pc only with the full libopencv-dev; the three
# modules we use are found by their headers.
OPENCV_INC     ?= /usr/include/opencv4
HAVE_OPENCV    := $(shell test -f $(OPENCV_INC)/opencv2/calib3d.hpp && echo 1)

C_SRCS   := $(wildcard common/*.c model/*.c io/*.c config/*.c core/*.c drivers/*.c calib/*.c)
CXX_SRCS :=
C_SRCS   := $(filter-out drivers/aravis%.c drivers/gpiod%.c,$(C_SRCS))
# Aravis, libcamera and OpenCV are reached through modules (common/module.h)
# that facet and facetd load on first use: the binaries do not link them.
MODDIR   := $(BUILD)/lib/facet
MODULES  :=
ifeq ($(HAVE_ARAVIS),1)
CPPFLAGS   += -DFACET_HAVE_ARAVIS=1
PKG_CFLAGS += $(shell $(PKG_CONFIG) --cflags aravis-0.8)
ARAVIS_LIBS := $(shell $(PKG_CONFIG) --libs aravis-0.8)
MODULES    += $(MODDIR)/facet-aravis.so
endif
ifeq ($(HAVE_GPIOD),1)
C_SRCS     += $(wildcard drivers/gpiod.c drivers/gpiod_v$(GPIOD_MAJOR).c)
CPPFLAGS   += -DFACET_HAVE_GPIOD=1 -DFACET_GPIOD_MAJOR=$(GPIOD_MAJOR)
PKG_CFLAGS += $(shell $(PKG_CONFIG) --cflags libgpiod)
PKG_LIBS   += $(shell $(PKG_CONFIG) --libs libgpiod)
endif
ifeq ($(HAVE_LIBCAMERA),1)
CPPFLAGS   += -DFACET_HAVE_LIBCAMERA=1
LIBCAMERA_CFLAGS := $(shell $(PKG_CONFIG) --cflags libcamera)
LIBCAMERA_LIBS := $(shell $(PKG_CONFIG) --libs libcamera)
MODULES    += $(MODDIR)/facet-libcamera.so
endif
ifeq ($(HAVE_OPENCV),1)
CPPFLAGS   += -DFACET_HAVE_OPENCV=1
OPENCV_CFLAGS := -I$(OPENCV_INC)
OPENCV_LIBS := -lopencv_calib3d -lopencv_imgproc -lopencv_core
MODULES    += $(MODDIR)/facet-opencv.so
endif

LIB_OBJS := $(C_SRCS:%.c=$(BUILD)/%.o) $(CXX_SRCS:%.cpp=$(BUILD)/%.o)
# On x86-64 the per-pixel files of the fit are also built for x86-64-v3
# (AVX2) and x86-64-v4 (AVX-512), as model/%-v3.o and model/%-v4.o;
# model/fit.c runs the build the CPU supports (model/fit_internal.h).
FIT_PIXEL_SRCS := model/fit_pixels.c model/fit_normals.c
FIT_ISAS := $(if $(findstring x86_64,$(shell $(CC) -dumpmachine)),v3 v4)
FIT_ISA_OBJS := $(foreach i,$(FIT_ISAS),$(FIT_PIXEL_SRCS:%.c=$(BUILD)/%-$(i).o))
LIB_OBJS += $(FIT_ISA_OBJS)
CLI_OBJS := $(patsubst %.c,$(BUILD)/%.o,$(wildcard cli/*.c))
DAEMON_OBJS := $(patsubst %.c,$(BUILD)/%.o,$(wildcard daemon/*.c))
TEST_SRCS := $(wildcard tests/test_*.c)
TEST_BINS := $(TEST_SRCS:tests/%.c=$(BUILD)/tests/%)
BENCH_SRCS := $(wildcard tests/bench_*.c tests/tool_*.c)
BENCH_BINS := $(BENCH_SRCS:tests/%.c=$(BUILD)/tests/%)
TEST_HELPER_OBJS := $(patsubst %.c,$(BUILD)/%.o,$(wildcard tests/helpers/*.c))
LIBS := $(PKG_LIBS) -lm

# facet, the command-line tool, links the static archives of the libraries
# it uses when they are all installed (Debian's -dev packages ship them): every
# command starts in 5 ms instead of 13, without mapping and relocating 35
# shared libraries (cairo's X libraries are not even linked: nothing of
# them is referenced). STATIC_LIBS=0 links the shared ones, as facetd, the
# tests and the sanitizer builds always do; a library's security update
# then needs no rebuild of facet (docs/architecture.md, "Build rules").
STATIC_LIBS ?= $(if $(filter 1,$(SAN) $(TSAN)),0,1)
CLI_PKGS := libpng libdeflate libtiff-4 jansson inih libmd cairo fontconfig freetype2 sqlite3 \
	    $(if $(filter 1,$(HAVE_GPIOD)),libgpiod)
ifeq ($(STATIC_LIBS),1)
CLI_L := $(filter-out -lm -lpthread -ldl -lrt -lc,\
	 $(shell $(PKG_CONFIG) --static --libs-only-l $(CLI_PKGS)) -lstdc++)
LIB_PATH := $(shell $(CC) -print-search-dirs | sed -n 's/^libraries: =//p' | tr ':' ' ')
# Each library once (their order does not matter inside a link group), and
# those without an archive on the search path: if any lacks one (a cross
# toolchain, a partial install), all stay shared rather than mixing an
# archive with a library whose own archive is missing.
CLI_A := $(sort $(CLI_L))
CLI_MISSING := $(shell for l in $(patsubst -l%,%,$(CLI_A)); do f=; for d in $(LIB_PATH); do \
	 test -f "$$d/lib$$l.a" && f=1 && break; done; test -n "$$f" || echo "$$l"; done)
ifeq ($(CLI_MISSING),)
CLI_LIBS := -static-libgcc -Wl,--start-group -Wl,-Bstatic $(CLI_A) -Wl,--end-group -Wl,-Bdynamic
endif
endif

BINS := $(BUILD)/facet $(BUILD)/facetd $(MODULES)

# Keep intermediate objects (test programs' .o files): no rebuild, no "rm" noise.
.SECONDARY:

.PHONY: all tests check check-plain check-san bench demo install uninstall clean deps check-vm \
	check-layers check-tsan check-arm64 fuzz
all: $(BINS)

$(BUILD)/%.o: %.c
	@mkdir -p $(dir $@)
	$(call msg,CC,$@)
	$(Q)$(CC) $(CPPFLAGS) $(PKG_CFLAGS) $(CFLAGS) -c $< -o $@

$(BUILD)/%.o: %.cpp
	@mkdir -p $(dir $@)
	$(call msg,CXX,$@)
	$(Q)$(CXX) $(CPPFLAGS) $(LIBCAMERA_CFLAGS) $(OPENCV_CFLAGS) $(CXXFLAGS) -c $< -o $@

# The fit's hot loop: -O3 for vectorisation (model/fit.c picks the AVX2 or
# AVX-512 build at run time where the CPU has it).
# -fno-math-errno/-fno-trapping-math let sqrt and selects vectorise, and
# -ffp-contract=off: no FMA contraction by the compiler (the hot loops fuse
# theirs explicitly where the build has FMA, fk_fma), so the builds with
# the same lane count and fusing (AVX2, NEON) compute the same IEEE double
# operations and the fit's results depend on the CPU only in the last bits
# (AVX-512: 8 lanes; x86 baseline: no FMA; docs/fit.md); the fit reads
# neither errno nor FP exception flags. No -ffast-math: results must not
# depend on reassociation, and NaN marks unusable samples.
FIT_OPT := -O3 -fno-math-errno -fno-trapping-math -ffp-contract=off --param vect-max-version-for-alias-checks=40
$(BUILD)/model/fit.o $(FIT_PIXEL_SRCS:%.c=$(BUILD)/%.o) $(FIT_ISA_OBJS): OPT := $(FIT_OPT)
$(BUILD)/model/%-v3.o: model/%.c
	@mkdir -p $(dir $@)
	$(call msg,CC,$@)
	$(Q)$(CC) $(CPPFLAGS) -DFACET_FIT_ISA=v3 $(PKG_CFLAGS) $(CFLAGS) -march=x86-64-v3 -c $< -o $@
$(BUILD)/model/%-v4.o: model/%.c
	@mkdir -p $(dir $@)
	$(call msg,CC,$@)
	$(Q)$(CC) $(CPPFLAGS) -DFACET_FIT_ISA=v4 $(PKG_CFLAGS) $(CFLAGS) -march=x86-64-v4 -c $< -o $@
ifneq ($(FIT_ISAS),)
$(BUILD)/model/fit.o: CPPFLAGS += -DFACET_FIT_ISAS=1
endif
# The merge's per-pixel kernels (io/merge.c: per frame and per light), the
# same flags for the same reasons; its results are bit-identical to -O2's.
$(BUILD)/io/merge.o: OPT := -O3 -fno-math-errno -fno-trapping-math -ffp-contract=off

# Modules: position-independent objects of their own, only the ABI string and
# the ops table exported (default visibility), every library they need linked
# in; -z defs catches a missing one at build time (not under the sanitizers,
# whose runtime the executable brings).
MOD_CFLAGS := -fPIC -fvisibility=hidden
MOD_LDFLAGS := -shared $(if $(filter 1,$(SAN) $(TSAN)),,-Wl,-z,defs)
$(BUILD)/pic/%.o: %.c
	@mkdir -p $(dir $@)
	$(call msg,CC,$@)
	$(Q)$(CC) $(CPPFLAGS) $(PKG_CFLAGS) $(CFLAGS) $(MOD_CFLAGS) -c $< -o $@

$(BUILD)/pic/%.o: %.cpp
	@mkdir -p $(dir $@)
	$(call msg,CXX,$@)
	$(Q)$(CXX) $(CPPFLAGS) $(LIBCAMERA_CFLAGS) $(OPENCV_CFLAGS) $(CXXFLAGS) $(MOD_CFLAGS) -c $< -o $@

$(MODDIR)/facet-aravis.so: $(addprefix $(BUILD)/pic/,drivers/aravis.o drivers/unpack12.o \
		common/err.o common/clock.o common/parse.o)
	@mkdir -p $(dir $@)
	$(call msg,LINK,$@)
	$(Q)$(CC) $(LDFLAGS) $(MOD_LDFLAGS) -o $@ $^ $(ARAVIS_LIBS) -lm

$(MODDIR)/facet-libcamera.so: $(BUILD)/pic/drivers/libcamera_shim.o
	@mkdir -p $(dir $@)
	$(call msg,LINK,$@)
	$(Q)$(CXX) $(LDFLAGS) $(MOD_LDFLAGS) -o $@ $^ $(LIBCAMERA_LIBS)

$(MODDIR)/facet-opencv.so: $(BUILD)/pic/calib/cv_shim.o
	@mkdir -p $(dir $@)
	$(call msg,LINK,$@)
	$(Q)$(CXX) $(LDFLAGS) $(MOD_LDFLAGS) -o $@ $^ $(OPENCV_LIBS)

# Where an installed facet finds its modules (beside the executable first).
$(BUILD)/common/module.o: CPPFLAGS += -DFACET_MODULE_DIR='"$(LIBDIR)/facet"'

# The web page's files, as installed (http.web_dir overrides it).
$(BUILD)/daemon/http.o: CPPFLAGS += -DFACETD_WEB_DIR='"$(PREFIX)/share/facet/web"'

# GCC 12's aarch64 vectoriser stops with an internal compiler error
# (vect_transform_reduction) on one loop of this test.
ifneq ($(findstring aarch64,$(CC)),)
$(BUILD)/tests/test_render.o: CFLAGS += -fno-tree-vectorize
endif

$(BUILD)/libfacet.a: $(LIB_OBJS)
	@mkdir -p $(dir $@)
	$(call msg,AR,$@)
	$(Q)rm -f $@
	$(Q)ar rcs $@ $^

# C only (the C++ shims are modules); --as-needed drops every library a
# binary does not use.
$(BUILD)/facet: $(CLI_OBJS) $(BUILD)/libfacet.a
	$(call msg,LINK,$@)
	$(Q)$(CC) $(LDFLAGS) -o $@ $(CLI_OBJS) $(BUILD)/libfacet.a $(CLI_LIBS) $(LIBS)

$(BUILD)/facetd: $(DAEMON_OBJS) $(BUILD)/libfacet.a
	$(call msg,LINK,$@)
	$(Q)$(CC) $(LDFLAGS) -o $@ $(DAEMON_OBJS) $(BUILD)/libfacet.a $(LIBS)

# Tests that load modules find them in $(MODDIR), beside their directory.
$(BUILD)/tests/%: $(BUILD)/tests/%.o $(TEST_HELPER_OBJS) $(BUILD)/libfacet.a | $(MODULES)
	$(call msg,LINK,$@)
	$(Q)$(CC) $(LDFLAGS) -o $@ $< $(TEST_HELPER_OBJS) $(BUILD)/libfacet.a $(LIBS) -lcmocka

# The aravis test runs Aravis's own fake camera in the test process.
$(BUILD)/tests/test_aravis: LIBS += $(ARAVIS_LIBS)

tests: $(BINS) $(TEST_BINS) $(BENCH_BINS)

# Both tiers; the runner prints one summary line last ("N passed, N failed").
check: deps check-layers
	$(MAKE) tests
	$(MAKE) SAN=1 tests
	scripts/run-tests.sh build build-san
	$(MAKE) check-tsan

# The tests that run several threads (fit, sequencer, merge, output writers, daemon worker), under
# ThreadSanitizer: any report fails them (the program exits 66).
TSAN_TESTS := test_fit test_sequencer test_merge test_output t_daemon_lifecycle.sh
check-tsan:
	$(MAKE) TSAN=1 build-tsan/facet build-tsan/facetd \
		$(addprefix build-tsan/tests/,$(filter test_%,$(TSAN_TESTS)))
	$(MAKE) build/facet
	TSAN_OPTIONS="halt_on_error=1 exitcode=66 second_deadlock_stack=1" \
		FACET_CLI=$(CURDIR)/build/facet TESTS="$(TSAN_TESTS)" scripts/run-tests.sh build-tsan

check-plain: tests
	scripts/run-tests.sh $(BUILD)

check-san:
	$(MAKE) SAN=1 tests
	scripts/run-tests.sh build-san

# 64-bit ARM: cross-built unit tests under qemu-aarch64, and the fit's maps
# against x86-64 on the round-trip set (scripts/check-arm64.sh).
check-arm64:
	scripts/check-arm64.sh

# Includes point down the layers only (docs/architecture.md).
check-layers:
	@scripts/check-layers.sh

check-vm: tests
	tests/vm/run.sh $(BUILD)

bench: deps
	$(MAKE) tests
	scripts/bench.sh $(BUILD)

demo: deps
	$(MAKE) all $(BUILD)/tests/tool_compare
	scripts/demo.sh $(BUILD)

deps:
	@scripts/install-deps.sh

install: all
	install -d $(DESTDIR)$(PREFIX)/bin $(DESTDIR)$(PREFIX)/sbin
	install -m 0755 $(BUILD)/facet $(DESTDIR)$(PREFIX)/bin/facet
	install -m 0755 $(BUILD)/facetd $(DESTDIR)$(PREFIX)/sbin/facetd
	$(if $(MODULES),install -d $(DESTDIR)$(LIBDIR)/facet)
	$(if $(MODULES),install -m 0644 $(MODULES) $(DESTDIR)$(LIBDIR)/facet/)
	scripts/install-data.sh "$(DESTDIR)" "$(PREFIX)"

# Removes what install wrote (an edited /etc/facet/facet.conf stays).
uninstall:
	rm -f $(DESTDIR)$(PREFIX)/bin/facet $(DESTDIR)$(PREFIX)/sbin/facetd
	rm -f $(addprefix $(DESTDIR)$(LIBDIR)/facet/,$(notdir $(MODULES)))
	$(if $(MODULES),-rmdir $(DESTDIR)$(LIBDIR)/facet 2>/dev/null)
	$(if $(DESTDIR),-rmdir $(DESTDIR)$(PREFIX)/bin $(DESTDIR)$(PREFIX)/sbin 2>/dev/null)
	scripts/install-data.sh --uninstall "$(DESTDIR)" "$(PREFIX)"

clean:
	rm -rf build build-san build-fuzz build-tsan build-arm64

# libFuzzer harnesses: make fuzz [FUZZ_SECONDS=60]
include tests/fuzz/fuzz.mk

-include $(shell find $(BUILD) -name '*.d' 2>/dev/null)
