# softcut: two commands on a fresh Debian machine with Rust: `make demo` and `make test`.
SHELL := /bin/bash
.DEFAULT_GOAL := demo

# apt-get as root, through sudo otherwise.
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
# System packages the build needs: OpenCV 4 headers and libraries (libopencv-dev also brings videoio,
# the camera capture, with its FFmpeg and GStreamer backends), and libclang for the opencv crate's
# binding generator.
APT_PACKAGES := libopencv-dev clang libclang-dev pkg-config
CARGO ?= cargo
BIN := target/release/softcut
PLAN ?= tasks/foam-block.yaml
DEMO_DIR ?= runs/demo

.PHONY: deps build demo test lint bench clean-runs

deps:
	@missing=""; for p in $(APT_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y --no-install-recommends $$missing; \
	else echo "system packages present: $(APT_PACKAGES)"; fi

build: deps
	$(CARGO) build --release --locked

demo: build
	$(BIN) validate $(PLAN)
	$(BIN) plan $(PLAN)
	@# exit 4 (all passages ran, the block not yet separated) is a result to look at, not a failure
	$(BIN) dry-run $(PLAN) --out $(DEMO_DIR) --seed 1 --force; rc=$$?; [ $$rc -eq 0 ] || [ $$rc -eq 4 ] || exit $$rc
	$(BIN) report $(DEMO_DIR)/run.mcap --out $(DEMO_DIR)/report
	@echo "recording: $(DEMO_DIR)/run.mcap   figures: $(DEMO_DIR)/report/index.html"

lint: deps
	$(CARGO) fmt --all -- --check
	@# --release: the same profile as the tests and the demo, so OpenCV's bindings (the opencv
	@# crate's build script, minutes of libclang) are generated once, not once per profile.
	$(CARGO) clippy --release --all-targets --locked -- -D warnings

# The library's, the binary's and the integration tests; not the criterion benches (a minute of
# building on two cores, and clippy above already compiles them): `make bench` runs those.
test: deps lint
	$(CARGO) test --release --locked --lib --bins --tests

bench: deps
	$(CARGO) bench --locked
	$(CARGO) run --release --locked -- bench
