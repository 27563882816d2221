# Developer entry points. `make demo` and `make test` work on a fresh machine: they create
# .venv, install the dependencies from pyproject.toml and build the Rust extension into it.
PY      := .venv/bin/python
VENV    := .venv/.deps-stamp
EXTRAS  := full,onnx,dev
export CARGO_TERM_COLOR := never

.PHONY: demo test dev lint rust-test py-test stubtest bench clean

$(VENV): pyproject.toml
	python3 -m venv .venv
	.venv/bin/pip install --quiet --upgrade pip maturin
	# Dependencies first (pip's cache serves torch after the first install), then the crate.
	.venv/bin/python -c "import tomllib,sys; p=tomllib.load(open('pyproject.toml','rb'))['project']; \
	  deps=p['dependencies']+[d for e in '$(EXTRAS)'.split(',') for d in p['optional-dependencies'][e]]; \
	  print('\n'.join(deps))" > .venv/requirements.txt
	.venv/bin/pip install --quiet -r .venv/requirements.txt
	touch $@

# Rebuild the extension into .venv (an editable install: Python edits need no rebuild).
dev: $(VENV)
	.venv/bin/maturin develop --release --quiet

# The main job on built-in data: a synthetic hanging-garment scene -> grasps JSON + picture.
demo: dev
	.venv/bin/graspsel demo --out out/demo

lint: $(VENV)
	cargo fmt --check
	cargo clippy --all-targets --features python -- -D warnings
	cargo clippy --all-targets -- -D warnings
	.venv/bin/ruff check python tests benchmarks $(wildcard training)

rust-test:
	cargo nextest run --no-fail-fast

stubtest: dev
	.venv/bin/python -m mypy.stubtest graspsel._core --allowlist tests/stubtest-allowlist.txt

py-test: dev
	.venv/bin/python -m pytest -q

# Every check CI runs, in the order that fails fastest.
test: lint rust-test stubtest py-test

bench: dev
	.venv/bin/python benchmarks/bench_select.py

clean:
	rm -rf target .venv out
