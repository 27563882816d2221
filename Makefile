# Developer entry points. `make demo` and `make test` work on a fresh machine with Python 3.11+
# and a Rust toolchain: they create .venv, install the dependencies from pyproject.toml (the
# demo only what it runs; the tests everything) and build the Rust extension into it.
PYTHON   ?= python3
PY       := .venv/bin/python
PIP      := .venv/bin/pip
# Extra options for every pip install, e.g. an index that serves a CPU-only torch build.
PIP_ARGS ?=
# What `graspsel demo` imports: numpy, torch and torchvision (the model), OpenCV (images),
# scipy (the scene's cloth). The tests add every other extra and the dev dependency group.
DEMO_EXTRAS := full
export CARGO_TERM_COLOR := never

VENV      := .venv/.created
DEMO_DEPS := .venv/.demo-deps
TEST_DEPS := .venv/.test-deps

.PHONY: demo test dev lint rust-test py-test stubtest bench clean check-nextest

# tools/requirements.py reads pyproject.toml with tomllib (Python 3.11+).
$(VENV):
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 11))' || { \
	  echo "make: the Makefile needs Python 3.11+ (tomllib); $(PYTHON) is `$(PYTHON) -V 2>&1`." \
	       "Run it as 'make PYTHON=python3.11 ...'" >&2; exit 1; }
	$(PYTHON) -m venv .venv
	# pip 25.1 installs PEP 735 dependency groups; maturin 1.9 writes PEP 639 licence metadata.
	$(PIP) install --quiet $(PIP_ARGS) --upgrade "pip>=25.1" "maturin>=1.9,<2"
	touch $@

# Dependencies first (pip's cache serves torch after the first install), then the crate.
$(DEMO_DEPS): pyproject.toml tools/requirements.py | $(VENV)
	$(PY) tools/requirements.py $(DEMO_EXTRAS) > .venv/requirements-demo.txt
	$(PIP) install --quiet $(PIP_ARGS) -r .venv/requirements-demo.txt
	touch $@

$(TEST_DEPS): $(DEMO_DEPS)
	$(PY) tools/requirements.py --all > .venv/requirements-test.txt
	$(PIP) install --quiet $(PIP_ARGS) -r .venv/requirements-test.txt --group dev
	touch $@

# Rebuild the extension into .venv (an editable install: Python edits need no rebuild).
dev: $(DEMO_DEPS)
	.venv/bin/maturin develop --release --quiet

# The main job on built-in data: a synthetic hanging-garment scene -> grasps JSON + picture.
demo: dev
	.venv/bin/graspsel demo --out out/demo

lint: $(TEST_DEPS)
	cargo fmt --check
	cargo clippy --all-targets --features python -- -D warnings
	cargo clippy --all-targets -- -D warnings
	.venv/bin/ruff check python tests benchmarks tools $(wildcard training)

check-nextest:
	@command -v cargo >/dev/null || { \
	  echo "make: no cargo on PATH; install a Rust toolchain (1.85+, e.g. with rustup)" >&2; exit 1; }
	@cargo nextest --version >/dev/null 2>&1 || { \
	  echo "make: the Rust tests run with cargo-nextest, which is not installed;" \
	       "get it with: cargo install cargo-nextest --locked" >&2; exit 1; }

rust-test: check-nextest
	cargo nextest run --no-fail-fast

stubtest: dev $(TEST_DEPS)
	.venv/bin/python -m mypy.stubtest graspsel._core --allowlist tests/stubtest-allowlist.txt

# pytest-xdist runs the tests in PYTEST_WORKERS processes (auto: one per CPU), a test module
# to a process so that module fixtures are built once, with one torch thread each so that
# the processes do not fight over the cores (on the 2-core development machine: 465 s
# serially, 290 s in two processes). The slowest tests are listed so that a suite creeping
# towards CI's budget shows where.
PYTEST_WORKERS ?= auto
py-test: dev $(TEST_DEPS)
	OMP_NUM_THREADS=1 .venv/bin/python -m pytest -q -n $(PYTEST_WORKERS) --dist loadscope \
	  --durations=15

# Every check CI runs, in the order that fails fastest.
test: check-nextest lint rust-test stubtest py-test

bench: dev
	.venv/bin/python benchmarks/bench_select.py

clean:
	rm -rf target .venv out
