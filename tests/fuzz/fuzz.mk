# libFuzzer harnesses (tests/fuzz/README.md), included by the Makefile.
#   make fuzz [FUZZ_SECONDS=60] [FUZZ_TARGETS="png tiff"]   clang, ASan + UBSan, build-fuzz/
# Their seeds and saved crashes are replayed by tests/test_fuzz_regress.c
# in every `make check` (gcc, plain and sanitizer trees).
FUZZ_BUILD   := build-fuzz
FUZZ_CC      ?= clang
FUZZ_CXX     ?= clang++
FUZZ_SECONDS ?= 60
FUZZ_TARGETS ?= config manifest png tiff pgm request
FUZZ_SAN     := -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer
FUZZ_CFLAGS  := -std=c17 -g -O1 -pthread -Wall -Wextra -Wno-unknown-pragmas -Wno-psabi $(FUZZ_SAN) -fsanitize=fuzzer-no-link
FUZZ_CXXFLAGS := -std=c++17 -g -O1 -pthread $(FUZZ_SAN) -fsanitize=fuzzer-no-link
FUZZ_LIB_OBJS := $(C_SRCS:%.c=$(FUZZ_BUILD)/%.o) $(CXX_SRCS:%.cpp=$(FUZZ_BUILD)/%.o)
FUZZ_DAEMON_OBJS := $(patsubst %.c,$(FUZZ_BUILD)/%.o,$(filter-out daemon/main.c,$(wildcard daemon/*.c)))
FUZZ_BINS    := $(FUZZ_TARGETS:%=$(FUZZ_BUILD)/fuzz_%)

$(FUZZ_BUILD)/%.o: %.c
	@mkdir -p $(dir $@)
	$(call msg,CLANG,$@)
	$(Q)$(FUZZ_CC) $(CPPFLAGS) $(PKG_CFLAGS) $(FUZZ_CFLAGS) -c $< -o $@

$(FUZZ_BUILD)/%.o: %.cpp
	@mkdir -p $(dir $@)
	$(call msg,CLANG++,$@)
	$(Q)$(FUZZ_CXX) $(CPPFLAGS) $(LIBCAMERA_CFLAGS) $(OPENCV_CFLAGS) $(FUZZ_CXXFLAGS) -c $< -o $@

$(FUZZ_BUILD)/tests/fuzz/fuzz_png.o: tests/fuzz/fuzz_image.c
	@mkdir -p $(dir $@)
	$(Q)$(FUZZ_CC) $(CPPFLAGS) $(PKG_CFLAGS) $(FUZZ_CFLAGS) -DFUZZ_FORMAT=1 -c $< -o $@
$(FUZZ_BUILD)/tests/fuzz/fuzz_tiff.o: tests/fuzz/fuzz_image.c
	@mkdir -p $(dir $@)
	$(Q)$(FUZZ_CC) $(CPPFLAGS) $(PKG_CFLAGS) $(FUZZ_CFLAGS) -DFUZZ_FORMAT=2 -c $< -o $@
$(FUZZ_BUILD)/tests/fuzz/fuzz_pgm.o: tests/fuzz/fuzz_image.c
	@mkdir -p $(dir $@)
	$(Q)$(FUZZ_CC) $(CPPFLAGS) $(PKG_CFLAGS) $(FUZZ_CFLAGS) -DFUZZ_FORMAT=3 -c $< -o $@

$(FUZZ_BUILD)/libfacet.a: $(FUZZ_LIB_OBJS)
	$(Q)rm -f $@
	$(Q)ar rcs $@ $^

$(FUZZ_BUILD)/fuzz_request: $(FUZZ_BUILD)/tests/fuzz/fuzz_request.o $(FUZZ_BUILD)/tests/fuzz/fuzz_util.o \
		$(FUZZ_DAEMON_OBJS) $(FUZZ_BUILD)/libfacet.a
	$(call msg,LINK,$@)
	$(Q)$(FUZZ_CXX) -fsanitize=fuzzer $(FUZZ_SAN) -pthread -o $@ $^ $(LIBS)

$(FUZZ_BUILD)/fuzz_%: $(FUZZ_BUILD)/tests/fuzz/fuzz_%.o $(FUZZ_BUILD)/tests/fuzz/fuzz_util.o \
		$(FUZZ_BUILD)/libfacet.a
	$(call msg,LINK,$@)
	$(Q)$(FUZZ_CXX) -fsanitize=fuzzer $(FUZZ_SAN) -pthread -o $@ $^ $(LIBS)

fuzz-build: $(FUZZ_BINS)

fuzz: fuzz-build
	scripts/fuzz.sh $(FUZZ_BUILD) $(FUZZ_SECONDS) $(FUZZ_TARGETS)

# The regression replay links the daemon's request handler too.
$(BUILD)/tests/test_fuzz_regress: $(BUILD)/tests/test_fuzz_regress.o $(TEST_HELPER_OBJS) \
		$(filter-out $(BUILD)/daemon/main.o,$(DAEMON_OBJS)) $(BUILD)/libfacet.a
	$(call msg,LINK,$@)
	$(Q)$(CXX) $(LDFLAGS) -o $@ $^ $(LIBS) -lcmocka

.PHONY: fuzz fuzz-build

ifneq ($(filter fuzz fuzz-build,$(MAKECMDGOALS)),)
-include $(shell find $(FUZZ_BUILD) -name '*.d' 2>/dev/null)
endif
