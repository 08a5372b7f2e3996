# The two commands of the README: `make demo` and `make test`. Each creates or refreshes .venv,
# installs what it needs, then runs. System packages come from here too (apt-get when root).

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
EXTRAS := scoring,synth,shards,dask,server,zoo,dev
STAMP  := $(VENV)/.installed

.PHONY: demo test lint typecheck system-deps test-deps oracle clean _space_venv

# graspnetAPI 1.2.11, the reference tool the parity tests compare against, in its own venv
# (never in .venv: it needs pins the product must not carry). ~50 s and 1.3 GB on 2 cores.
ORACLE_VENV  := .oracle-venv
ORACLE_STAMP := $(ORACLE_VENV)/.installed

demo: system-deps $(STAMP)
	$(BIN)/graspnet-planar demo

# The server tests start their own PostgreSQL (initdb + pg_ctl) and drive Debian's Chromium.
CHROMIUM ?= /usr/bin/chromium

# ruff and mypy first (settings in pyproject.toml): a lint or type error fails the run before pytest.
test: system-deps test-deps $(STAMP) $(ORACLE_STAMP)
	$(BIN)/ruff check graspnet_planar benchmark model_zoo tests benchmarks
	$(BIN)/mypy graspnet_planar benchmark model_zoo
	GRASPNET_PLANAR_ORACLE=$(CURDIR)/$(ORACLE_VENV)/bin/python GRASPNET_PLANAR_CHROMIUM=$(CHROMIUM) \
	  $(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check graspnet_planar benchmark model_zoo tests benchmarks

typecheck: $(STAMP)
	$(BIN)/mypy graspnet_planar benchmark model_zoo

# open3d needs Debian's libusb-1.0-0 at import time.
system-deps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "installing Debian package libusb-1.0-0 (needed by open3d)"; \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0) >/dev/null; \
	  else \
	    echo "missing system package: run 'sudo apt-get install -y libusb-1.0-0', then try again" >&2; exit 1; \
	  fi; \
	fi

# Only the tests need these: Chromium for the browser tests (Playwright drives Debian's build;
# `playwright install` would download one), PostgreSQL server binaries for the API and queue tests.
test-deps:
	@missing=""; \
	[ -x "$(CHROMIUM)" ] || missing="$$missing chromium"; \
	ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1 || missing="$$missing postgresql"; \
	if [ -n "$$missing" ]; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    apt-get update -qq >/dev/null; \
	    pkgs=$$(echo $$missing | sed 's/postgresql/'"$$(apt-cache show postgresql-15 >/dev/null 2>&1 && echo postgresql-15 || echo postgresql)"'/'); \
	    echo "installing Debian packages $$pkgs (for the server tests)"; \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$pkgs >/dev/null; \
	  else \
	    echo "missing system packages:$$missing; run 'sudo apt-get install -y$$missing', then try again" >&2; exit 1; \
	  fi; \
	fi

# A fresh .venv is about 6.6 GB (torch 2.14.1 is a CUDA build); a full disk otherwise fails deep
# inside pip ("[Errno 28] No space left on device"), so say how much is missing before starting.
# $(1): folder, $(2): GiB it needs, $(3): what for.
define need_space
	@avail=$$(df -Pk "$(1)" | awk 'NR==2 {print $$4}'); \
	if [ -n "$$avail" ] && [ "$$avail" -lt $$(( $(2) * 1048576 )) ]; then \
	  echo "not enough disk for $(3): $(1) has $$(( avail / 1048576 )) GiB free, it needs about $(2) GiB" >&2; exit 1; \
	fi
endef

$(STAMP): pyproject.toml
	@if ! $(BIN)/python -c 'import torch' >/dev/null 2>&1; then $(MAKE) -s _space_venv; fi
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[$(EXTRAS)]'
	touch $@

oracle: system-deps $(ORACLE_STAMP)

# rm first so that changed pins really reinstall (build.sh returns early on a venv that passes its check)
$(ORACLE_STAMP): oracle/requirements.txt oracle/build.sh
	rm -rf $(ORACLE_VENV)
	$(call need_space,.,2,the graspnetAPI venv $(ORACLE_VENV))
	PYTHON=$(PYTHON) bash oracle/build.sh $(ORACLE_VENV)
	touch $@

clean:
	rm -rf $(VENV) $(ORACLE_VENV) build *.egg-info .pytest_cache

_space_venv:
	$(call need_space,.,8,$(VENV))
	$(call need_space,$${TMPDIR:-/tmp},1,pip's temporary files)
