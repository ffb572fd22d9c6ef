# Set-up is implicit: every target creates .venv and installs the project when missing.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test test-sitl bench lint clean viewer-deps readme-shot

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

# The tiers but SITL in four workers on two cores, at nice 19: most of these tests wait
# on their vehicles (with three workers the CPUs idled 45% of the time, with four 25%).
# Six took 219-262 s in six runs here where four took 244 and 247 s, but in two of the
# six a timed stub test failed under their load: four it is. The longest (`long`) are
# handed out first (tests/conftest.py), so that none starts last. Beside them, four at a
# time at the normal priority, the `foreground` lane: the tests that wait against the
# clock (fault and lossy-link flights, timed stub checks) or whose figures move with a
# loaded planner's latency (site flights, MAVSDK parity). Among the workers, beside the
# lane, such tests starved (a PX4 parity flight, a link outage noticed late), and the
# timed stub checks ran last with the CPUs idle. Its output follows the workers'. Then
# alone the SITL tests: PX4's simulator runs against the clock and starves beside
# other work.
test: lint viewer-deps
	log=$$(mktemp); \
	$(BIN)/pytest -q -n 4 --dist loadgroup -m "foreground and not sitl" >$$log 2>&1 & fg=$$!; \
	nice -n 19 $(BIN)/pytest -q -n 4 --dist loadgroup -m "not sitl and not foreground"; \
	parallel=$$?; wait $$fg; status=$$?; \
	echo "beside them, the foreground lane:"; cat $$log; rm -f $$log; \
	[ $$parallel = 0 ] && [ $$status = 0 ]
	$(BIN)/pytest -q -m sitl

# Only the SITL tests, and a missing SITL fails them (docs/sitl.md says how to build it).
test-sitl: $(STAMP)
	GPHT_REQUIRE_SITL=1 $(BIN)/pytest -q -m sitl tests/sitl

# The viewer test renders the real Rerun viewer under Xvfb with Mesa's software Vulkan
# (and `make readme-shot` moves its pointer with xdotool).
# Installed here when missing and root; otherwise that test skips and says why.
viewer-deps:
	@if ! command -v Xvfb >/dev/null || ! command -v xdotool >/dev/null \
	    || ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	      xvfb xdotool mesa-vulkan-drivers libvulkan1 >/dev/null \
	    || echo "viewer-deps: could not install xvfb, xdotool and mesa-vulkan-drivers; the viewer test will skip"; \
	  else echo "viewer-deps: xvfb, xdotool or mesa-vulkan-drivers missing (needs root); the viewer test will skip"; fi; \
	fi

# README's screenshots: a fresh default run, rendered by the real viewer at its last step.
readme-shot: $(STAMP) viewer-deps
	rm -rf runs/readme-shot
	$(BIN)/gpht run --config missions/paper.toml --out runs/readme-shot
	$(BIN)/python -m planner.recording.rerun_shot runs/readme-shot docs/figures/rerun-blueprint.png --width 1600
	# and what hovering agent 1's estimate reads
	$(BIN)/python -m planner.recording.rerun_shot runs/readme-shot docs/figures/rerun-tooltip.png \
	  --hover 194,116 --crop 40,60,480,300

bench: $(STAMP)
	$(BIN)/python -m bench

# Style, the floors of the house (pyproject's [tool.importlinter]) and the core's types.
lint: $(STAMP)
	$(BIN)/ruff check planner vehicle_io sim_stub tests bench
	$(BIN)/lint-imports
	$(BIN)/mypy planner/core planner/scenario

clean:
	rm -rf $(VENV) runs
