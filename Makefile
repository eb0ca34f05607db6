# Two commands: `make demo` and `make test`. Both create .venv and install with constraints.
# PYTHONWARNINGS=ignore for the install only: setuptools' editable build otherwise prints an
# informational box on every install (folders that could shadow a package; this checkout has none).
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	PYTHONWARNINGS=ignore $(BIN)/python -m pip install --quiet -c constraints.txt -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

# `cell run` exits 1 when any cycle failed; the demo reports that instead of failing make.
demo: $(STAMP)
	$(BIN)/cell run usb_c --cycles 20 --seed 0 || echo "some cycles failed: see the summary above and the logs in logs/"

# The report test drives a real headless browser: Debian's chromium (installed when root).
browser:
	@command -v chromium >/dev/null 2>&1 || { [ "$$(id -u)" = 0 ] && \
	  (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) ; } || \
	  echo "chromium not installed: the browser test will be skipped"

test: $(STAMP) browser
	$(BIN)/ruff check cell plugins tests
	$(BIN)/python -m pytest

diagram: $(STAMP)
	$(BIN)/cell machine --diagram --output docs/state-machine.mmd

# The paper's three tables and the zero-shot ones (about three hours on 2 cores, datasets cached in ~/.cache/touch2insert);
# docs/benchmarks.md is assembled from their Markdown, with the commands that made it.
BENCH_OUT := docs/benchmarks
benchmarks: $(STAMP)
	$(BIN)/cell bench reconstruction --out $(BENCH_OUT)
	$(BIN)/cell bench estimation --model mlp --model lut --out $(BENCH_OUT)
	$(BIN)/cell bench estimation --method touch2insert --method touch2insert+retouch --model cnn --out $(BENCH_OUT)/cnn
	$(BIN)/cell bench estimation --method touch2insert --model cnn --precision bfloat16 --out $(BENCH_OUT)/cnn-bfloat16
	$(BIN)/cell bench estimation --sweep --model cnn --out $(BENCH_OUT)
	$(BIN)/cell bench insertion --cycles 100 --out $(BENCH_OUT)
	$(BIN)/cell bench estimation --connector all --method touch2insert --model cnn --per-pose --out $(BENCH_OUT)/zeroshot/one-touch
	$(BIN)/cell bench estimation --connector all --method touch2insert+retouch --model cnn --out $(BENCH_OUT)/zeroshot/retouch
	$(BIN)/cell bench insertion --connector all --estimator touch2insert --cycles 100 --out $(BENCH_OUT)/zeroshot
	$(BIN)/python -m bench.doc $(BENCH_OUT) > docs/benchmarks.md

# The development pose sets parameters are chosen on (never the grid): a few minutes.
DEV_METHODS := --model cnn --method touch2insert --method touch2insert+retouch --method gt-height
dev-benchmarks: $(STAMP)
	$(BIN)/cell bench estimation --pose-set random --seed 77 --poses 48 $(DEV_METHODS)
	$(BIN)/cell bench estimation --pose-set edge --seed 78 --poses 24 $(DEV_METHODS)
	$(BIN)/cell bench estimation --pose-set edge-lattice --seed 81 --poses 48 --connector hdmi_a \
		--connector m12_a --connector rj45 --connector usb_b --model cnn --method touch2insert

# The operator's page in each main state, for the README (headless Chromium, a minute).
screenshots: $(STAMP)
	$(BIN)/python -m bench.page_screenshots docs/operator-page

.PHONY: install demo test diagram browser benchmarks dev-benchmarks screenshots
