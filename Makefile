# stripeline: one Makefile for set-up, tests, benchmarks and the simulated station.
# `make demo` and `make test` work on a fresh Debian machine: they install what is missing.

PYTHON   ?= python3
VENV     ?= .venv
PY       := $(VENV)/bin/python
PIP      := $(VENV)/bin/pip
STAMP    := $(VENV)/.installed
# Debian packages the station needs: the 8051 toolchain and simulator, a pty bridge,
# and a real browser for the dashboard test.
APT_PKGS := sdcc sdcc-ucsim socat chromium chromium-driver
APT_BINS := sdcc s51 socat chromium chromedriver

.PHONY: setup sysdeps venv lock test hil firmware bench demo soak fuzz clean

# The C peak kernel: the editable install of edge/ compiles it in place (edge/setup.py), again when its source changes.
KERNEL   := edge/stripeline/edge/laser/_peaks_kernel.json
setup: sysdeps venv $(KERNEL)
	@$(PY) -m stripeline.edge.laser.native || true  # says whether peaks run in C or (and why) on numpy

sysdeps:
	@missing=""; for b in $(APT_BINS); do command -v $$b >/dev/null 2>&1 || missing="$$missing $$b"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages (missing:$$missing)"; \
	  if [ "$$(id -u)" != 0 ]; then SUDO=sudo; else SUDO=; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $(APT_PKGS) >/dev/null \
	  || { echo "apt-get failed: install $(APT_PKGS) by hand, then re-run make"; exit 1; }; \
	fi

venv: $(STAMP)

# The four Python parts (proto/, edge/, host/, sim/), editable, in one stripeline namespace; every
# package, direct or not, at the version requirements.lock names.
PARTS    := proto edge host sim
PART_REQS := -e ./proto[zenoh] -e ./edge[train] -e ./host -e ./sim -r tests/requirements.txt

# pip itself and the parts' build backend (setuptools, --build-constraint) are pinned there too.
LOCK     := -c requirements.lock --build-constraint requirements.lock
$(STAMP): $(foreach p,$(PARTS),$(p)/pyproject.toml) edge/setup.py sim/setup.py tests/requirements.txt requirements.lock
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q -c requirements.lock --upgrade pip
	$(PIP) install -q $(LOCK) $(PART_REQS)
	touch $(STAMP)

$(KERNEL): edge/stripeline/edge/laser/_peaks.c edge/setup.py | $(STAMP)
	$(PIP) install -q --no-deps --build-constraint requirements.lock -e ./edge

# Re-pin the whole tree after changing a part's dependencies (then commit requirements.lock); the build
# backend's pin (the lock's last lines) is kept as it is.
BUILD_PINS := /^\# the parts. build backend/,$$p
lock: $(STAMP)
	{ head -n 1 requirements.lock; $(PIP) freeze --all --exclude-editable | grep -v '^setuptools=='; \
	  sed -n '$(BUILD_PINS)' requirements.lock; } > requirements.lock.new
	mv requirements.lock.new requirements.lock

firmware: sysdeps
	$(MAKE) -C mcu

# The whole suite: firmware build and its host-gcc unit tests, then every Python test
# (the HIL tests against the real firmware in s51 included).
test: setup
	@if [ -f mcu/Makefile ]; then $(MAKE) -C mcu && $(MAKE) -C mcu test; fi
	$(PY) -m pytest -q

hil: setup
	$(MAKE) -C mcu
	$(PY) -m pytest -q -m hil

# Figures, not assertions: each bench/bench_*.py prints what it measured.
bench: setup
	@if [ -f mcu/Makefile ]; then $(MAKE) -s -C mcu; fi
	@for f in bench/bench_*.py; do echo "== $$f"; $(PY) $$f || exit 1; done

demo: setup
	$(MAKE) -C mcu
	$(VENV)/bin/stripeline demo

# The whole emulated station at full speed with faults injected; prints JSON (SOAK_S=3600 for an hour).
SOAK_S ?= 600
soak: setup
	$(MAKE) -s -C mcu all wrap
	$(PY) -m stripeline.sim.soak --duration $(SOAK_S) --out out/soak.json

# Every fuzz harness for FUZZ_SECONDS each (libFuzzer+ASan+UBSan on the firmware, Hypothesis on the Python
# side); prints JSON (runs, crashes). clang is needed here only, so only this target installs it.
FUZZ_SECONDS ?= 60
FUZZ_APT := clang libclang-rt-14-dev
fuzz: setup
	@test -n "$$(ls /usr/lib/llvm-*/lib/clang/*/lib/linux/libclang_rt.fuzzer-x86_64.a 2>/dev/null)" && command -v clang >/dev/null || { \
	  echo "installing Debian packages for the firmware fuzzers ($(FUZZ_APT))"; \
	  if [ "$$(id -u)" != 0 ]; then SUDO=sudo; else SUDO=; fi; \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $(FUZZ_APT) >/dev/null \
	  || { echo "apt-get failed: install $(FUZZ_APT) by hand, then re-run make fuzz"; exit 1; }; }
	$(PY) -W ignore fuzz/run.py --seconds $(FUZZ_SECONDS)

clean:
	rm -rf build out .pytest_cache
	@if [ -f mcu/Makefile ]; then $(MAKE) -C mcu clean; fi
