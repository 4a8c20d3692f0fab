# Two commands on a fresh machine with only python3 and make: `make demo`, `make test`.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: setup test demo lint bench reproduce clean

$(PY):
	python3 -m venv $(VENV)

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,plot]'
	touch $(STAMP)

setup: $(STAMP)

# The MAVLink end-to-end flights (marked slow) run in a pytest process of their own,
# after the rest: real-time flights at speed-up 20 are sensitive to what ran before them.
test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q -m "not slow"
	$(PY) -m pytest -q -m slow

demo: $(STAMP)
	$(VENV)/bin/fw-demo

bench: $(STAMP)
	$(VENV)/bin/fw-bench

reproduce: $(STAMP)
	$(VENV)/bin/fw-reproduce --scenario all

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache
