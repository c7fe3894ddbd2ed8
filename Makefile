# One line per target; `make run` and `make test` work on a fresh clone.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

BENCH_SAMPLES ?= 300

.PHONY: install run test test-no-cc test-sanitize test-slow lint docs bench bench-dask bench-horizons bench-memory bench-first-run calibrate golden paper systems sweeps policies clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV) && $(BIN)/pip install -q --upgrade pip && $(BIN)/pip install -q -e '.[dev]' && touch $(STAMP)

install: $(STAMP)

run: $(STAMP)
	$(BIN)/satmpc-bench run configs/paper.yaml

test: $(STAMP)
	$(BIN)/pytest -m "not slow"

# The suite on a machine without a C compiler: CC names a missing one and PATH holds every
# program of this machine but the compilers; the native tests skip, the rest must pass.
test-no-cc: $(STAMP)
	d=$$(mktemp -d) && for f in /usr/local/bin/* /usr/bin/* /bin/*; do n=$${f##*/}; case $$n in cc|gcc|gcc-*|*-gcc|*-gcc-*|c89|c99|clang|clang-*|tcc) ;; *) [ -e $$d/$$n ] || ln -s $$f $$d/$$n ;; esac; done && CC=/nonexistent/cc PATH=$(CURDIR)/$(BIN):$$d $(BIN)/pytest -m "not slow"; s=$$?; rm -rf $$d; exit $$s

# The native code under AddressSanitizer and UndefinedBehaviorSanitizer: the tests of the
# hand-written C and a short study of every library system; any sanitizer report fails it.
test-sanitize: $(STAMP)
	BIN=$(BIN) bash tests/native/sanitize.sh

test-slow: $(STAMP)
	command -v chromium > /dev/null || (apt-get update -q && apt-get install -y -q chromium) && $(BIN)/pytest -m slow

lint: $(STAMP)
	$(BIN)/ruff check satmpc_bench tests benchmarks docs/hooks.py docs/facts.py && $(BIN)/ruff format --check satmpc_bench tests benchmarks docs/hooks.py docs/facts.py && $(BIN)/mypy satmpc_bench benchmarks

docs: $(STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict -q -d site

bench: $(STAMP)
	$(if $(SYSTEM),$(BIN)/satmpc-bench bench configs/systems/$(SYSTEM).yaml --samples $(BENCH_SAMPLES) --repeats 3 --json results/bench/bench-$(SYSTEM)-$(BENCH_SAMPLES).json,$(BIN)/python -m benchmarks.bench --samples $(BENCH_SAMPLES))

# The textbook models of benchmarks/configs, as a new user writes them (no solver block),
# each against its baseline on the same samples: docs/performance.md, "Your own model".
MODELS := oscillator:400 pendulum:200 three_state:200 chemostat:400 exothermic_cstr:200

bench-models: $(STAMP)
	for m in $(MODELS); do n=$${m%%:*}; k=$${m##*:}; $(BIN)/satmpc-bench bench benchmarks/configs/$$n.yaml --samples $$k --repeats 3 --quiet --json results/bench/bench-$$n-$$k.json > /dev/null || exit 1; done

bench-dask: $(STAMP)
	$(BIN)/python -m benchmarks.bench --dask --samples $(BENCH_SAMPLES)

bench-horizons: $(STAMP)
	$(BIN)/python -m benchmarks.bench --samples $(if $(SYSTEM),200,1000) --horizons 6,12,24,48 $(if $(SYSTEM),--system $(SYSTEM))

calibrate: $(STAMP)
	$(BIN)/python -m benchmarks.calibrate

# A new user's first minutes: --help, --version, validate, and 3 samples of the docs' own
# model on an empty compile cache, then warm (benchmarks/configs/pendulum.yaml).
bench-first-run: $(STAMP)
	$(BIN)/python -m benchmarks.bench --first-run $(or $(CONFIG),benchmarks/configs/pendulum.yaml) --samples $(or $(FIRST_SAMPLES),3) --jobs -1

bench-memory: $(STAMP)
	$(BIN)/python -m benchmarks.bench --memory 20000,200000

golden: $(STAMP)
	$(BIN)/python -m tests.make_golden

paper: $(STAMP)
	$(BIN)/satmpc-bench run configs/paper.yaml --out results/paper --force && $(BIN)/satmpc-bench report results/paper --format markdown > results/paper/report.md && $(BIN)/satmpc-bench plot results/paper --out results/paper/figures > /dev/null

SYSTEMS := chen_allgower cstr cart_pendulum quadruple_tank van_de_vusse

systems: $(STAMP)
	for s in $(SYSTEMS); do $(BIN)/satmpc-bench run configs/systems/$$s.yaml --out results/systems/$$s --force --quiet > /dev/null && $(BIN)/satmpc-bench report results/systems/$$s --format markdown > results/systems/$$s/report.md && $(BIN)/satmpc-bench report results/systems/$$s --format html > results/systems/$$s/report.html && $(BIN)/satmpc-bench plot results/systems/$$s --out results/systems/$$s/figures > /dev/null || exit 1; done

SWEEPS := max-reuse horizon saturation-tol reference-tol disturbance terminal-alpha reuse-rule

sweeps: $(STAMP)
	for s in $(SWEEPS); do $(BIN)/satmpc-bench run configs/sweeps/$$s.yaml --out results/sweeps/$$s --force --quiet > /dev/null && $(BIN)/satmpc-bench report results/sweeps/$$s --format markdown > results/sweeps/$$s/report.md && $(BIN)/satmpc-bench report results/sweeps/$$s --format html > results/sweeps/$$s/report.html && $(BIN)/satmpc-bench plot results/sweeps/$$s --out results/sweeps/$$s/figures > /dev/null || exit 1; done

POLICIES := paper cstr quadruple_tank

policies: $(STAMP)
	for s in $(POLICIES); do $(BIN)/satmpc-bench run configs/policies/$$s.yaml --out results/policies/$$s --force --quiet > /dev/null && $(BIN)/satmpc-bench report results/policies/$$s --format markdown > results/policies/$$s/report.md && $(BIN)/satmpc-bench report results/policies/$$s --format html > results/policies/$$s/report.html && $(BIN)/satmpc-bench plot results/policies/$$s --out results/policies/$$s/figures > /dev/null || exit 1; done

clean:
	rm -rf $(VENV) .pytest_cache .mypy_cache .ruff_cache site
