# Set-up is implicit: every target creates .venv and installs the project when missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test test-sitl bench lint clean

$(STAMP): pyproject.toml
	test -d $(VENV) || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q -e '.[test]'
	# MAVProxy, a real ground station the stub is tested against. Its PyPI package pulls
	# in vtk and opencv-python (which clashes with opencv-python-headless), so install
	# what its wp/param modules need and then MAVProxy itself without dependencies.
	$(BIN)/pip install -q pyserial pynmeagps defusedxml
	$(BIN)/pip install -q --no-deps MAVProxy
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/gpht run --config missions/paper.toml

test: $(STAMP)
	$(BIN)/ruff check planner vehicle_io sim_stub tests bench
	$(BIN)/pytest -q

# Only the SITL tests, and a missing SITL fails them (docs/sitl.md says how to build it).
test-sitl: $(STAMP)
	GPHT_REQUIRE_SITL=1 $(BIN)/pytest -q -m sitl tests/sitl

bench: $(STAMP)
	$(BIN)/python -m bench

lint: $(STAMP)
	$(BIN)/ruff check planner vehicle_io sim_stub tests bench

clean:
	rm -rf $(VENV) runs
